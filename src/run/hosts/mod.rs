//! The multi-host backend: the same lockstep across machines over zenoh. Inside a host
//! everything is the iceoryx2 backend's ([`super::ipc`]): one process per agent, started
//! and watched by the host's daemon (`shoal-host`, [`daemon`]), which creates the run's
//! iceoryx2 services there and plays the supervisor's part towards its agents. Between
//! hosts only the estimates on edges that cross hosts, node 0, the step progress and the
//! records travel, over zenoh, in [`crate::wire::net`]'s explicit little-endian encoding
//! ([`crate::wire::host`]). The supervisor runs no agents: its [`remote::RemoteAgents`] is
//! the [`super::coordinator::Agents`] through which the one coordinator (node 0, the
//! frontier, the records, restarts) reaches them, so the outputs and `final_state_sha256`
//! are the in-process run's for any assignment of agents to hosts.
//!
//! # Keys (zenoh key expressions)
//!
//! | key | what | from → to |
//! |---|---|---|
//! | `shoal/daemon/<zid>/hello` (queryable) | [`crate::wire::host::Hello`]: the daemon's `--listen` and challenge (sealed with a key) | supervisor ↔ daemon |
//! | `shoal/daemon/<zid>/plan` (queryable) | a sealed [`crate::wire::host::PlanMsg`] → `PlanReply` (sealed) | supervisor ↔ daemon |
//! | `shoal/run/<run>/down/<host>` | [`crate::wire::host::Down`] | supervisor, other hosts → host |
//! | `shoal/run/<run>/up/<host>` | [`crate::wire::host::Up`] | host → supervisor |
//! | `shoal/run/<run>/alive/supervisor` (liveliness) | the supervisor is there | |
//! | `shoal/run/<run>/alive/host/<host>` (liveliness) | the host is there | |
//!
//! # A step across hosts
//!
//! Agent j on host A publishes its t_{k+1} estimate on iceoryx2 and wakes its
//! out-neighbours' `wake` events, as on one machine. For an out-neighbour i on another host
//! B, host A's daemon has a relay thread blocked on `agent/<i>/wake` (nobody else listens on
//! it on A): it takes the estimates of i's in-neighbours on A and sends them to B as one
//! [`crate::wire::host::Down::Estimates`]; B's daemon writes them into `agent/<i>/replay` and
//! wakes i. Records go up in batches whenever an agent notifies `done` (half a window
//! before the frontier, and at the end), as the supervisor takes them on one machine.
//! On the shared medium (decision B29) the supervisor, the ocean, sends an agent its
//! round's fates with its wakeup as one [`crate::wire::host::Down::Medium`]; the host writes
//! them into `agent/<i>/medium` and wakes i.
//!
//! # Order
//!
//! zenoh delivers one publisher's messages in order. A host sends an agent's records before
//! the notice that its process exited, and its final state before the records that hold its
//! FINISHED signal. Before the coordinator replays to a restarted agent it asks the hosts of
//! its in-neighbours for a marker ([`super::coordinator::Agents::flush`]): every record of an
//! estimate a relay sent before the restarted process subscribed is then in, so the replay
//! misses nothing.
//!
//! # Faults
//!
//! An agent that dies on a host is restarted there, as on one machine. A daemon that ends
//! takes its agents with it (`PR_SET_PDEATHSIG`); a supervisor that ends takes every host's
//! agents with it: its liveliness token vanishes (at once if its process died, within the
//! lease if it fell silent) and every daemon stops the run's agents. A host whose token
//! vanishes is failed over ([`failover`]): its agents are crashes to the coordinator at their
//! last recorded boundaries, restarted on the surviving hosts, which learn the new placement
//! and get the W̄ files from one [`crate::wire::host::Down::Adopt`]; what the lost host still
//! sends is dropped, and if it speaks again it is told to end the run. A daemon forwards
//! records every 25 ms as well as on `done`, so that boundary is recent. `--kill-host` does
//! the same at a step boundary, as planned kills ([`failover::schedule`]).

pub mod daemon;
pub mod error;
pub mod failover;
pub mod guard;
pub mod remote;

pub use error::HostsError;
pub(crate) use error::zerr;

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use crate::config::plan::Plan;
use crate::run::coordinator::DEFAULT_STEP_TIMEOUT;
use crate::run::error::RunError;
use crate::world::topology::partition::Partition;

/// The default lease of a zenoh link: a host (or the supervisor) that falls silent is
/// noticed within it.
pub const DEFAULT_LEASE: Duration = Duration::from_millis(1000);

