//! The run as a ROS 2 citizen, with no ROS installation (issue 26): a rosbag2 bag
//! (`OUT/rosbag/`, [`bag`]; `output.ros2_bag = true` or `--ros2-bag`) and the same topics
//! live over zenoh in rmw_zenoh's layout ([`live`]; `--ros2 [DOMAIN]`, the `ros2` feature).
//! The messages, hashes and key expressions are [`crate::wire::ros2`].
//!
//! **Topics** (one message per logged step, `output.log_interval_s` as `run.mcap`, and each
//! agent's last telemetry row, unless said):
//!
//! | topic | type | what |
//! |---|---|---|
//! | `/auv_<i>/pose` | `geometry_msgs/msg/PoseStamped` | ηᵢ = (x, y, ψ) in `map_ned` |
//! | `/auv_<i>/odom` | `nav_msgs/msg/Odometry` | ηᵢ in `map_ned`, the twist νᵢ = (u, v, r) in `auv_<i>` (the body frame) |
//! | `/auv_<i>/wrench` | `geometry_msgs/msg/WrenchStamped` | τᵢ = (X, Y, N) commanded over the step, in `auv_<i>` |
//! | `/auv_<i>/reference` | `geometry_msgs/msg/PoseStamped` | the reference its controller tracks, η̂ᵢ + dᵢ (`ref_*`) |
//! | `/leader/pose`, `/leader/odom` | as above | η₀, and its velocity η̇₀ = (A₀χ₀)₁..₃ in the leader's body frame |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | `map` → `map_ned`, `map_ned` → `auv_<i>` for every agent, `map_ned` → `leader` |
//! | `/formation/markers` | `visualization_msgs/msg/MarkerArray` | hulls (ellipsoids of the vehicles' mass), the leader, the graph's links j → i of the epoch |
//! | `/clock` | `rosgraph_msgs/msg/Clock` | simulated time, for nodes with `use_sim_time` |
//!
//! **Frames** (docs/model-decisions.md B24). `map` is the fixed frame, ENU as REP 103 has it
//! (x east, y north, z up); `map_ned` is the paper's earth frame (Fossen's NED: x north, y
//! east, z down), held by `map` with the fixed rotation of π about (1, 1, 0)/√2 (sent with
//! every `/tf` message); poses are given in `map_ned` with telemetry.csv's values (z = 0, ψ
//! about `map_ned`'s z); `auv_<i>` and `leader` are body frames, Fossen's (x forward, y
//! starboard, z down).
//!
//! **Time.** Every stamp is simulated time: step k at k · h, h in whole nanoseconds; the bag's
//! log time is the same.
//!
//! **QoS.** Every topic is offered reliable, volatile, keep last 10.
//!
//! **Vehicles driven from ROS 2** (`--ros2-external I`, [`crate::run::external`]): vehicle I's
//! `/auv_I/pose`, `/auv_I/odom` and `/auv_I/reference` and the `/clock` are published before
//! every step k (stamped t_k) by the driver, which then waits for the command of step k; the
//! live sink leaves those topics to it. The bag is not affected.

pub mod bag;
#[cfg(feature = "ros2")]
pub mod live;

use crate::config::plan::Plan;
use crate::output::columns::value_index;
pub use crate::output::sink::dt_ns;
use crate::output::sink::{Cadence, End, OutputError, Row, Sink};
use crate::output::viewer::scene::Hull;
use crate::wire::ros2::messages::{self, Marker, Planar, Shape, Stamp, Transform};
use crate::wire::ros2::rmw::Qos;
use crate::wire::ros2::types::{self, MsgType};
use crate::world::channel::Monitor;
use crate::{Mat6, Vec6};

/// The fixed frame (ENU, REP 103).
pub const MAP: &str = "map";
/// The paper's earth frame (NED), in which poses are given.
pub const MAP_NED: &str = "map_ned";
/// The leader's body frame.
pub const LEADER: &str = "leader";

/// Vehicle i's body frame.
pub fn vehicle_frame(i: u32) -> String {
    format!("auv_{i}")
}

/// What shoal offers on every topic.
pub const QOS: Qos = Qos::reliable(10);

/// The rotation (x, y, z, w) of `map_ned` in `map`: π about (1, 1, 0)/√2.
pub const NED_IN_ENU: [f64; 4] = [
    std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
    0.0,
];

