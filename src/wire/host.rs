//! The messages of a multi-host run ([`crate::run::hosts`]), in [`super::net`]'s
//! encoding: what the supervisor sends a host daemon ([`Down`]), what a daemon sends back
//! ([`Up`]), the run's plan a daemon accepts only under its key ([`PlanMsg`]) and its answer ([`PlanReply`]), and a daemon's greeting ([`Hello`]).
//!
//! | kind | message | body |
//! |---|---|---|
//! | 10 | [`Down::Control`] | [`Control`] |
//! | 11 | [`Down::Leader`] | [`EstimateMsg`] (node 0) |
//! | 12 | [`Down::Replay`] | to u32, [`EstimateMsg`] |
//! | 13 | [`Down::Wake`] | agent u32 |
//! | 14 | [`Down::Spawn`] | agent u32, incarnation u32, rejoin? u8 (then step u64, η 3, ν 3, χ̂ 6, Â 36 × f64) |
//! | 15 | [`Down::Kill`] | agent u32 |
//! | 16 | [`Down::Sweep`] | — |
//! | 17 | [`Down::StopAll`] | grace ms u64 |
//! | 18 | [`Down::Marker`] | seq u64 |
//! | 19 | [`Down::Estimates`] | from host u32, to u32, list of [`EstimateMsg`] (from another host) |
//! | 20 | [`Down::End`] | — |
//! | 21 | [`Down::Adopt`] | lost host u32, host of every agent (list of u32), W̄ files (list of agent u32 + bytes) |
//! | 22 | [`Down::Medium`] | to u32, list of [`FateMsg`] (then a wakeup) |
//! | 30 | [`Up::Records`] | list of (agent u32, [`Record`]) |
//! | 31 | [`Up::Final`] | agent u32, state f64 list, peak RSS KiB u64 (0: unknown), W̄ file bytes (empty: none) |
//! | 32 | [`Up::Exited`] | agent u32, how u8 (0 status, 1 bad input, 2 diverged, 3 killed), code i32 as u32 (−1: none) |
//! | 33 | [`Up::MarkerDone`] | seq u64 |
//! | 34 | [`Up::Stopped`] | — |
//! | 35 | [`Up::Failed`] | text |
//! | 36 | [`Up::Linked`] | — |
//! | 37 | [`Up::Ended`] | — |
//! | 38 | [`Up::Rejected`] | list of (key expression text, reason text, count u64) |
//! | 40 | [`PlanMsg`] | run id, host, resolved.toml (text), window u64, trivial u8, hosts (list of text), host of every agent (list of u32), W̄ files (list of agent u32 + bytes), run nonce 32 bytes, challenge 16 bytes, daemon zid (text), listen endpoint (text), expiry Unix ms u64, encrypt u8 |
//! | 41 | [`PlanReply::Accepted`] | — |
//! | 42 | [`PlanReply::Refused`] | text |
//! | 43 | [`Hello`] | listen endpoint (text), shoal version (text), key u8 (1: it has a key file), challenge 16 bytes, query 16 bytes |
//!
//! With a key file every one of them travels sealed ([`super::sealed`]); a plan, a greeting
//! and a refusal of a plan that did not open travel as they are in a run without one.

use super::net::{DecodeError, Reader, Writer};
use super::{Control, EstimateMsg, FateMsg, Record, Rejoin};
use crate::exit::AgentExit;
use crate::model::observer::Estimate;
use crate::{Mat6, Vec6};