/// How long the supervisor looks for the daemons unless told otherwise
/// ([`MultiHost::find_timeout`]).
pub const DEFAULT_FIND_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a plan may wait to be run: a daemon refuses it after that.
pub const PLAN_LIFETIME: Duration = Duration::from_secs(120);

/// Now, ms since the Unix epoch (a plan's expiry; never in the simulation).
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// One `[[hosts]]` table of hosts.toml.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// The host's name: letters, digits, `-` and `_` (it names zenoh keys and the output).
    pub name: String,
    /// Where its daemon listens, a zenoh endpoint (`tcp/127.0.0.1:7501`).
    pub endpoint: String,
    /// The agents it runs (none given: the supervisor assigns the agents no host names,
    /// with few edges between hosts, [`crate::world::topology::partition`]).
    #[serde(default)]
    pub agents: Option<Vec<u32>>,
}

/// hosts.toml: the machines of a multi-host run.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostsFile {
    /// The hosts, at least one.
    pub hosts: Vec<HostEntry>,
    /// The lease of the supervisor's zenoh links, s (default 1): the hosts notice a
    /// supervisor that fell silent within it. (Each daemon's own lease is its `--lease-s`.)
    #[serde(default = "default_lease_s")]
    pub lease_s: f64,
}

fn default_lease_s() -> f64 {
    DEFAULT_LEASE.as_secs_f64()
}

/// Whether `name` may name a host or a run in a zenoh key.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
}

impl HostsFile {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<Self, HostsError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| HostsError::File {
            file: file.clone(),
            message: format!("cannot read it: {e}"),
        })?;
        Self::parse(&text, &file)
    }

    /// Parses and checks hosts.toml's text (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Self, HostsError> {
        let bad = |message: String| HostsError::File {
            file: file.to_string(),
            message,
        };
        let h: HostsFile =
            toml::from_str(text).map_err(|e| bad(e.to_string().trim_end().into()))?;
        if h.hosts.is_empty() {
            return Err(bad("no hosts: list at least one [[hosts]] table".into()));
        }
        if let Err(why) = lease_from_secs(h.lease_s) {
            return Err(bad(format!("lease_s = {}: {why}", h.lease_s)));
        }
        for (k, e) in h.hosts.iter().enumerate() {
            if !valid_name(&e.name) {
                return Err(bad(format!(
                    "hosts[{k}].name = {:?}: use letters, digits, '-', '_' and '.'",
                    e.name
                )));
            }
            if let Some(first) = h.hosts[..k].iter().position(|o| o.name == e.name) {
                return Err(bad(format!(
                    "hosts[{k}].name = {:?}: hosts[{first}] has that name already",
                    e.name
                )));
            }
            if let Some(first) = h.hosts[..k].iter().position(|o| o.endpoint == e.endpoint) {
                return Err(bad(format!(
                    "hosts[{k}].endpoint = {:?}: hosts[{first}] has that endpoint already",
                    e.endpoint
                )));
            }
            if let Err(why) = check_endpoint(&e.endpoint) {
                return Err(bad(format!(
                    "hosts[{k}].endpoint = {:?}: {why}",
                    e.endpoint
                )));
            }
        }
        Ok(h)
    }

    /// The lease.
    pub fn lease(&self) -> Duration {
        Duration::from_secs_f64(self.lease_s)
    }
}

/// Options of a multi-host run (the supervisor's side).
#[derive(Debug, Clone)]
pub struct MultiHost {
    /// hosts.toml.
    pub hosts: HostsFile,
    /// Where hosts.toml came from (for errors).
    pub hosts_source: String,
    /// The key of the run (the daemons' `--key-file`): every message sealed under it.
    pub key_file: Option<PathBuf>,
    /// With a key file: encrypt the plans and every message of the run (`--encrypt`).
    pub encrypt: bool,
    /// With a key file: authenticate zenoh's links with the key (on unless
    /// `--no-link-auth`; the daemons must agree).
    pub link_auth: bool,
    /// A zenoh configuration file the supervisor's session starts from (QUIC's TLS certificates, say).
    pub zenoh_config: Option<PathBuf>,
    /// Names the run (zenoh keys, every host's iceoryx2 services).
    pub run_id: String,
    /// How long one step may take before the run is stopped.
    pub step_timeout: Duration,
    /// Where the agents load W̄ from (recall, restarts): sent to the hosts.
    pub weights_dir: Option<PathBuf>,
    /// Benchmarks only: trivial agents.
    pub trivial_agents: bool,
    /// The window (`None`: [`super::ipc::default_window`]).
    pub window: Option<u64>,
    /// How long the supervisor looks for the daemons.
    pub find_timeout: Duration,
    /// Hosts to end at a step boundary (`--kill-host NAME@T`), planned by
    /// [`crate::run::Run::new`] ([`prepare`]) into `losses` and the plan's kills.
    pub kill_hosts: Vec<failover::HostKill>,
    /// Planned host losses ([`failover::schedule`]); their agents' kills are in the plan's
    /// faults.
    pub losses: Vec<failover::PlannedLoss>,
    /// Print nothing but errors (no failover notices).
    pub quiet: bool,
}