/// The live topics' options (`--ros2`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2 {
    /// The ROS domain id (`ROS_DOMAIN_ID`).
    pub domain: u32,
    /// The zenoh router to connect to ([`crate::wire::ros2::rmw::DEFAULT_ROUTER`]).
    pub router: String,
    /// The vehicles driven from ROS 2 (`--ros2-external`), ascending.
    pub external: Vec<u32>,
    /// How long a step waits for their commands (`--step-timeout-s`).
    pub step_timeout: std::time::Duration,
}

/// The live topics' zenoh session (`--ros2`), opened before anything is written; without
/// the `ros2` feature, refused naming the command that builds it.
#[derive(Debug, Clone)]
pub struct Session {
    #[cfg(feature = "ros2")]
    participant: live::Participant,
}

impl Session {
    /// Connects to `r.router` (an unreachable router is bad input, exit status 2).
    #[cfg(feature = "ros2")]
    pub fn open(r: &Ros2) -> Result<Self, OutputError> {
        Ok(Self {
            participant: live::Participant::open(r)?,
        })
    }

    /// Without the `ros2` feature: refused.
    #[cfg(not(feature = "ros2"))]
    pub fn open(_r: &Ros2) -> Result<Self, OutputError> {
        Err(OutputError::Unsupported(crate::features::missing(
            "--ros2", "ros2",
        )))
    }

    /// The sink of `plan`'s live topics, leaving vehicles `external`'s to their driver.
    pub fn sink(&self, plan: &Plan, external: &[u32]) -> Result<Box<dyn Sink>, OutputError> {
        #[cfg(feature = "ros2")]
        {
            let n = plan.topology.agents();
            let driven = driven_topics(n, external);
            let out = live::Publishers::new(&self.participant, n, |i| driven[i])?;
            Ok(Box::new(Topics::new(plan, out, external)))
        }
        #[cfg(not(feature = "ros2"))]
        {
            let _ = (plan, external);
            unreachable!("a Session is only opened with the ros2 feature")
        }
    }

    /// The participant in the ROS 2 graph (its node, publishers and subscriptions).
    #[cfg(feature = "ros2")]
    pub fn participant(&self) -> &live::Participant {
        &self.participant
    }
}

/// A topic: its name and type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// Fully qualified (`/auv_1/pose`).
    pub name: String,
    /// Its type.
    pub ty: MsgType,
}

/// A vehicle's topics, in the order of [`topics`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleTopic {
    /// `/auv_<i>/pose`.
    Pose = 0,
    /// `/auv_<i>/odom`.
    Odom = 1,
    /// `/auv_<i>/wrench`.
    Wrench = 2,
    /// `/auv_<i>/reference`.
    Reference = 3,
}

impl VehicleTopic {
    /// Every one, in order.
    pub const ALL: [VehicleTopic; 4] = [
        VehicleTopic::Pose,
        VehicleTopic::Odom,
        VehicleTopic::Wrench,
        VehicleTopic::Reference,
    ];
    /// What a driven vehicle's driver publishes before each step.
    pub const STATE: [VehicleTopic; 3] = [
        VehicleTopic::Pose,
        VehicleTopic::Odom,
        VehicleTopic::Reference,
    ];
}

/// The topics of a run of `n` agents: per agent (pose, odom, wrench, reference), then
/// `/leader/pose`, `/leader/odom`, `/tf`, `/formation/markers`, `/clock` ([`Index`]).
pub fn topics(n: u32) -> Vec<Topic> {
    let t = |name: String, ty| Topic { name, ty };
    let mut v = Vec::with_capacity(4 * n as usize + 5);
    for i in 1..=n {
        v.push(t(format!("/auv_{i}/pose"), types::POSE_STAMPED));
        v.push(t(format!("/auv_{i}/odom"), types::ODOMETRY));
        v.push(t(format!("/auv_{i}/wrench"), types::WRENCH_STAMPED));
        v.push(t(format!("/auv_{i}/reference"), types::POSE_STAMPED));
    }
    v.push(t("/leader/pose".into(), types::POSE_STAMPED));
    v.push(t("/leader/odom".into(), types::ODOMETRY));
    v.push(t("/tf".into(), types::TF_MESSAGE));
    v.push(t("/formation/markers".into(), types::MARKER_ARRAY));
    v.push(t("/clock".into(), types::CLOCK));
    v
}