/// What the supervisor (or, for [`Down::Estimates`], another host) sends a host daemon.
#[derive(Debug, Clone, PartialEq)]
pub enum Down {
    /// The control state, for every agent of the host (then each is woken).
    Control(Control),
    /// Node 0's estimate.
    Leader(EstimateMsg),
    /// An estimate for agent `to`'s replay service (no wakeup).
    Replay {
        /// The agent.
        to: u32,
        /// The estimate.
        m: EstimateMsg,
    },
    /// Wake an agent.
    Wake(u32),
    /// Start a process of an agent.
    Spawn {
        /// The agent.
        id: u32,
        /// Its incarnation.
        incarnation: u32,
        /// Where a restart joins.
        rejoin: Option<Rejoin>,
    },
    /// SIGKILL an agent's process.
    Kill(u32),
    /// Clean up after processes that have gone.
    Sweep,
    /// Wait up to the grace for every process to exit, then kill the rest; answer
    /// [`Up::Stopped`].
    StopAll {
        /// The grace, ms.
        grace_ms: u64,
    },
    /// Forward every record taken so far, then answer [`Up::MarkerDone`].
    Marker(u64),
    /// Estimates of another host's agents for agent `to` (into its replay service, then a
    /// wakeup).
    Estimates {
        /// The index of the host that sends them (what a lost host still sends is dropped).
        from: u32,
        /// The agent.
        to: u32,
        /// The estimates.
        list: Vec<EstimateMsg>,
    },
    /// The run is over: stop everything and clean up.
    End,
    /// Host `lost` is gone (host failover): from now on the agents are where `host_of` says,
    /// nothing more from `lost` counts, and `weights` are the W̄ files of the agents this
    /// host takes over.
    Adopt {
        /// The index of the lost host.
        lost: u32,
        /// The host index of agent i at i − 1.
        host_of: Vec<u32>,
        /// The W̄ files of the agents new to this host, by agent.
        weights: Vec<(u32, Vec<u8>)>,
    },
    /// The shared medium's fates for agent `to` (into its medium service, in order), then a
    /// wakeup.
    Medium {
        /// The agent.
        to: u32,
        /// The fates, a round's end last.
        fates: Vec<FateMsg>,
    },
}

/// What a host daemon sends the supervisor.
#[derive(Debug, Clone, PartialEq)]
pub enum Up {
    /// Records of the host's agents, in the order each agent published them.
    Records(Vec<(u32, Record)>),
    /// An agent's final state (before the records that include its FINISHED signal).
    Final {
        /// The agent.
        agent: u32,
        /// [`crate::model::agent::Agent::final_state`].
        state: Vec<f64>,
        /// Its process's peak resident memory, KiB.
        peak_rss_kib: Option<u64>,
        /// The W̄ file it saved, if it learned one.
        wbar: Option<Vec<u8>>,
    },
    /// An agent's process has exited (after every record it sent).
    Exited {
        /// The agent.
        agent: u32,
        /// How.
        exit: AgentExit,
    },
    /// Every record before the marker has been sent.
    MarkerDone(u64),
    /// Every process of the host has exited.
    Stopped,
    /// The host cannot go on with the run.
    Failed(String),
    /// The host reaches every other host of the run and is ready.
    Linked,
    /// After [`Down::End`]: the host has stopped and removed everything of the run.
    Ended,
    /// What the host refused so far, by key expression and reason (before
    /// [`Up::Stopped`], and whenever it changed): cumulative counts.
    Rejected(Vec<(String, String, u64)>),
}

/// A run's plan for one host.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanMsg {
    /// Names the run.
    pub run_id: String,
    /// This host's name (hosts.toml).
    pub host: String,
    /// `resolved.toml`'s text.
    pub resolved: String,
    /// The run's window.
    pub window: u64,
    /// Benchmarks only: trivial agents.
    pub trivial: bool,
    /// Every host's name, by index.
    pub hosts: Vec<String>,
    /// The host index of agent i at i − 1.
    pub host_of: Vec<u32>,
    /// The W̄ files this host's agents may load (recall, restarts), by agent.
    pub weights: Vec<(u32, Vec<u8>)>,
    /// The run's fresh nonce: the salt of its run key ([`super::sealed::Key::run_key`]).
    pub nonce: [u8; 32],
    /// The daemon's challenge from its greeting: a daemon runs a plan with its current
    /// challenge only, and draws a new one once a plan opened (a replayed plan is refused).
    pub challenge: [u8; 16],
    /// The zenoh id of the daemon it is for.
    pub daemon: String,
    /// The `--listen` endpoint of the daemon it is for.
    pub listen: String,
    /// When it expires, ms since the Unix epoch (the supervisor's clock).
    pub expires_unix_ms: u64,
    /// Whether the run's messages are encrypted (the plan was, if so).
    pub encrypt: bool,
}

/// A host's answer to a plan.
#[derive(Debug, Clone, PartialEq)]
pub enum PlanReply {
    /// It runs it.
    Accepted,
    /// It does not, and why.
    Refused(String),
}