impl MultiHost {
    /// Options with the defaults (10 s step timeout, 10 s to find the daemons).
    pub fn new(hosts: HostsFile, hosts_source: &str, run_id: String) -> Self {
        Self {
            hosts,
            hosts_source: hosts_source.to_string(),
            key_file: None,
            encrypt: false,
            link_auth: true,
            zenoh_config: None,
            run_id,
            step_timeout: DEFAULT_STEP_TIMEOUT,
            weights_dir: None,
            trivial_agents: false,
            window: None,
            find_timeout: DEFAULT_FIND_TIMEOUT,
            kill_hosts: Vec::new(),
            losses: Vec::new(),
            quiet: false,
        }
    }
}

/// Prepares a multi-host run of `plan` on `mh`'s hosts ([`crate::run::Run::new`]): the key
/// file read, the agents assigned to the hosts ([`remote::assign`]), and the host losses of
/// `mh.kill_hosts` planned ([`failover::schedule`]): their agents' kills added to the plan,
/// the losses to `mh`. Returns the plan and the assignment.
pub fn prepare(plan: Plan, mh: &mut MultiHost) -> Result<(Plan, Partition), RunError> {
    let bad = |e: HostsError| RunError::Backend(e.into());
    match &mh.key_file {
        Some(k) => {
            crate::wire::sealed::Key::load(k).map_err(|e| bad(e.into()))?;
        }
        None if mh.encrypt => {
            return Err(RunError::usage(
                "--encrypt needs --key-file: the run's messages are encrypted under its key",
            ));
        }
        None => {}
    }
    let parts = remote::assign(&plan, mh).map_err(bad)?;
    let Some(first) = mh.kill_hosts.first() else {
        return Ok((plan, parts));
    };
    if mh.weights_dir.is_none() {
        return Err(RunError::usage(format!(
            "--kill-host {first} needs --weights DIR: the host's agents restart elsewhere and reload their W-bar from there"
        )));
    }
    let host_of: Vec<usize> = (1..=plan.topology.agents())
        .map(|i| parts.host_of(i).expect("every agent has a host"))
        .collect();
    let names: Vec<String> = mh.hosts.hosts.iter().map(|h| h.name.clone()).collect();
    let s = &plan.scenario;
    let (losses, kills) = failover::schedule(
        &plan.topology,
        &host_of,
        &names,
        &mh.kill_hosts,
        s.steps(),
        s.dt_s,
    )
    .map_err(|e| RunError::usage(e.to_string()))?;
    let mut faults = plan.faults.clone();
    faults.kills.extend(kills);
    let plan = plan.with_faults(faults)?;
    mh.losses = losses;
    Ok((plan, parts))
}

/// The keys of run `run`.
#[derive(Debug, Clone)]
pub struct Keys {
    run: String,
}

impl Keys {
    /// The keys of run `run`.
    pub fn new(run: &str) -> Self {
        Self { run: run.into() }
    }

    /// What host `host` is sent.
    pub fn down(&self, host: &str) -> String {
        format!("shoal/run/{}/down/{host}", self.run)
    }

    /// What host `host` sends.
    pub fn up(&self, host: &str) -> String {
        format!("shoal/run/{}/up/{host}", self.run)
    }

    /// The supervisor's liveliness token.
    pub fn supervisor_alive(&self) -> String {
        format!("shoal/run/{}/alive/supervisor", self.run)
    }

    /// Host `host`'s liveliness token (`*`: every host's).
    pub fn host_alive(&self, host: &str) -> String {
        format!("shoal/run/{}/alive/host/{host}", self.run)
    }
}

/// A daemon's queryable for its greeting (`*`: every daemon's).
pub fn hello_key(zid: &str) -> String {
    format!("shoal/daemon/{zid}/hello")
}

/// A daemon's queryable for plans.
pub fn plan_key(zid: &str) -> String {
    format!("shoal/daemon/{zid}/plan")
}

/// A lease of `s` seconds, if it is one shoal takes: 0.1 to 60 s (NaN-safe).
pub fn lease_from_secs(s: f64) -> Result<Duration, String> {
    if s.is_finite() && (0.1..=60.0).contains(&s) {
        Ok(Duration::from_secs_f64(s))
    } else {
        Err("must be between 0.1 and 60 s".into())
    }
}