/// Where a topic is in [`topics`] of `n` agents.
#[derive(Debug, Clone, Copy)]
pub struct Index {
    n: usize,
}

impl Index {
    /// For `n` agents.
    pub fn new(n: u32) -> Self {
        Self { n: n as usize }
    }
    /// Vehicle `id`'s topic.
    pub fn vehicle(&self, id: u32, t: VehicleTopic) -> usize {
        4 * (id as usize - 1) + t as usize
    }
    /// `/leader/pose`.
    pub fn leader_pose(&self) -> usize {
        4 * self.n
    }
    /// `/leader/odom`.
    pub fn leader_odom(&self) -> usize {
        4 * self.n + 1
    }
    /// `/tf`.
    pub fn tf(&self) -> usize {
        4 * self.n + 2
    }
    /// `/formation/markers`.
    pub fn markers(&self) -> usize {
        4 * self.n + 3
    }
    /// `/clock`.
    pub fn clock(&self) -> usize {
        4 * self.n + 4
    }
}

/// Where the messages go: a bag or live topics (the topics of [`topics`], by index).
pub trait Publish: Send {
    /// Message `data` (CDR) on topic `topic`, stamped `ns` of simulated time.
    fn put(&mut self, topic: usize, ns: u64, data: &[u8]) -> Result<(), OutputError>;
    /// The run ended (`status` as `run.mcap`'s): nothing more is put.
    fn close(&mut self, status: &str) -> Result<(), OutputError>;
}

/// Which of [`topics`] of `n` agents the driver of vehicles `external` publishes (their
/// pose, odometry and reference, and `/clock` if there are any), by index.
pub fn driven_topics(n: u32, external: &[u32]) -> Vec<bool> {
    let index = Index::new(n);
    let mut driven = vec![false; topics(n).len()];
    for &id in external {
        for t in [
            VehicleTopic::Pose,
            VehicleTopic::Odom,
            VehicleTopic::Reference,
        ] {
            driven[index.vehicle(id, t)] = true;
        }
    }
    if !external.is_empty() {
        driven[index.clock()] = true;
    }
    driven
}

/// A vehicle at t_k as its topics carry it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// η.
    pub pose: Planar,
    /// ν = (u, v, r).
    pub twist: [f64; 3],
    /// η̂ + d.
    pub reference: Planar,
    /// τ = (X, Y, N) commanded over the step.
    pub tau: [f64; 3],
}

/// Vehicle `id`'s message on its topic `t` into `buf`.
pub fn encode_vehicle(buf: &mut Vec<u8>, t: VehicleTopic, stamp: Stamp, id: u32, s: &VehicleState) {
    match t {
        VehicleTopic::Pose => messages::pose_stamped(buf, stamp, MAP_NED, &s.pose),
        VehicleTopic::Odom => {
            messages::odometry(buf, stamp, MAP_NED, &vehicle_frame(id), &s.pose, s.twist)
        }
        VehicleTopic::Wrench => messages::wrench_stamped(buf, stamp, &vehicle_frame(id), s.tau),
        VehicleTopic::Reference => messages::pose_stamped(buf, stamp, MAP_NED, &s.reference),
    }
}

/// The row values the topics read.
#[derive(Debug, Clone, Copy)]
struct Layout {
    eta: usize,
    nu: usize,
    reference: usize,
    leader: usize,
    tau: usize,
}

impl Layout {
    fn new() -> Self {
        Self {
            eta: value_index("x_m"),
            nu: value_index("u_m_s"),
            reference: value_index("ref_x_m"),
            leader: value_index("leader_x_m"),
            tau: value_index("tau_u_n"),
        }
    }
}

/// The ROS 2 topics of one run, fed by the recorder (a [`Sink`]), put to a [`Publish`].
pub struct Topics<P: Publish> {
    out: P,
    index: Index,
    n: u32,
    cadence: Cadence,
    dt_ns: u64,
    a0: Mat6,
    hulls: Vec<Hull>,
    /// Topics another publisher owns (vehicles driven from ROS 2, and then `/clock`).
    skip: Vec<bool>,
    layout: Layout,
    /// The step whose rows are coming in, and its vehicles' poses so far.
    pending: Option<u64>,
    poses: Vec<Planar>,
    leader: Planar,
    /// The links of the last two steps (k, edges j → i).
    edges: [(u64, Vec<(u32, u32)>); 2],
    /// A row's values followed by the leader's χ₀ (what is held for the end).
    scratch: Vec<f64>,
    buf: Vec<u8>,
    closed: bool,
}