/// A host daemon's greeting: how the supervisor matches it to hosts.toml.
#[derive(Debug, Clone, PartialEq)]
pub struct Hello {
    /// `--listen` as given.
    pub listen: String,
    /// The daemon's shoal version.
    pub version: String,
    /// Whether it has a key file.
    pub keyed: bool,
    /// The challenge a plan for it must carry ([`PlanMsg::challenge`]).
    pub challenge: [u8; 16],
    /// The query's nonce it answers (a greeting is not replayed to another query).
    pub query: [u8; 16],
}

fn put_rejoin(w: &mut Writer, r: &Option<Rejoin>) {
    match r {
        None => w.u8(0),
        Some(r) => {
            w.u8(1);
            w.u64(r.step);
            w.f64s(&r.eta);
            w.f64s(&r.nu);
            w.f64s(r.estimate.chi.as_slice());
            w.f64s(r.estimate.a.as_slice());
        }
    }
}

fn get_rejoin(r: &mut Reader<'_>) -> Result<Option<Rejoin>, DecodeError> {
    match r.u8("spawn.rejoin")? {
        0 => Ok(None),
        1 => {
            let step = r.u64("spawn.rejoin.step")?;
            let eta = r.f64s("spawn.rejoin.eta")?;
            let nu = r.f64s("spawn.rejoin.nu")?;
            let chi: [f64; 6] = r.f64s("spawn.rejoin.chi")?;
            let a: [f64; 36] = r.f64s("spawn.rejoin.a")?;
            Ok(Some(Rejoin {
                step,
                eta,
                nu,
                estimate: Estimate {
                    chi: Vec6::from(chi),
                    a: Mat6::from_column_slice(&a),
                },
            }))
        }
        v => Err(DecodeError::Invalid {
            what: "spawn",
            field: "rejoin",
            detail: format!("is {v}, not 0 or 1"),
        }),
    }
}

impl Down {
    /// The message's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w;
        match self {
            Down::Control(c) => {
                w = Writer::message(10);
                w.put(c);
            }
            Down::Leader(m) => {
                w = Writer::message(11);
                w.put(m);
            }
            Down::Replay { to, m } => {
                w = Writer::message(12);
                w.u32(*to);
                w.put(m);
            }
            Down::Wake(id) => {
                w = Writer::message(13);
                w.u32(*id);
            }
            Down::Spawn {
                id,
                incarnation,
                rejoin,
            } => {
                w = Writer::message(14);
                w.u32(*id);
                w.u32(*incarnation);
                put_rejoin(&mut w, rejoin);
            }
            Down::Kill(id) => {
                w = Writer::message(15);
                w.u32(*id);
            }
            Down::Sweep => w = Writer::message(16),
            Down::StopAll { grace_ms } => {
                w = Writer::message(17);
                w.u64(*grace_ms);
            }
            Down::Marker(seq) => {
                w = Writer::message(18);
                w.u64(*seq);
            }
            Down::Estimates { from, to, list } => {
                w = Writer::message(19);
                w.u32(*from);
                w.u32(*to);
                w.len(list.len());
                for m in list {
                    w.put(m);
                }
            }
            Down::End => w = Writer::message(20),
            Down::Adopt {
                lost,
                host_of,
                weights,
            } => {
                w = Writer::message(21);
                w.u32(*lost);
                w.len(host_of.len());
                for &h in host_of {
                    w.u32(h);
                }
                w.len(weights.len());
                for (agent, bytes) in weights {
                    w.u32(*agent);
                    w.bytes(bytes);
                }
            }
            Down::Medium { to, fates } => {
                w = Writer::message(22);
                w.u32(*to);
                w.len(fates.len());
                for f in fates {
                    w.put(f);
                }
            }
        }
        w.into_bytes()
    }

    /// Reads a message.
    pub fn from_bytes(b: &[u8]) -> Result<Self, DecodeError> {
        let (kind, mut r) = Reader::message(b, "message to a host")?;
        let m = match kind {
            10 => Down::Control(r.get()?),
            11 => Down::Leader(r.get()?),
            12 => Down::Replay {
                to: r.u32("replay.to")?,
                m: r.get()?,
            },
            13 => Down::Wake(r.u32("wake.agent")?),
            14 => Down::Spawn {
                id: r.u32("spawn.agent")?,
                incarnation: r.u32("spawn.incarnation")?,
                rejoin: get_rejoin(&mut r)?,
            },
            15 => Down::Kill(r.u32("kill.agent")?),
            16 => Down::Sweep,
            17 => Down::StopAll {
                grace_ms: r.u64("stop.grace_ms")?,
            },
            18 => Down::Marker(r.u64("marker.seq")?),
            19 => {
                let from = r.u32("estimates.from")?;
                let to = r.u32("estimates.to")?;
                let n = r.len("estimates.list", 8)?;
                let list = (0..n).map(|_| r.get()).collect::<Result<_, _>>()?;
                Down::Estimates { from, to, list }
            }
            20 => Down::End,
            21 => {
                let lost = r.u32("adopt.lost")?;
                let n = r.len("adopt.host_of", 4)?;
                let host_of = (0..n)
                    .map(|_| r.u32("adopt.host_of"))
                    .collect::<Result<_, _>>()?;
                let n = r.len("adopt.weights", 8)?;
                let mut weights = Vec::with_capacity(n);
                for _ in 0..n {
                    weights.push((
                        r.u32("adopt.weights.agent")?,
                        r.bytes("adopt.weights.file")?.to_vec(),
                    ));
                }
                Down::Adopt {
                    lost,
                    host_of,
                    weights,
                }
            }
            22 => {
                let to = r.u32("medium.to")?;
                let n = r.len("medium.fates", 32)?;
                let fates = (0..n).map(|_| r.get()).collect::<Result<_, _>>()?;
                Down::Medium { to, fates }
            }
            kind => return Err(DecodeError::Kind { kind }),
        };
        r.finish()?;
        Ok(m)
    }
}