/// Whether `endpoint` is one this build can listen on or connect to: `tcp/ADDR:PORT`, and
/// `quic/ADDR:PORT` (TLS 1.3 over QUIC) with the `quic` feature. zenoh's `tls/…` links are
/// refused, saying why (decision B18). The error says what is expected.
pub fn check_endpoint(endpoint: &str) -> Result<(), String> {
    let protocols: &[&str] = if cfg!(feature = "quic") {
        &["tcp", "quic"]
    } else {
        &["tcp"]
    };
    let (proto, addr) = endpoint.split_once('/').unwrap_or(("", ""));
    let ok = protocols.contains(&proto)
        && addr
            .rsplit_once(':')
            .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if ok {
        Ok(())
    } else if proto == "tls" {
        Err(if cfg!(feature = "quic") {
            "zenoh's tls/ links can stall under a run's two-way traffic (eclipse-zenoh/zenoh#2557); \
             use \"quic/ADDR:PORT\": TLS 1.3 with the same certificates and keys"
        } else {
            "zenoh's tls/ links can stall under a run's two-way traffic (eclipse-zenoh/zenoh#2557); \
             TLS between hosts is QUIC's (\"quic/ADDR:PORT\"), which needs the `quic` feature"
        }
        .into())
    } else if cfg!(feature = "quic") {
        Err(
            "a zenoh TCP or QUIC endpoint, e.g. \"tcp/127.0.0.1:7501\" or \"quic/host:7501\""
                .into(),
        )
    } else {
        Err(
            "a zenoh TCP endpoint, e.g. \"tcp/127.0.0.1:7501\" (QUIC needs the `quic` feature)"
                .into(),
        )
    }
}

/// A zenoh peer configuration: `file`'s if given (certificates and keys for QUIC, say), then
/// multicast scouting off, `listen` and `connect` endpoints, the link lease, and with `gate`
/// the key's link authentication ([`guard::gate`]).
pub fn zenoh_config(
    file: Option<&Path>,
    listen: &[String],
    connect: &[String],
    lease: Duration,
    gate: Option<(&crate::wire::sealed::Key, Option<&Path>)>,
) -> Result<zenoh::Config, HostsError> {
    let mut c = match file {
        Some(p) => zenoh::Config::from_file(p).map_err(|e| HostsError::File {
            file: p.display().to_string(),
            message: format!("not a zenoh configuration: {e}"),
        })?,
        None => zenoh::Config::default(),
    };
    let json = |v: &[String]| serde_json::to_string(v).expect("strings");
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value).map_err(|e| HostsError::Zenoh {
            what: format!("configure {key}"),
            detail: e.to_string(),
        })
    };
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    // Hosts learn of each other by gossip (the supervisor connects to each); with the default
    // strategy both ends of a pair open a link at once, and with link authentication that race
    // left a pair unlinked in about one keyed run in six here. Only the greater zenoh id opens.
    set(
        "scouting/gossip/autoconnect_strategy",
        "{ peer: { to_peer: \"greater-zid\", to_router: \"always\" } }".into(),
    )?;
    if !listen.is_empty() {
        set("listen/endpoints", json(listen))?;
    }
    if !connect.is_empty() {
        set("connect/endpoints", json(connect))?;
    }
    set("transport/link/tx/lease", lease.as_millis().to_string())?;
    if let Some((key, dictionary)) = gate {
        guard::gate(&mut c, key, dictionary)?;
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::check_endpoint;

    #[test]
    fn endpoints_are_tcp_or_quic_and_tls_is_refused_saying_why() {
        assert!(check_endpoint("tcp/127.0.0.1:7501").is_ok());
        assert!(check_endpoint("tcp/host.example:7501").is_ok());
        assert_eq!(
            check_endpoint("quic/127.0.0.1:7501").is_ok(),
            cfg!(feature = "quic")
        );
        let tls = check_endpoint("tls/127.0.0.1:7501").unwrap_err();
        assert!(tls.contains("eclipse-zenoh/zenoh#2557"), "{tls}");
        assert!(tls.contains("quic/ADDR:PORT"), "{tls}");
        for bad in [
            "udp/127.0.0.1:7501",
            "tcp/127.0.0.1",
            "tcp/:7501",
            "tcp/127.0.0.1:70000",
            "quic/127.0.0.1",
            "127.0.0.1:7501",
        ] {
            let e = check_endpoint(bad).unwrap_err();
            assert!(e.starts_with("a zenoh TCP"), "{bad}: {e}");
        }
    }
}
