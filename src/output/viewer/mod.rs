//! The run for viewers: `OUT/run.mcap`, which Foxglove (and its fork Lichtblick), Rerun and
//! PlotJuggler open, and the same channels live over the Foxglove WebSocket protocol
//! (`--foxglove [ADDR]`). Written with the Foxglove SDK; fed by the [`crate::output::recorder`], so
//! every backend logs the same messages from the same reports.
//!
//! **Time.** Log time = simulated time: step k is logged at k · h, h in whole nanoseconds
//! (the messages' own `timestamp` is the same). On the live server the time is broadcast
//! too, so the app's clock shows simulated time.
//!
//! **Frames.** shoal's earth frame is Fossen's NED (x north, y east, z down). Poses and
//! transforms are given in it, as the frame `world`, with the values of telemetry.csv
//! (x, y, z = 0, ψ as a rotation about `world`'s z); the root frame is `enu` (x east, y north,
//! z up, the viewers' convention), holding `world` by a fixed transform (π about
//! (1, 1, 0)/√2, sent at t = 0 and with every `/tf` message), so a top view shows north up and
//! east to the right.
//!
//! **Channels** (one message per recorded step, i.e. per telemetry.csv row, unless said):
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/auv_<i>/pose` | `foxglove.PoseInFrame` | vehicle i's (x, y, ψ) in `world` |
//! | `/auv_<i>/reference` | `foxglove.PoseInFrame` | the reference it tracks, η̂ᵢ + dᵢ (`ref_*`) |
//! | `/auv_<i>/telemetry` | `shoal.Telemetry` | every column of its telemetry.csv row ([`schema`]) |
//! | `/auv_<i>/links` | `shoal.Links` | its links of the epoch, as links.csv (only on a channel that is not ideal) |
//! | `/medium` | `shoal.Medium` | the shared medium (`[channel] medium = "shared"` only): every step's transmissions and the fates decided after it ([`schema::medium_descriptor`]), every step that has any |
//! | `/medium/scene` | `foxglove.SceneUpdate` | the same drawn for the 3D panel: a sphere at each transmitting modem for its airtime, a line per fate coloured by it ([`scene`]) |
//! | `/leader/pose` | `foxglove.PoseInFrame` | the leader's η₀ |
//! | `/tf` | `foxglove.FrameTransforms` | `enu` → `world`, `world` → `auv_<i>` for every agent, `world` → `leader` |
//! | `/scene` | `foxglove.SceneUpdate` | vehicles, leader, references, graph ([`scene`]); each recorded step |
//! | `/log` | `foxglove.Log` | the run's start, every restart, divergence, an interruption, the end |
//!
//! Every schema is protobuf. Metadata records: `run` (scenario, scenario_source, topology,
//! mode, seed, agents, dt_s, shoal version) at the start, `result` (status: completed,
//! diverged, interrupted or failed, with final_state_sha256 when completed) at the end; the
//! attachment `resolved.toml` is the run's resolved.toml. The file is written as the run goes,
//! in zstd-compressed chunks, and finished (summary and index) when the run ends, however it
//! ends short of being killed: an interrupted or diverged run leaves a complete file up to the
//! last step it recorded.
//!
//! **Live.** The server binds before anything is written (a bad or busy address is refused
//! with exit 2) and serves the channels to every client that connects; messages are encoded
//! once for the file and every subscriber, and a channel nobody subscribed to costs the
//! server nothing.

pub mod scene;
pub mod schema;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[cfg(feature = "live")]
use foxglove::WebSocketServerHandle;
use foxglove::messages::{
    FrameTransform, FrameTransforms, Log, PoseInFrame, SceneUpdate, Timestamp,
};
#[cfg(feature = "live")]
use foxglove::websocket::Capability;
use foxglove::{
    Channel, Context, FoxgloveError, McapAttachment, McapCompression, McapWriteOptions,
    McapWriterHandle, PartialMetadata, RawChannel, Schema,
};

use crate::Vec3;
use crate::config::plan::Plan;
use crate::output::columns::value_index as column;
use crate::output::metrics::RestartRecord;
use crate::output::sink::{Cadence, End, OutputError, Row, Sink};
use crate::world::channel::Monitor;
use scene::{Hull, Scene};

/// The log's file name in the run directory.
pub const MCAP_FILE: &str = "run.mcap";

/// The live server's address unless one is given.
pub const DEFAULT_LIVE_ADDR: &str = "127.0.0.1:8765";

/// The indices of x, y, ψ of the vehicle, its reference and the leader in a row's values.
#[derive(Debug, Clone, Copy)]
struct RowLayout {
    eta: usize,
    reference: usize,
    leader: usize,
}

impl RowLayout {
    fn new() -> Self {
        let l = Self {
            eta: column("x_m"),
            reference: column("ref_x_m"),
            leader: column("leader_x_m"),
        };
        debug_assert_eq!(column("psi_rad"), l.eta + 2);
        debug_assert_eq!(column("ref_psi_rad"), l.reference + 2);
        debug_assert_eq!(column("leader_psi_rad"), l.leader + 2);
        l
    }
}

/// The live server of a run, started before anything is written ([`LiveServer::start`]).
pub struct LiveServer {
    ctx: Arc<Context>,
    #[cfg(feature = "live")]
    server: WebSocketServerHandle,
}

impl LiveServer {
    /// Serves on `addr` (the server is named after the scenario `name`).
    #[cfg(feature = "live")]
    pub fn start(addr: SocketAddr, name: &str) -> Result<Self, OutputError> {
        let ctx = Context::new();
        let server = ctx
            .websocket_server()
            .name(format!("shoal {name}"))
            .bind(addr.ip().to_string(), addr.port())
            .capabilities([Capability::Time])
            .start_blocking()
            .map_err(|source| OutputError::Serve { addr, source })?;
        Ok(Self { ctx, server })
    }

    /// Without the `live` feature: refused, naming the command that builds it.
    #[cfg(not(feature = "live"))]
    pub fn start(_addr: SocketAddr, _name: &str) -> Result<Self, OutputError> {
        Err(OutputError::Unsupported(crate::features::missing(
            "--foxglove",
            "live",
        )))
    }
}

/// What a run's rows and links hold beyond the fixed columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OptionalColumns {
    /// The telemetry has the noise columns.
    pub noise: bool,
    /// The telemetry has the saturation columns.
    pub saturation: bool,
    /// The channel is not ideal: the links are logged (as links.csv is written).
    pub links: bool,
}

/// The log of one run (file, live server, or both). Created by the recorder when the run
/// writes `run.mcap` or serves live.
pub struct Viewer {
    ctx: Arc<Context>,
    mcap: Option<(McapWriterHandle<BufWriter<File>>, PathBuf)>,
    #[cfg(feature = "live")]
    server: Option<WebSocketServerHandle>,
    /// Every agent's formation offset dᵢ (its reference is the leader's position plus it).
    offsets: Vec<Vec3>,
    /// Closed: nothing more is logged.
    closed: bool,
    poses: Vec<Channel<PoseInFrame>>,
    references: Vec<Channel<PoseInFrame>>,
    telemetry: Vec<Arc<RawChannel>>,
    links: Vec<Arc<RawChannel>>,
    /// `/medium` and `/medium/scene` (the shared medium only).
    medium: Option<(Arc<RawChannel>, Channel<SceneUpdate>)>,
    leader: Channel<PoseInFrame>,
    tf: Channel<FrameTransforms>,
    scene_ch: Channel<SceneUpdate>,
    log: Channel<Log>,
    scene: Scene,
    dt_ns: u64,
    /// Steps between full scenes (the first logged step of each such span is one).
    full_every: u64,
    fields: Vec<u32>,
    layout: RowLayout,
    /// The transforms of the rows of the step being recorded, sent with its last row.
    pending_tf: Vec<FrameTransform>,
    pending_k: Option<u64>,
    buf: Vec<u8>,
    agents: usize,
    /// The logged steps (`output.log_interval_s`) and the rows held for the end.
    cadence: Cadence,
}

/// A log time in nanoseconds as a message timestamp.
fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

/// Agents 1..=n's `/auv_<i>/<topic>` channels of poses.
fn pose_channels(ctx: &Arc<Context>, n: usize, topic: &str) -> Vec<Channel<PoseInFrame>> {
    (1..=n)
        .map(|i| ctx.channel_builder(format!("/auv_{i}/{topic}")).build())
        .collect()
}

/// Agents 1..=n's `/auv_<i>/<topic>` channels of shoal's protobuf message `name`, whose
/// `FileDescriptorSet` is `descriptor` ([`schema`]).
fn raw_channels(
    ctx: &Arc<Context>,
    n: usize,
    topic: &str,
    name: &str,
    descriptor: &[u8],
) -> Vec<Arc<RawChannel>> {
    (1..=n)
        .map(|i| {
            ctx.channel_builder(format!("/auv_{i}/{topic}"))
                .message_encoding("protobuf")
                .schema(Schema::new(name, "protobuf", descriptor.to_vec()))
                .build_raw()
                .expect("a new topic of a new context")
        })
        .collect()
}

/// `run.mcap` in the run directory `out`, written from `ctx` as the run goes: zstd chunks,
/// the `run` metadata of `plan`, `resolved` (the text of resolved.toml) attached.
fn open_mcap(
    ctx: &Arc<Context>,
    out: &Path,
    plan: &Plan,
    resolved: &str,
) -> Result<(McapWriterHandle<BufWriter<File>>, PathBuf), OutputError> {
    let file = out.join(MCAP_FILE);
    let err = |source| OutputError::Mcap {
        file: file.clone(),
        source,
    };
    let w = File::create(&file)
        .map_err(|e| err(FoxgloveError::IoError(e)))
        .map(BufWriter::new)?;
    let opts = McapWriteOptions::default()
        .compression(Some(McapCompression::Zstd))
        .chunk_size(Some(4 << 20));
    let h = ctx.mcap_writer_with_options(opts).create(w).map_err(err)?;
    h.write_metadata("run", run_metadata(plan)).map_err(err)?;
    h.attach(&McapAttachment {
        log_time: 0,
        create_time: 0,
        name: "resolved.toml".into(),
        media_type: "application/toml".into(),
        data: std::borrow::Cow::Borrowed(resolved.as_bytes()),
    })
    .map_err(err)?;
    Ok((h, file))
}

/// The `run` metadata record of `plan`'s run (module docs).
fn run_metadata(plan: &Plan) -> BTreeMap<String, String> {
    let s = &plan.scenario;
    [
        ("scenario", s.name.clone()),
        ("scenario_source", plan.scenario_source.clone()),
        ("topology", plan.topology_source.clone()),
        ("mode", plan.mode.as_str().to_string()),
        ("seed", s.seed.to_string()),
        ("agents", plan.topology.agents().to_string()),
        ("dt_s", s.dt_s.to_string()),
        ("shoal", env!("CARGO_PKG_VERSION").to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

impl Viewer {
    /// The log of `plan`'s run: with `mcap` (a run directory), `run.mcap` there with the
    /// `run` metadata and `resolved` (the text of resolved.toml) as the attachment; the
    /// channels served by `live` too.
    pub fn create(
        plan: &Plan,
        mcap: Option<&Path>,
        resolved: &str,
        columns: OptionalColumns,
        live: Option<LiveServer>,
    ) -> Result<Self, OutputError> {
        let OptionalColumns {
            noise,
            saturation,
            links,
        } = columns;
        let s = &plan.scenario;
        #[cfg(feature = "live")]
        let (ctx, server) = match live {
            Some(l) => (l.ctx, Some(l.server)),
            None => (Context::new(), None),
        };
        #[cfg(not(feature = "live"))]
        let ctx = live.map_or_else(Context::new, |l| l.ctx);
        let n = plan.topology.agents() as usize;
        let hulls = (1..=n as u32)
            .map(|i| Hull::of_mass(s.vehicle(i).expect("validated").mass_kg))
            .collect();
        let dt_ns = crate::output::sink::dt_ns(s.dt_s);
        let mut v = Self {
            // The channels in the order they are made (their ids in run.mcap).
            poses: pose_channels(&ctx, n, "pose"),
            references: pose_channels(&ctx, n, "reference"),
            telemetry: raw_channels(
                &ctx,
                n,
                "telemetry",
                schema::TELEMETRY,
                &schema::telemetry_descriptor(),
            ),
            links: match links {
                true => raw_channels(&ctx, n, "links", schema::LINKS, &schema::links_descriptor()),
                false => Vec::new(),
            },
            medium: plan.modems.shared.is_some().then(|| {
                let raw = ctx
                    .channel_builder("/medium")
                    .message_encoding("protobuf")
                    .schema(Schema::new(
                        schema::MEDIUM,
                        "protobuf",
                        schema::medium_descriptor(),
                    ))
                    .build_raw()
                    .expect("a new topic of a new context");
                (raw, ctx.channel_builder("/medium/scene").build())
            }),
            leader: ctx.channel_builder("/leader/pose").build(),
            tf: ctx.channel_builder("/tf").build(),
            scene_ch: ctx.channel_builder("/scene").build(),
            log: ctx.channel_builder("/log").build(),
            scene: Scene::new(hulls, s.dt_s),
            dt_ns,
            full_every: ((Scene::FULL_EVERY_S / s.dt_s).round() as u64).max(1),
            fields: schema::row_fields(noise, saturation),
            layout: RowLayout::new(),
            pending_tf: Vec::with_capacity(n + 2),
            pending_k: None,
            buf: Vec::with_capacity(512),
            agents: n,
            cadence: Cadence::new(
                crate::check::whole_steps(s.output.log_interval_s, s.dt_s)
                    .expect("validated interval"),
                n,
            ),
            mcap: None,
            #[cfg(feature = "live")]
            server,
            offsets: (1..=n as u32)
                .map(|i| Vec3::from(s.vehicle(i).expect("validated").offset))
                .collect(),
            closed: false,
            ctx,
        };
        if let Some(out) = mcap {
            v.mcap = Some(open_mcap(&v.ctx, out, plan, resolved)?);
        }
        v.message(
            0,
            foxglove::messages::log::Level::Info,
            format!(
                "{} run of `{}` on {} ({n} agents)",
                plan.mode.as_str(),
                s.name,
                plan.topology_source
            ),
        );
        Ok(v)
    }

    fn message(&self, ns: u64, level: foxglove::messages::log::Level, text: String) {
        self.log.log_with_time(
            &Log {
                timestamp: Some(stamp(ns)),
                level: level as i32,
                message: text,
                name: "shoal".into(),
                ..Default::default()
            },
            ns,
        );
    }

    /// Whether step k is a logged step (`output.log_interval_s`).
    pub fn due(&self, k: u64) -> bool {
        self.cadence.due(k)
    }

    /// A telemetry row of agent `id` at step k: `values` are the row's columns after
    /// `agent`, as written to telemetry.csv. Logged when k is [`Viewer::due`]; otherwise
    /// held, and logged at the end if no later row comes.
    pub fn row(&mut self, k: u64, t_s: f64, id: u32, values: &[f64]) {
        if self.cadence.take(k, t_s, id, values) {
            self.log_row(k, t_s, id, values);
        }
    }

    fn log_row(&mut self, k: u64, t_s: f64, id: u32, values: &[f64]) {
        if self.pending_k.is_some_and(|p| p != k) {
            self.send_transforms();
        }
        self.pending_k = Some(k);
        let ns = k * self.dt_ns;
        let ts = stamp(ns);
        let at = |i: usize| (values[i], values[i + 1], values[i + 2]);
        let idx = id as usize - 1;
        debug_assert!(idx < self.agents);
        let (x, y, psi) = at(self.layout.eta);
        let pif = |x, y, psi| PoseInFrame {
            timestamp: Some(ts),
            frame_id: "world".into(),
            pose: Some(scene::pose(x, y, psi)),
        };
        self.poses[idx].log_with_time(&pif(x, y, psi), ns);
        let (rx, ry, rpsi) = at(self.layout.reference);
        self.references[idx].log_with_time(&pif(rx, ry, rpsi), ns);
        if self.pending_tf.is_empty() {
            let (lx, ly, lpsi) = at(self.layout.leader);
            self.leader.log_with_time(&pif(lx, ly, lpsi), ns);
            self.pending_tf.push(scene::enu_to_world(ts));
            self.pending_tf
                .push(scene::transform(ts, "world", "leader", lx, ly, lpsi));
        }
        self.pending_tf.push(scene::transform(
            ts,
            "world",
            &format!("auv_{id}"),
            x,
            y,
            psi,
        ));
        self.buf.clear();
        schema::encode_telemetry(&mut self.buf, t_s, id, &self.fields, values);
        self.telemetry[idx].log_with_meta(&self.buf, PartialMetadata::with_log_time(ns));
        if id as usize == self.agents {
            self.send_transforms();
        }
    }

    fn send_transforms(&mut self) {
        let Some(k) = self.pending_k.take() else {
            return;
        };
        if self.pending_tf.is_empty() {
            return;
        }
        let ns = k * self.dt_ns;
        let msg = FrameTransforms {
            transforms: std::mem::take(&mut self.pending_tf),
        };
        self.tf.log_with_time(&msg, ns);
        self.pending_tf = msg.transforms;
        self.pending_tf.clear();
        #[cfg(feature = "live")]
        if let Some(s) = &self.server {
            s.broadcast_time(ns);
        }
    }

    /// Step k's scene: the references and every link of the epoch (j → i, age s) between
    /// `positions` (index = node, 0 the leader), and agent index `idx`'s links as
    /// `shoal.Links` (channels that are not ideal).
    pub fn scene(
        &mut self,
        k: u64,
        refs: &[[f64; 2]],
        positions: &[[f64; 2]],
        links: &[(u32, u32, f64)],
    ) {
        let ns = k * self.dt_ns;
        let u = self.scene.update(
            stamp(ns),
            k % self.full_every < self.cadence.every(),
            refs,
            positions,
            links,
        );
        self.scene_ch.log_with_time(&u, ns);
    }

    /// Whether the run logs `shoal.Links`.
    pub fn logs_links(&self) -> bool {
        !self.links.is_empty()
    }

    /// Agent index `idx`'s links at step k, as links.csv rows: (j, age s, counts).
    pub fn links(
        &mut self,
        k: u64,
        idx: usize,
        links: impl Iterator<Item = (u32, f64, crate::world::channel::LinkStats)>,
    ) {
        if self.links.is_empty() {
            return;
        }
        let ns = k * self.dt_ns;
        let msg = schema::LinksMsg {
            t_s: Some(k as f64 * self.dt_ns as f64 * 1e-9),
            agent: Some(idx as u32 + 1),
            links: links
                .map(|(j, age, st)| schema::LinkMsg {
                    from: Some(j),
                    age_s: Some(age),
                    sent: Some(st.sent),
                    delivered: Some(st.delivered),
                    lost: Some(st.lost),
                })
                .collect(),
        };
        self.buf.clear();
        prost::Message::encode(&msg, &mut self.buf).expect("a Vec grows");
        self.links[idx].log_with_meta(&self.buf, PartialMetadata::with_log_time(ns));
    }

    /// Agents that rejoined at boundary k.
    pub fn restarted(&self, k: u64, restarts: &[RestartRecord]) {
        for r in restarts {
            self.message(
                k * self.dt_ns,
                foxglove::messages::log::Level::Warning,
                format!(
                    "agent {} restarted at t = {} s ({}, attempt {}, observer from {})",
                    r.agent,
                    r.t_s,
                    r.reason.as_str(),
                    r.attempts,
                    r.rejoin_observer.as_str()
                ),
            );
        }
    }

    /// Ends the log: the last transforms, a `/log` message at step k, the `result` metadata
    /// (`status`, and `extra`), and the file finished. Nothing is logged after it.
    pub fn close(
        &mut self,
        k: u64,
        status: &str,
        text: &str,
        extra: &[(&str, String)],
    ) -> Result<(), OutputError> {
        if std::mem::replace(&mut self.closed, true) {
            return Ok(());
        }
        // The run's last rows, where they were not logged steps.
        self.send_transforms();
        for idx in 0..self.agents {
            if let Some((hk, ht, hv)) = self.cadence.held(idx) {
                self.log_row(hk, ht, idx as u32 + 1, &hv);
            }
        }
        self.send_transforms();
        let level = if status == "completed" {
            foxglove::messages::log::Level::Info
        } else {
            foxglove::messages::log::Level::Error
        };
        self.message(k * self.dt_ns, level, text.to_string());
        #[cfg(feature = "live")]
        let server = self.server.take();
        let r = match self.mcap.take() {
            Some((h, file)) => {
                let mut meta = BTreeMap::from([("status".to_string(), status.to_string())]);
                meta.extend(extra.iter().map(|(k, v)| (k.to_string(), v.clone())));
                let err = |source| OutputError::Mcap {
                    file: file.clone(),
                    source,
                };
                h.write_metadata("result", meta)
                    .map_err(err)
                    .and_then(|()| h.close().map(drop).map_err(err))
            }
            None => Ok(()),
        };
        #[cfg(feature = "live")]
        if let Some(s) = server {
            s.stop().wait_blocking();
        }
        r
    }
}

impl Sink for Viewer {
    fn restarted(&mut self, k: u64, restarts: &[RestartRecord]) {
        Viewer::restarted(self, k, restarts);
    }

    fn links(
        &mut self,
        k: u64,
        positions: &[[f64; 2]],
        monitor: &Monitor,
    ) -> Result<(), OutputError> {
        if !self.due(k) {
            return Ok(());
        }
        let leader = positions[0];
        let refs: Vec<[f64; 2]> = self
            .offsets
            .iter()
            .map(|d| [leader[0] + d.x, leader[1] + d.y])
            .collect();
        let mut links = Vec::new();
        for idx in 0..monitor.agents() {
            links.extend(
                monitor
                    .edges(idx)
                    .map(|(j, age, _)| (j, idx as u32 + 1, age)),
            );
            if self.logs_links() {
                Viewer::links(self, k, idx, monitor.edges(idx));
            }
        }
        self.scene(k, &refs, positions, &links);
        Ok(())
    }

    fn row(&mut self, row: &Row<'_>) -> Result<(), OutputError> {
        Viewer::row(self, row.step, row.t_s, row.id, row.values);
        Ok(())
    }

    fn medium(
        &mut self,
        k: u64,
        positions: &[[f64; 2]],
        transmissions: &[crate::world::medium::Transmission],
        decisions: &[crate::world::medium::Decision],
    ) -> Result<(), OutputError> {
        let Some((ch, scene)) = self.medium.as_ref().filter(|_| !self.closed) else {
            return Ok(());
        };
        let ns = k * self.dt_ns;
        let u = self
            .scene
            .medium(stamp(ns), k, positions, transmissions, decisions);
        scene.log_with_time(&u, ns);
        let dt = self.dt_ns as f64 * 1e-9;
        let msg = schema::MediumMsg {
            t_s: Some(k as f64 * dt),
            transmissions: transmissions
                .iter()
                .map(|t| schema::TransmissionMsg {
                    node: Some(t.node),
                    start_s: Some(t.start_s),
                    airtime_s: Some(t.airtime_s),
                    bits: Some(t.bits),
                })
                .collect(),
            receptions: decisions
                .iter()
                .map(|d| schema::ReceptionMsg {
                    from: Some(d.from),
                    to: Some(d.to),
                    sent_s: Some(d.step as f64 * dt),
                    fate: Some(d.fate.as_str().to_string()),
                    used_s: d.fate.arrival().map(|m| m as f64 * dt),
                })
                .collect(),
        };
        self.buf.clear();
        prost::Message::encode(&msg, &mut self.buf).expect("a Vec grows");
        ch.log_with_meta(&self.buf, PartialMetadata::with_log_time(k * self.dt_ns));
        Ok(())
    }

    fn finish(&mut self, end: &End<'_>) -> Result<(), OutputError> {
        match end {
            End::Completed { step, summary, .. } => {
                let sha = &summary.final_state_sha256;
                self.close(
                    *step,
                    "completed",
                    &format!("completed at step {step}: final_state_sha256 {sha}"),
                    &[("final_state_sha256", sha.clone())],
                )
            }
            End::Stopped { step, status, text } => self.close(*step, status, text, &[]),
        }
    }
}