fn exit_code(e: AgentExit) -> (u8, u32) {
    let code = |c: Option<i32>| c.map_or(u32::MAX, |c| c as u32);
    match e {
        AgentExit::Status(c) => (0, c as u32),
        AgentExit::BadInput => (1, u32::MAX),
        AgentExit::Diverged => (2, u32::MAX),
        AgentExit::Killed(s) => (3, code(s)),
    }
}

impl Up {
    /// The message's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w;
        match self {
            Up::Records(list) => {
                w = Writer::message(30);
                w.len(list.len());
                for (agent, rec) in list {
                    w.u32(*agent);
                    w.put(rec);
                }
            }
            Up::Final {
                agent,
                state,
                peak_rss_kib,
                wbar,
            } => {
                w = Writer::message(31);
                w.u32(*agent);
                w.f64_list(state);
                w.u64(peak_rss_kib.unwrap_or(0));
                w.bytes(wbar.as_deref().unwrap_or(&[]));
            }
            Up::Exited { agent, exit } => {
                w = Writer::message(32);
                w.u32(*agent);
                let (how, code) = exit_code(*exit);
                w.u8(how);
                w.u32(code);
            }
            Up::MarkerDone(seq) => {
                w = Writer::message(33);
                w.u64(*seq);
            }
            Up::Stopped => w = Writer::message(34),
            Up::Failed(why) => {
                w = Writer::message(35);
                w.str(why);
            }
            Up::Linked => w = Writer::message(36),
            Up::Ended => w = Writer::message(37),
            Up::Rejected(list) => {
                w = Writer::message(38);
                w.len(list.len());
                for (key, why, n) in list {
                    w.str(key);
                    w.str(why);
                    w.u64(*n);
                }
            }
        }
        w.into_bytes()
    }

    /// Reads a message.
    pub fn from_bytes(b: &[u8]) -> Result<Self, DecodeError> {
        let (kind, mut r) = Reader::message(b, "message from a host")?;
        let m = match kind {
            30 => {
                let n = r.len("records", 8)?;
                let mut list = Vec::with_capacity(n);
                for _ in 0..n {
                    list.push((r.u32("records.agent")?, r.get()?));
                }
                Up::Records(list)
            }
            31 => {
                let agent = r.u32("final.agent")?;
                let state = r.f64_list("final.state")?;
                let rss = r.u64("final.peak_rss_kib")?;
                let wbar = r.bytes("final.wbar")?;
                Up::Final {
                    agent,
                    state,
                    peak_rss_kib: (rss > 0).then_some(rss),
                    wbar: (!wbar.is_empty()).then(|| wbar.to_vec()),
                }
            }
            32 => {
                let agent = r.u32("exited.agent")?;
                let how = r.u8("exited.how")?;
                let code = r.u32("exited.code")?;
                let signal = (code != u32::MAX).then_some(code as i32);
                let exit = match how {
                    0 => AgentExit::Status(code as i32),
                    // One encoding per exit: these two carry no code.
                    1 | 2 if code != u32::MAX => {
                        return Err(DecodeError::Invalid {
                            what: "exited",
                            field: "code",
                            detail: format!("is {code}, not u32::MAX (none) for how {how}"),
                        });
                    }
                    1 => AgentExit::BadInput,
                    2 => AgentExit::Diverged,
                    3 => AgentExit::Killed(signal),
                    v => {
                        return Err(DecodeError::Invalid {
                            what: "exited",
                            field: "how",
                            detail: format!("is {v}, not 0..=3"),
                        });
                    }
                };
                Up::Exited { agent, exit }
            }
            33 => Up::MarkerDone(r.u64("marker.seq")?),
            34 => Up::Stopped,
            35 => Up::Failed(r.str("failed.why")?.to_string()),
            36 => Up::Linked,
            37 => Up::Ended,
            38 => {
                let n = r.len("rejected", 16)?;
                let mut list = Vec::with_capacity(n);
                for _ in 0..n {
                    list.push((
                        r.str("rejected.key")?.to_string(),
                        r.str("rejected.why")?.to_string(),
                        r.u64("rejected.count")?,
                    ));
                }
                Up::Rejected(list)
            }
            kind => return Err(DecodeError::Kind { kind }),
        };
        r.finish()?;
        Ok(m)
    }
}