impl<P: Publish> Topics<P> {
    /// The topics of `plan`'s run into `out`, leaving vehicles `external`'s state topics and
    /// (if there are any) `/clock` to their driver.
    pub fn new(plan: &Plan, out: P, external: &[u32]) -> Self {
        let s = &plan.scenario;
        let n = plan.topology.agents();
        let index = Index::new(n);
        let skip = driven_topics(n, external);
        Self {
            out,
            index,
            n,
            cadence: Cadence::new(
                crate::check::whole_steps(s.output.log_interval_s, s.dt_s)
                    .expect("validated interval"),
                n as usize,
            ),
            dt_ns: dt_ns(s.dt_s),
            a0: crate::model::leader::a0_matrix(&s.leader.a0),
            hulls: (1..=n)
                .map(|i| Hull::of_mass(s.vehicle(i).expect("validated").mass_kg))
                .collect(),
            skip,
            layout: Layout::new(),
            pending: None,
            poses: vec![Planar::default(); n as usize],
            leader: Planar::default(),
            edges: [(u64::MAX, Vec::new()), (u64::MAX, Vec::new())],
            scratch: Vec::new(),
            buf: Vec::with_capacity(1024),
            closed: false,
        }
    }

    fn put(&mut self, topic: usize, ns: u64) -> Result<(), OutputError> {
        if self.skip[topic] {
            return Ok(());
        }
        self.out.put(topic, ns, &self.buf)
    }

    /// Agent `id`'s row of step k: `values` then χ₀ (the scratch layout).
    fn log_row(&mut self, k: u64, id: u32, v: &[f64]) -> Result<(), OutputError> {
        let first = self.pending != Some(k);
        if self.pending.is_some_and(|p| p != k) {
            // A step whose last agents' rows were not logged (the end's held rows).
            self.step_done()?;
        }
        self.pending = Some(k);
        let ns = k * self.dt_ns;
        let stamp = Stamp::of_ns(ns);
        let l = self.layout;
        let planar = |i: usize| Planar {
            x: v[i],
            y: v[i + 1],
            psi: v[i + 2],
        };
        let chi0 = &v[v.len() - 6..];
        if first {
            self.leader = planar(l.leader);
            let chi0 = Vec6::from_column_slice(chi0);
            let rate = (self.a0 * chi0).fixed_rows::<3>(0).into_owned();
            let (s, c) = libm::sincos(self.leader.psi);
            let twist = [
                c * rate[0] + s * rate[1],
                -s * rate[0] + c * rate[1],
                rate[2],
            ];
            messages::pose_stamped(&mut self.buf, stamp, MAP_NED, &self.leader);
            self.put(self.index.leader_pose(), ns)?;
            messages::odometry(&mut self.buf, stamp, MAP_NED, LEADER, &self.leader, twist);
            self.put(self.index.leader_odom(), ns)?;
        }
        let state = VehicleState {
            pose: planar(l.eta),
            twist: [v[l.nu], v[l.nu + 1], v[l.nu + 2]],
            reference: planar(l.reference),
            tau: [v[l.tau], v[l.tau + 1], v[l.tau + 2]],
        };
        self.poses[id as usize - 1] = state.pose;
        for t in VehicleTopic::ALL {
            encode_vehicle(&mut self.buf, t, stamp, id, &state);
            self.put(self.index.vehicle(id, t), ns)?;
        }
        if id == self.n {
            self.step_done()?;
        }
        Ok(())
    }