impl PlanMsg {
    /// The plan's bytes (sign them to send them).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::message(40);
        w.str(&self.run_id);
        w.str(&self.host);
        w.str(&self.resolved);
        w.u64(self.window);
        w.flag(self.trivial);
        w.len(self.hosts.len());
        for h in &self.hosts {
            w.str(h);
        }
        w.len(self.host_of.len());
        for &h in &self.host_of {
            w.u32(h);
        }
        w.len(self.weights.len());
        for (agent, bytes) in &self.weights {
            w.u32(*agent);
            w.bytes(bytes);
        }
        w.raw(&self.nonce);
        w.raw(&self.challenge);
        w.str(&self.daemon);
        w.str(&self.listen);
        w.u64(self.expires_unix_ms);
        w.flag(self.encrypt);
        w.into_bytes()
    }

    /// Reads a plan.
    pub fn from_bytes(b: &[u8]) -> Result<Self, DecodeError> {
        let (kind, mut r) = Reader::message(b, "plan")?;
        if kind != 40 {
            return Err(DecodeError::Kind { kind });
        }
        let run_id = r.str("run_id")?.to_string();
        let host = r.str("host")?.to_string();
        let resolved = r.str("resolved")?.to_string();
        let window = r.u64("window")?;
        let trivial = r.flag("trivial")?;
        let n = r.len("hosts", 4)?;
        let hosts = (0..n)
            .map(|_| r.str("hosts").map(str::to_string))
            .collect::<Result<Vec<_>, _>>()?;
        let n = r.len("host_of", 4)?;
        let host_of = (0..n)
            .map(|_| r.u32("host_of"))
            .collect::<Result<Vec<_>, _>>()?;
        let n = r.len("weights", 8)?;
        let mut weights = Vec::with_capacity(n);
        for _ in 0..n {
            weights.push((r.u32("weights.agent")?, r.bytes("weights.file")?.to_vec()));
        }
        let nonce = r.raw("nonce")?;
        let challenge = r.raw("challenge")?;
        let daemon = r.str("daemon")?.to_string();
        let listen = r.str("listen")?.to_string();
        let expires_unix_ms = r.u64("expires_unix_ms")?;
        let encrypt = r.flag("encrypt")?;
        r.finish()?;
        if let Some(&bad) = host_of.iter().find(|&&h| h as usize >= hosts.len()) {
            return Err(DecodeError::Invalid {
                what: "plan",
                field: "host_of",
                detail: format!("names host {bad} of {}", hosts.len()),
            });
        }
        Ok(Self {
            run_id,
            host,
            resolved,
            window,
            trivial,
            hosts,
            host_of,
            weights,
            nonce,
            challenge,
            daemon,
            listen,
            expires_unix_ms,
            encrypt,
        })
    }
}

impl PlanReply {
    /// The reply's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            PlanReply::Accepted => Writer::message(41).into_bytes(),
            PlanReply::Refused(why) => {
                let mut w = Writer::message(42);
                w.str(why);
                w.into_bytes()
            }
        }
    }

    /// Reads a reply.
    pub fn from_bytes(b: &[u8]) -> Result<Self, DecodeError> {
        let (kind, mut r) = Reader::message(b, "plan reply")?;
        let m = match kind {
            41 => PlanReply::Accepted,
            42 => PlanReply::Refused(r.str("refused.why")?.to_string()),
            kind => return Err(DecodeError::Kind { kind }),
        };
        r.finish()?;
        Ok(m)
    }
}

impl Hello {
    /// The greeting's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::message(43);
        w.str(&self.listen);
        w.str(&self.version);
        w.flag(self.keyed);
        w.raw(&self.challenge);
        w.raw(&self.query);
        w.into_bytes()
    }

    /// Reads a greeting.
    pub fn from_bytes(b: &[u8]) -> Result<Self, DecodeError> {
        let (kind, mut r) = Reader::message(b, "hello")?;
        if kind != 43 {
            return Err(DecodeError::Kind { kind });
        }
        let h = Self {
            listen: r.str("listen")?.to_string(),
            version: r.str("version")?.to_string(),
            keyed: r.flag("keyed")?,
            challenge: r.raw("challenge")?,
            query: r.raw("query")?,
        };
        r.finish()?;
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(step: u64) -> EstimateMsg {
        let mut m = EstimateMsg::new(
            step,
            3,
            1,
            &crate::model::agent::Message::of_leader(Estimate::zero()),
        );
        m.chi[2] = -0.0;
        m.a[7] = f64::from_bits(0x7ff8_0000_0000_0001);
        m.position = [1.5, -2.25];
        m
    }

    fn bits(m: &EstimateMsg) -> Vec<u64> {
        m.chi
            .iter()
            .chain(&m.a)
            .chain(&m.position)
            .map(|x| x.to_bits())
            .collect()
    }

    #[test]
    fn every_message_reads_back_as_written() {
        let rejoin = Rejoin {
            step: 40,
            eta: [1.0, 2.0, 0.5],
            nu: [0.1, -0.2, 0.3],
            estimate: Estimate {
                chi: Vec6::from([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                a: Mat6::from_fn(|i, j| (i * 6 + j) as f64),
            },
        };
        let downs = [
            Down::Control(Control {
                seq: 9,
                frontier: 64,
                phase: 1,
                _pad: 0,
            }),
            Down::Leader(estimate(5)),
            Down::Replay {
                to: 4,
                m: estimate(6),
            },
            Down::Wake(2),
            Down::Spawn {
                id: 3,
                incarnation: 2,
                rejoin: Some(rejoin),
            },
            Down::Spawn {
                id: 1,
                incarnation: 0,
                rejoin: None,
            },
            Down::Kill(5),
            Down::Sweep,
            Down::StopAll { grace_ms: 2000 },
            Down::Marker(77),
            Down::Estimates {
                from: 1,
                to: 1,
                list: vec![estimate(1), estimate(2)],
            },
            Down::End,
            Down::Adopt {
                lost: 2,
                host_of: vec![0, 1, 1, 0],
                weights: vec![(3, vec![1, 2, 3]), (4, Vec::new())],
            },
            Down::Medium {
                to: 3,
                fates: vec![
                    FateMsg {
                        round: 40,
                        step: 38,
                        arrival: FateMsg::LOST,
                        from: 2,
                        kind: crate::wire::fate_kind::FATE,
                    },
                    FateMsg::end(40, 55),
                ],
            },
        ];
        for d in &downs {
            let back = Down::from_bytes(&d.to_bytes()).unwrap();
            match (d, &back) {
                (Down::Leader(a), Down::Leader(b)) => assert_eq!(bits(a), bits(b)),
                _ => assert_eq!(format!("{d:?}"), format!("{back:?}")),
            }
        }
        let ups = [
            Up::Records(vec![
                (2, Record::signal(1, 0, 3)),
                (5, Record::signal(2, 1, 4)),
            ]),
            Up::Final {
                agent: 3,
                state: vec![1.0, -0.0, 3.5],
                peak_rss_kib: Some(7400),
                wbar: Some(vec![1, 2, 3]),
            },
            Up::Final {
                agent: 1,
                state: vec![],
                peak_rss_kib: None,
                wbar: None,
            },
            Up::Exited {
                agent: 2,
                exit: AgentExit::Killed(Some(9)),
            },
            Up::Exited {
                agent: 2,
                exit: AgentExit::Status(1),
            },
            Up::Exited {
                agent: 4,
                exit: AgentExit::Diverged,
            },
            Up::MarkerDone(77),
            Up::Stopped,
            Up::Failed("agent binary missing".into()),
            Up::Linked,
            Up::Ended,
            Up::Rejected(vec![("shoal/run/r/up/a".into(), "forged".into(), 12)]),
        ];
        for u in &ups {
            let back = Up::from_bytes(&u.to_bytes()).unwrap();
            assert_eq!(format!("{u:?}"), format!("{back:?}"));
        }
        let plan = PlanMsg {
            run_id: "ring-1".into(),
            host: "b".into(),
            resolved: "mode = \"learn\"\n".into(),
            window: 32,
            trivial: false,
            hosts: vec!["a".into(), "b".into()],
            host_of: vec![0, 1, 1, 0, 0],
            weights: vec![(2, vec![9; 10])],
            nonce: [3; 32],
            challenge: [4; 16],
            daemon: "a1b2".into(),
            listen: "tcp/127.0.0.1:7501".into(),
            expires_unix_ms: 1_800_000_000_000,
            encrypt: true,
        };
        assert_eq!(PlanMsg::from_bytes(&plan.to_bytes()).unwrap(), plan);
        for r in [PlanReply::Accepted, PlanReply::Refused("wrong key".into())] {
            assert_eq!(PlanReply::from_bytes(&r.to_bytes()).unwrap(), r);
        }
        let h = hello();
        assert_eq!(Hello::from_bytes(&h.to_bytes()).unwrap(), h);
    }

    #[test]
    fn bad_messages_are_refused_naming_what() {
        let mut plan = PlanMsg {
            run_id: "r".into(),
            host: "a".into(),
            resolved: String::new(),
            window: 2,
            trivial: true,
            hosts: vec!["a".into()],
            host_of: vec![0, 1],
            weights: vec![],
            nonce: [0; 32],
            challenge: [0; 16],
            daemon: String::new(),
            listen: String::new(),
            expires_unix_ms: 0,
            encrypt: false,
        };
        let e = PlanMsg::from_bytes(&plan.to_bytes()).unwrap_err();
        assert!(e.to_string().contains("host_of"), "{e}");
        plan.host_of = vec![0];
        let b = plan.to_bytes();
        let e = PlanMsg::from_bytes(&b[..b.len() - 1]).unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { .. }), "{e}");
        let e = Down::from_bytes(&Up::Stopped.to_bytes()).unwrap_err();
        assert_eq!(e, DecodeError::Kind { kind: 34 });
        let mut b = Down::Sweep.to_bytes();
        b.push(0);
        assert!(matches!(
            Down::from_bytes(&b).unwrap_err(),
            DecodeError::Trailing { extra: 1, .. }
        ));
    }

    /// Found by the fuzzer (issue 24): an exit without a code decoded whatever code it
    /// carried, so two encodings meant one message.
    #[test]
    fn an_exit_without_a_code_has_one_encoding() {
        for exit in [AgentExit::BadInput, AgentExit::Diverged] {
            let mut b = Up::Exited { agent: 1, exit }.to_bytes();
            assert_eq!(Up::from_bytes(&b).unwrap(), Up::Exited { agent: 1, exit });
            let n = b.len();
            b[n - 4..].copy_from_slice(&93u32.to_le_bytes());
            let e = Up::from_bytes(&b).unwrap_err().to_string();
            assert!(e.contains("`code` is 93"), "{e}");
        }
    }

    fn hello() -> Hello {
        Hello {
            listen: "tcp/127.0.0.1:7501".into(),
            version: "0.1.0".into(),
            keyed: true,
            challenge: [1; 16],
            query: [2; 16],
        }
    }

    /// Found by the fuzzer (issue 24; libfuzzer/regressions/wire_host): a flag read any
    /// non-zero byte as true, so a greeting had 255 encodings of `keyed`.
    #[test]
    fn a_flag_is_0_or_1_and_nothing_else() {
        let h = hello();
        let mut b = h.to_bytes();
        let at = b.len() - 33;
        assert_eq!(
            b[at], 1,
            "keyed is the byte before the challenge and the query"
        );
        b[at] = 43;
        let e = Hello::from_bytes(&b).unwrap_err().to_string();
        assert!(e.contains("`keyed` is 43, not 0 or 1"), "{e}");
    }
}