    /// The step's `/tf`, markers and `/clock`, after its last row.
    fn step_done(&mut self) -> Result<(), OutputError> {
        let Some(k) = self.pending.take() else {
            return Ok(());
        };
        let ns = k * self.dt_ns;
        let stamp = Stamp::of_ns(ns);
        let mut tf = Vec::with_capacity(self.n as usize + 2);
        tf.push(Transform {
            parent: MAP,
            child: MAP_NED.into(),
            translation: [0.0; 3],
            rotation: NED_IN_ENU,
        });
        tf.push(Transform::planar(MAP_NED, LEADER.into(), &self.leader));
        for (i, p) in self.poses.iter().enumerate() {
            tf.push(Transform::planar(MAP_NED, vehicle_frame(i as u32 + 1), p));
        }
        messages::tf_message(&mut self.buf, stamp, &tf);
        self.put(self.index.tf(), ns)?;
        let markers = self.markers(k);
        messages::marker_array(&mut self.buf, stamp, MAP_NED, &markers);
        self.put(self.index.markers(), ns)?;
        messages::clock(&mut self.buf, stamp);
        self.put(self.index.clock(), ns)
    }

    /// Step k's markers: a hull per vehicle (in its colour, as in the figures), the leader,
    /// and one line per link j → i of the epoch.
    fn markers(&self, k: u64) -> Vec<Marker> {
        let mut m = Vec::with_capacity(self.n as usize + 2);
        for (i, (p, h)) in self.poses.iter().zip(&self.hulls).enumerate() {
            let c = crate::output::figures::chart::agent_color(i as u32 + 1);
            m.push(Marker {
                ns: "hulls",
                id: i as i32 + 1,
                shape: Shape::Sphere,
                pose: *p,
                scale: [h.length_m, h.diameter_m, h.diameter_m],
                color: [
                    f32::from(c.0) / 255.0,
                    f32::from(c.1) / 255.0,
                    f32::from(c.2) / 255.0,
                    1.0,
                ],
                points: Vec::new(),
            });
        }
        m.push(Marker {
            ns: "leader",
            id: 0,
            shape: Shape::Sphere,
            pose: self.leader,
            scale: [0.5, 0.5, 0.5],
            color: [0.5, 0.5, 0.5, 1.0],
            points: Vec::new(),
        });
        let at = |node: u32| {
            let p = if node == 0 {
                self.leader
            } else {
                self.poses[node as usize - 1]
            };
            [p.x, p.y]
        };
        let edges = self.edges.iter().find(|(ek, _)| *ek == k);
        let points = edges
            .map(|(_, e)| e.iter().flat_map(|&(j, i)| [at(j), at(i)]).collect())
            .unwrap_or_default();
        m.push(Marker {
            ns: "links",
            id: 0,
            shape: Shape::LineList,
            pose: Planar::default(),
            scale: [0.05, 0.0, 0.0],
            color: [0.6, 0.6, 0.6, 0.8],
            points,
        });
        m
    }

    fn close(&mut self, status: &str) -> Result<(), OutputError> {
        if std::mem::replace(&mut self.closed, true) {
            return Ok(());
        }
        self.step_done()?;
        for idx in 0..self.n as usize {
            if let Some((k, _, v)) = self.cadence.held(idx) {
                self.log_row(k, idx as u32 + 1, &v)?;
            }
        }
        self.step_done()?;
        self.out.close(status)
    }
}

impl<P: Publish> Sink for Topics<P> {
    fn links(
        &mut self,
        k: u64,
        _positions: &[[f64; 2]],
        monitor: &Monitor,
    ) -> Result<(), OutputError> {
        // Rows come a step late: keep this step's links and the last one's.
        let (k0, k1) = (self.edges[0].0, self.edges[1].0);
        let slot = usize::from(k0 != u64::MAX && (k1 == u64::MAX || k1 < k0));
        let (ek, e) = &mut self.edges[slot];
        *ek = k;
        e.clear();
        for idx in 0..monitor.agents() {
            e.extend(monitor.edges(idx).map(|(j, _, _)| (j, idx as u32 + 1)));
        }
        Ok(())
    }

    fn row(&mut self, row: &Row<'_>) -> Result<(), OutputError> {
        let mut v = std::mem::take(&mut self.scratch);
        v.clear();
        v.extend_from_slice(row.values);
        v.extend(row.leader.iter());
        let r = if self.cadence.take(row.step, row.t_s, row.id, &v) {
            self.log_row(row.step, row.id, &v)
        } else {
            Ok(())
        };
        self.scratch = v;
        r
    }

    fn finish(&mut self, end: &End<'_>) -> Result<(), OutputError> {
        let status = match end {
            End::Completed { .. } => "completed",
            End::Stopped { status, .. } => status,
        };
        self.close(status)
    }
}
