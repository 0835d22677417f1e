//! The shared medium, `[channel] medium = "shared"` (issue 35, decision B29): one ocean in
//! which every vehicle has one half-duplex modem and every transmission reaches everyone.
//!
//! The runtime, not the agents, decides it (the [`Ocean`] lives in the run loop): the fate of
//! a message depends on every vehicle's true position and on who else was transmitting, which
//! no agent may see. Each step k the loop hands it the transmissions whose send step is k
//! (each node's schedule, [`crate::world::modem::Schedule`], and its trigger say whether it
//! speaks; its true position at t_k), and asks for the fates of every reception that has
//! ended by t_{k+1}: only transmissions of send steps up to k can overlap those, so the
//! decision never waits for anything later and never depends on how far a backend has run.
//!
//! **A transmission** of node j starting at T with airtime A reaches receiver i (every agent
//! but j; node 0, the leader's beacon, only transmits) over the range d between their true
//! positions at the send step, from T + d/c to T + d/c + A. **Its fate at i**, in this order:
//!
//! 1. *half-duplex*: lost if i was transmitting at any time during it;
//! 2. *collision*: with I the summed power of the other receptions at i that overlap it
//!    (from any node, whether or not i uses its estimates), lost unless S ≥ capture·I
//!    (`capture_db`, the signal-to-interference ratio a modem needs to lock on the stronger
//!    of two packets);
//! 3. *SNR*: received with the probability [`crate::world::acoustics::Acoustics::success`]
//!    at its S and I, decided by the draw keyed (seed, medium, edge j → i, send step k);
//!    else lost.
//!
//! A received message is used from the step m = k + ⌈(T − t_k + d/c + A + `delay_s`)/h⌉
//! (the per-link acoustic model's rule, counted from the start of the transmission). Only
//! the receptions on an edge of the graph in the epoch of the send step are decided (the
//! graph says whose estimates an observer uses); the others still interfere.

use std::collections::VecDeque;

use crate::world::acoustics::Acoustics;
use crate::world::channel::{ChannelTable, Delay, Link, LinksInto};
use crate::world::modem::{Chances, Mac, Medium, Schedule, Sender};
use crate::world::random::{self, Purpose};

/// What became of a message at a receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fate {
    /// Received, used from this step on.
    Arrives(u64),
    /// Lost, and why.
    Lost(Loss),
}

impl Fate {
    /// `received`, `snr`, `collision` or `half_duplex` (run.mcap's `/medium`).
    pub fn as_str(self) -> &'static str {
        match self {
            Fate::Arrives(_) => "received",
            Fate::Lost(Loss::Snr) => "snr",
            Fate::Lost(Loss::Collision) => "collision",
            Fate::Lost(Loss::HalfDuplex) => "half_duplex",
        }
    }

    /// The step it is used from, if it arrives.
    pub fn arrival(self) -> Option<u64> {
        match self {
            Fate::Arrives(m) => Some(m),
            Fate::Lost(_) => None,
        }
    }
}

/// Why a message was lost on the shared medium.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loss {
    /// Its bits did not survive the SNR (with interference counted as noise).
    Snr,
    /// Another reception overlapped it and it was not strong enough to capture the modem.
    Collision,
    /// The receiver was transmitting during it.
    HalfDuplex,
}

/// The shared medium's line of `summary.json`: what the medium carried and what every
/// node's modem did.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MediumSummary {
    /// The MAC.
    pub mac: crate::world::modem::Mac,
    /// The encoding.
    pub encoding: crate::world::modem::Encoding,
    /// Σ airtime of every transmission over the run's duration: the medium's utilisation
    /// (the offered load G; above 1, more was sent than one medium can carry).
    pub utilisation: f64,
    /// Per node (0 the leader's beacon, then every agent): what its modem did.
    pub modems: Vec<NodeModem>,
}

/// One node's modem in [`MediumSummary`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NodeModem {
    /// The node.
    pub node: u32,
    /// Its counts.
    #[serde(flatten)]
    pub stats: ModemStats,
}

impl MediumSummary {
    /// The totals over every node: (sent, bits sent, received, lost to SNR, to collisions,
    /// to the half-duplex modem).
    pub fn totals(&self) -> ModemStats {
        let mut t = ModemStats::default();
        for m in &self.modems {
            let s = &m.stats;
            t.sent += s.sent;
            t.bits_sent += s.bits_sent;
            t.airtime_s += s.airtime_s;
            t.received += s.received;
            t.lost_snr += s.lost_snr;
            t.lost_collision += s.lost_collision;
            t.lost_half_duplex += s.lost_half_duplex;
        }
        t
    }

    /// `medium: tdma, q16: 1800 sent (1.3 Mbit), 7200 received, lost 0 to SNR, 0 to
    /// collisions, 0 to half-duplex; utilisation 0.62`.
    pub fn line(&self) -> String {
        let t = self.totals();
        format!(
            "medium: {}, {}: {} sent ({:.3} Mbit), {} received, lost {} to SNR, {} to collisions, {} to half-duplex; utilisation {:.3}",
            self.mac.as_str(),
            self.encoding.as_str(),
            t.sent,
            t.bits_sent as f64 * 1e-6,
            t.received,
            t.lost_snr,
            t.lost_collision,
            t.lost_half_duplex,
            self.utilisation
        )
    }
}

/// One message's fate at one receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// The sender j.
    pub from: u32,
    /// The receiver i.
    pub to: u32,
    /// The send step k.
    pub step: u64,
    /// Its fate.
    pub fate: Fate,
}

/// One transmission, as the loop hands it to the ocean.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transmission {
    /// The node j.
    pub node: u32,
    /// Its start T, s.
    pub start_s: f64,
    /// A, s.
    pub airtime_s: f64,
    /// Header and payload, bits.
    pub bits: u32,
    /// The modem's bit rate, bit/s.
    pub bitrate_bps: f64,
}

/// The medium's fixed figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MediumConfig {
    /// The link budget.
    pub acoustics: Acoustics,
    /// The capture threshold as a power ratio (`capture_db` converted).
    pub capture_ratio: f64,
    /// c, m/s.
    pub sound_speed_m_s: f64,
    /// Added to every arrival, s (`delay_s`: a modem's processing time).
    pub delay_s: f64,
}

/// What one node's modem did over a run (summary.json, sweep KPIs).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct ModemStats {
    /// Messages it transmitted.
    pub sent: u64,
    /// Bits it transmitted.
    pub bits_sent: u64,
    /// Σ airtime of its transmissions, s.
    pub airtime_s: f64,
    /// Messages from its in-neighbours it received.
    pub received: u64,
    /// Messages from its in-neighbours lost to the SNR.
    pub lost_snr: u64,
    /// … lost to collisions.
    pub lost_collision: u64,
    /// … lost because it was transmitting.
    pub lost_half_duplex: u64,
}

#[derive(Debug, Clone, Copy)]
struct Reception {
    from: u32,
    step: u64,
    start_s: f64,
    end_s: f64,
    /// The received power in units of the band's noise.
    signal: f64,
    bits: u32,
    bitrate_bps: f64,
    /// The step it is used from, if received.
    arrival: u64,
    /// Whether its fate is asked for (an edge of the graph at its send step) and not yet
    /// decided.
    pending: bool,
}

/// The shared medium of a run (module docs).
#[derive(Debug, Clone)]
pub struct Ocean {
    cfg: MediumConfig,
    seed: u64,
    dt: f64,
    /// Per agent (index i − 1): the links into it (whose receptions are decided).
    into: Vec<LinksInto>,
    /// Per agent: the receptions that may still matter, in the order they were handed in.
    receptions: Vec<VecDeque<Reception>>,
    /// Per agent: its own transmissions that may still matter, (start, end).
    own: Vec<VecDeque<(f64, f64)>>,
    /// Per node (0 the leader): what its modem did.
    stats: Vec<ModemStats>,
}

impl Ocean {
    /// The medium of a run whose agents 1..=N have the links `into` (index i − 1).
    pub fn new(cfg: MediumConfig, into: Vec<LinksInto>, seed: u64, dt: f64) -> Self {
        let n = into.len();
        Self {
            cfg,
            seed,
            dt,
            into,
            receptions: vec![VecDeque::new(); n],
            own: vec![VecDeque::new(); n],
            stats: vec![ModemStats::default(); n + 1],
        }
    }

    /// What node `node`'s modem did so far.
    pub fn stats(&self, node: u32) -> ModemStats {
        self.stats[node as usize]
    }

    /// Σ airtime over every node, s: the medium's utilisation over a time T is this / T
    /// (above 1: more was sent than one medium can carry).
    pub fn airtime_s(&self) -> f64 {
        self.stats.iter().map(|s| s.airtime_s).sum()
    }

    /// The run's [`MediumSummary`] over `duration_s`, with its `mac` and `encoding`.
    pub fn summary(
        &self,
        duration_s: f64,
        mac: crate::world::modem::Mac,
        encoding: crate::world::modem::Encoding,
    ) -> MediumSummary {
        MediumSummary {
            mac,
            encoding,
            utilisation: self.airtime_s() / duration_s,
            modems: self
                .stats
                .iter()
                .enumerate()
                .map(|(node, s)| NodeModem {
                    node: node as u32,
                    stats: *s,
                })
                .collect(),
        }
    }

    /// Whether agent `to` uses node `from`'s estimates sent at step k.
    fn edge_at(&self, from: u32, to: u32, k: u64) -> bool {
        let links = &self.into[to as usize - 1];
        let Some(pos) = links.nodes.iter().position(|&j| j == from) else {
            return false;
        };
        let epoch = links
            .epoch_starts
            .partition_point(|&s| s <= k)
            .saturating_sub(1);
        links.edges[epoch][pos].is_some()
    }

    /// The transmissions of send step k (at most one per node, ascending node), with every
    /// node's true (x, y) at t_k (index = node, 0 the leader).
    pub fn transmit(&mut self, k: u64, txs: &[Transmission], positions: &[[f64; 2]]) {
        let t_k = k as f64 * self.dt;
        for tx in txs {
            let st = &mut self.stats[tx.node as usize];
            st.sent += 1;
            st.bits_sent += u64::from(tx.bits);
            st.airtime_s += tx.airtime_s;
            if tx.node > 0 {
                self.own[tx.node as usize - 1].push_back((tx.start_s, tx.start_s + tx.airtime_s));
            }
            let from = positions[tx.node as usize];
            for to in 1..=self.into.len() as u32 {
                if to == tx.node {
                    continue;
                }
                let at = positions[to as usize];
                let range = libm::hypot(from[0] - at[0], from[1] - at[1]);
                let start_s = tx.start_s + range / self.cfg.sound_speed_m_s;
                let end_s = start_s + tx.airtime_s;
                let delay = end_s + self.cfg.delay_s - t_k;
                let pending = self.edge_at(tx.node, to, k);
                self.receptions[to as usize - 1].push_back(Reception {
                    from: tx.node,
                    step: k,
                    start_s,
                    end_s,
                    signal: self.cfg.acoustics.snr(range),
                    bits: tx.bits,
                    bitrate_bps: tx.bitrate_bps,
                    arrival: k + (delay / self.dt - 1e-9).ceil().max(0.0) as u64,
                    pending,
                });
            }
        }
    }

    /// After [`Ocean::decide`] of step k: the last step agent `to` may take before it needs
    /// another round (a lookahead, B29). Every fate it needs up to there is decided: each
    /// reception on its edges not decided yet is used from a later step, and so is anything
    /// its in-neighbours may still send, whose first chance after k (`next_start_s(j)`, with
    /// airtime `airtime_s(j)`) cannot be used before its start plus its airtime and delay.
    pub fn horizon(&self, to: u32, k: u64, next: impl Fn(u32) -> Option<(f64, f64)>) -> u64 {
        let idx = to as usize - 1;
        let mut first = u64::MAX;
        for r in &self.receptions[idx] {
            if r.pending {
                first = first.min(r.arrival);
            }
        }
        for &j in &self.into[idx].nodes {
            if let Some((start_s, airtime_s)) = next(j) {
                let s = (start_s / self.dt + 1e-9).floor().max(0.0) as u64;
                let d = start_s - s as f64 * self.dt + airtime_s + self.cfg.delay_s;
                first = first.min(s + (d / self.dt - 1e-9).ceil().max(0.0) as u64);
            }
        }
        // At least the next step (round k decides everything used by k + 1).
        first.saturating_sub(1).max(k + 1)
    }

    /// The fates of every asked-for reception that has ended by `until_s` (call with
    /// t_{k+1} after [`Ocean::transmit`] of step k), by receiver, then in the order the
    /// transmissions were handed in.
    pub fn decide(&mut self, until_s: f64) -> Vec<Decision> {
        let mut out = Vec::new();
        for idx in 0..self.receptions.len() {
            let to = idx as u32 + 1;
            for x in 0..self.receptions[idx].len() {
                let r = self.receptions[idx][x];
                if !r.pending || r.end_s > until_s {
                    continue;
                }
                let fate = self.fate(idx, x);
                self.receptions[idx][x].pending = false;
                let st = &mut self.stats[to as usize];
                match fate {
                    Fate::Arrives(_) => st.received += 1,
                    Fate::Lost(Loss::Snr) => st.lost_snr += 1,
                    Fate::Lost(Loss::Collision) => st.lost_collision += 1,
                    Fate::Lost(Loss::HalfDuplex) => st.lost_half_duplex += 1,
                }
                out.push(Decision {
                    from: r.from,
                    to,
                    step: r.step,
                    fate,
                });
            }
            // What can no longer overlap anything undecided or to come: anything that
            // ended before the earliest start still open (a later transmission starts at
            // `until_s` or after).
            let open = self.receptions[idx]
                .iter()
                .filter(|r| r.pending)
                .fold(until_s, |m, r| m.min(r.start_s));
            self.receptions[idx].retain(|r| r.pending || r.end_s > open);
            self.own[idx].retain(|&(_, end)| end > open);
        }
        out
    }

    fn fate(&self, idx: usize, x: usize) -> Fate {
        let rs = &self.receptions[idx];
        let r = rs[x];
        let overlaps = |s: f64, e: f64| s < r.end_s && r.start_s < e;
        if self.own[idx].iter().any(|&(s, e)| overlaps(s, e)) {
            return Fate::Lost(Loss::HalfDuplex);
        }
        let interference: f64 = rs
            .iter()
            .enumerate()
            .filter(|&(y, o)| y != x && overlaps(o.start_s, o.end_s))
            .map(|(_, o)| o.signal)
            .sum();
        if interference > 0.0 && r.signal < self.cfg.capture_ratio * interference {
            return Fate::Lost(Loss::Collision);
        }
        let p = self
            .cfg
            .acoustics
            .success(r.signal, interference, r.bits, r.bitrate_bps);
        let to = idx as u32 + 1;
        let u = random::draws(
            self.seed,
            Purpose::Medium,
            random::edge_id(r.from, to),
            r.step,
        )
        .uniform();
        if u < p {
            Fate::Arrives(r.arrival)
        } else {
            Fate::Lost(Loss::Snr)
        }
    }
}

/// The modems of a run, resolved from the scenario's `[channel]` and the links: every node's
/// sender and, on the shared medium, what the ocean needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Modems {
    /// Per node (index = node, 0 the leader): its sender.
    pub senders: Vec<Sender>,
    /// Per node: (bits, bit rate in bit/s, airtime in s) of its messages on the shared
    /// medium (`None`: on the per-link medium, or a node that never sends).
    pub airtime: Vec<Option<(u32, f64, f64)>>,
    /// The shared medium's figures (`None`: the per-link medium).
    pub shared: Option<MediumConfig>,
}

impl Modems {
    /// Whether every node sends as today's per-link channel does (every step, f64 values).
    pub fn is_plain(&self) -> bool {
        self.shared.is_none() && self.senders.iter().all(|s| *s == Sender::plain())
    }

    /// Node `node`'s first chance after step k on the shared medium: (its start, its
    /// airtime), s (`None`: it never sends).
    pub fn next_chance(&self, node: u32, k: u64) -> Option<(f64, f64)> {
        let (_, _, airtime_s) = self.airtime.get(node as usize).copied().flatten()?;
        match self.senders[node as usize].chances() {
            Chances::Scheduled(s) => Some((s.next_after(k), airtime_s)),
            _ => None,
        }
    }

    /// The transmissions of send step k (ascending node), for [`Ocean::transmit`], given
    /// which nodes' t_k messages went out (`sent`, index = node).
    pub fn transmissions(&self, k: u64, sent: &[bool]) -> Vec<Transmission> {
        let mut out = Vec::new();
        for (node, (s, a)) in self.senders.iter().zip(&self.airtime).enumerate() {
            let (Some((bits, bitrate_bps, airtime_s)), Chances::Scheduled(sched)) =
                (a, s.chances())
            else {
                continue;
            };
            if !sent.get(node).copied().unwrap_or(false) {
                continue;
            }
            if let Some((_, start_s)) = sched.at_step(k) {
                out.push(Transmission {
                    node: node as u32,
                    start_s,
                    airtime_s: *airtime_s,
                    bits: *bits,
                    bitrate_bps: *bitrate_bps,
                });
            }
        }
        out
    }

    /// The modems of a run of `links` (index i − 1, [`crate::world::topology::Topology::links_into`]
    /// with `channel`), drawing with `seed`, at step `dt`; errors name the keys and values.
    pub fn resolve(
        channel: &ChannelTable,
        links: &[LinksInto],
        seed: u64,
        dt: f64,
    ) -> Result<Modems, Vec<String>> {
        let m = &channel.modem;
        let nodes = links.len() + 1;
        // Every node's out-links, over every epoch.
        let mut out: Vec<Vec<Link>> = vec![Vec::new(); nodes];
        for into in links {
            for row in &into.edges {
                for (_, l) in row.iter().flatten() {
                    out[l.from as usize].push(*l);
                }
            }
        }
        let mut problems = Vec::new();
        let encoding = m.encoding();
        let bits = m.message_bits();
        let trigger = m.trigger(dt);
        let mut senders = Vec::with_capacity(nodes);
        let mut airtime = vec![None; nodes];
        match m.medium() {
            Medium::Links => {
                for (node, ls) in out.iter().enumerate() {
                    let chances = if ls.is_empty() {
                        Chances::Never
                    } else if m.event_threshold.is_none() {
                        Chances::Every(1)
                    } else {
                        let p = ls[0].period_steps;
                        if let Some(l) = ls.iter().find(|l| l.period_steps != p) {
                            problems.push(format!(
                                "channel.event_threshold: node {node} sends on links of different periods ({} and {} steps, to {} and {}): a vehicle's trigger needs one period for all its links",
                                p, l.period_steps, ls[0].to, l.to
                            ));
                        }
                        Chances::Every(p)
                    };
                    senders.push(Sender::new(encoding, trigger, chances));
                }
                if !problems.is_empty() {
                    return Err(problems);
                }
                if m.is_plain() {
                    senders = vec![Sender::plain(); nodes];
                }
                return Ok(Modems {
                    senders,
                    airtime,
                    shared: None,
                });
            }
            Medium::Shared => {}
        }
        // The shared medium: one period, bit rate, delay and sound speed per sender.
        let mut figures: Vec<Option<(f64, f64)>> = vec![None; nodes];
        let mut common: Option<(f64, f64, u32, u32)> = None;
        for (node, ls) in out.iter().enumerate() {
            let Some(first) = ls.first() else { continue };
            let Delay::Acoustic {
                extra_s,
                sound_speed_m_s,
                transmission_s,
            } = first.delay
            else {
                problems.push(format!(
                    "channel.medium = \"shared\": the link {} -> {} is not acoustic",
                    first.from, first.to
                ));
                continue;
            };
            for l in ls {
                if l.period_steps != first.period_steps || l.delay != first.delay {
                    problems.push(format!(
                        "channel.medium = \"shared\": node {node} has one modem, but its links to {} and {} differ in period_s or bitrate_bps ({:?} every {} steps against {:?} every {} steps)",
                        first.to, l.to, first.delay, first.period_steps, l.delay, l.period_steps
                    ));
                }
            }
            match common {
                None => common = Some((extra_s, sound_speed_m_s, first.from, first.to)),
                Some((e, c, f, t)) if e != extra_s || c != sound_speed_m_s => problems.push(format!(
                    "channel.medium = \"shared\": one ocean has one sound speed and one modem delay, but the links {f} -> {t} and {} -> {} differ in sound_speed_m_s or delay_s",
                    first.from, first.to
                )),
                Some(_) => {}
            }
            figures[node] = Some((first.period_steps as f64 * dt, transmission_s));
            airtime[node] = Some((bits, f64::from(bits) / transmission_s, transmission_s));
        }
        let (delay_s, sound_speed_m_s) = common.map_or((0.0, 1500.0), |(e, c, _, _)| (e, c));
        let mac = m.mac.unwrap_or_default();
        let guard = m.guard_s();
        if mac == Mac::Tdma {
            let senders_of: Vec<(usize, f64, f64)> = figures
                .iter()
                .enumerate()
                .filter_map(|(n, f)| f.map(|(p, a)| (n, p, a)))
                .collect();
            if let Some(&(n0, p0, _)) = senders_of.first() {
                if let Some(&(n, p, _)) = senders_of.iter().find(|x| x.1 != p0) {
                    problems.push(format!(
                        "channel.mac = \"tdma\": every node sends once per frame, but node {n0} has period_s = {p0} and node {n} period_s = {p}"
                    ));
                }
                let frame: f64 = senders_of.iter().map(|x| x.2 + guard).sum();
                if frame > p0 * (1.0 + 1e-12) {
                    problems.push(format!(
                        "channel.mac = \"tdma\": the frame of {} slots (each a message's airtime, {:.4} s for {bits} bits, plus guard_s = {guard}) is {frame:.4} s, longer than period_s = {p0}: send fewer bits (encoding, header_bits), raise bitrate_bps, shorten guard_s or lengthen period_s",
                        senders_of.len(),
                        senders_of[0].2,
                    ));
                }
            }
        }
        for (node, f) in figures.iter().enumerate() {
            let chances = match (f, mac) {
                (None, _) => Chances::Never,
                (Some((p, a)), Mac::Aloha) => {
                    Chances::Scheduled(Schedule::aloha(node as u32, *p, *a, seed, dt))
                }
                (Some((p, a)), Mac::Tdma) => {
                    let offset: f64 = figures[..node]
                        .iter()
                        .flatten()
                        .map(|(_, a)| a + guard)
                        .sum();
                    Chances::Scheduled(Schedule::tdma(node as u32, *p, *a, offset, dt))
                }
            };
            senders.push(Sender::new(encoding, trigger, chances));
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        Ok(Modems {
            senders,
            airtime,
            shared: Some(MediumConfig {
                acoustics: m.acoustics(),
                capture_ratio: m.capture_ratio(),
                sound_speed_m_s,
                delay_s,
            }),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::acoustics::from_db;
    use crate::world::modem::Schedule;

    /// The default modem (25 kHz, 5 kHz band, 180 dB, sea noise 50 dB, k = 1.5, FSK).
    fn cfg() -> MediumConfig {
        MediumConfig {
            acoustics: crate::world::modem::ModemParams::default().acoustics(),
            capture_ratio: from_db(10.0),
            sound_speed_m_s: 1500.0,
            delay_s: 0.0,
        }
    }

    /// `n` agents that each hear every other node (and the leader, node 0).
    fn complete(n: u32, dt: f64) -> Vec<LinksInto> {
        (1..=n)
            .map(|i| {
                let nodes: Vec<(u32, f64)> =
                    (0..=n).filter(|&j| j != i).map(|j| (j, 1.0)).collect();
                LinksInto::ideal(i, &nodes, dt)
            })
            .collect()
    }

    fn tx(node: u32, start_s: f64, airtime_s: f64) -> Transmission {
        Transmission {
            node,
            start_s,
            airtime_s,
            bits: (airtime_s * 5000.0).round() as u32,
            bitrate_bps: 5000.0,
        }
    }

    #[test]
    fn a_lone_message_arrives_after_range_over_c_plus_its_airtime() {
        let dt = 0.1;
        let mut o = Ocean::new(cfg(), complete(2, dt), 1, dt);
        // Agent 1 at the origin sends at t = 1.0 s to agent 2, 750 m away: 0.5 s of
        // propagation and 0.2 s of airtime end at 1.7 s, used from step 17.
        let pos = [[0.0, 0.0], [0.0, 0.0], [750.0, 0.0]];
        o.transmit(10, &[tx(1, 1.0, 0.2)], &pos);
        for k in 10..16 {
            assert!(
                o.decide((k + 1) as f64 * dt - 1e-9).is_empty(),
                "decided early at {k}"
            );
        }
        let d = o.decide(1.7 + 1e-9);
        assert_eq!(
            d,
            vec![Decision {
                from: 1,
                to: 2,
                step: 10,
                fate: Fate::Arrives(17)
            }]
        );
        assert_eq!(o.stats(1).sent, 1);
        assert_eq!(o.stats(2).received, 1);
    }

    #[test]
    fn overlapping_receptions_collide_unless_one_captures() {
        let dt = 0.1;
        // Receiver 3 at the origin; 1 sends from 100 m, 2 from `far`, timed so that 2's
        // reception starts 0.05 s after 1's and both last 0.3 s.
        let run = |far: f64| {
            let mut o = Ocean::new(cfg(), complete(3, dt), 1, dt);
            let pos = [[0.0, 0.0], [100.0, 0.0], [0.0, far], [0.0, 0.0]];
            let t1 = 2.0 - 100.0 / 1500.0;
            let t2 = 2.05 - far / 1500.0;
            let mut txs = [(t1, tx(1, t1, 0.3)), (t2, tx(2, t2, 0.3))];
            txs.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (start, t) in txs {
                o.transmit((start / dt).floor() as u64, &[t], &pos);
            }
            let mut at_3: Vec<(u32, Fate)> = o
                .decide(10.0)
                .into_iter()
                .filter(|d| d.to == 3)
                .map(|d| (d.from, d.fate))
                .collect();
            at_3.sort_by_key(|d| d.0);
            at_3
        };
        assert_eq!(
            run(100.0),
            vec![
                (1, Fate::Lost(Loss::Collision)),
                (2, Fate::Lost(Loss::Collision))
            ]
        );
        // The interferer 3 km away arrives about 40 dB weaker: 1 captures the modem (10 dB
        // needed), 2 is lost.
        let weak = run(3000.0);
        assert!(matches!(weak[0], (1, Fate::Arrives(_))), "{weak:?}");
        assert_eq!(weak[1], (2, Fate::Lost(Loss::Collision)));
    }

    #[test]
    fn a_receiver_that_transmits_loses_what_reaches_it_meanwhile() {
        let dt = 0.1;
        let mut o = Ocean::new(cfg(), complete(2, dt), 1, dt);
        let pos = [[0.0, 0.0], [0.0, 0.0], [15.0, 0.0]];
        o.transmit(0, &[tx(1, 0.0, 0.3)], &pos);
        o.transmit(2, &[tx(2, 0.25, 0.3)], &pos);
        let d = o.decide(10.0);
        let at_2 = d.iter().find(|d| d.to == 2).expect("decided");
        assert_eq!(at_2.fate, Fate::Lost(Loss::HalfDuplex));
        // And 1, transmitting until 0.3 s, loses 2's message, which reaches it from 0.26 s.
        let at_1 = d.iter().find(|d| d.to == 1).expect("decided");
        assert_eq!(at_1.fate, Fate::Lost(Loss::HalfDuplex));
        assert_eq!(o.stats(2).lost_half_duplex, 1);
    }

    #[test]
    fn tdma_with_its_guard_never_collides() {
        // 10 vehicles (and the leader's beacon) spread over 300 m, slots of airtime + the
        // guard for 400 m, 600 s.
        let dt = 0.1;
        let n = 10;
        let airtime = 0.15;
        let guard = 400.0 / 1500.0;
        let slot = airtime + guard;
        let period = 6.0;
        assert!(f64::from(n + 1) * slot <= period);
        let sched: Vec<Schedule> = (0..=n)
            .map(|j| Schedule::tdma(j, period, airtime, f64::from(j) * slot, dt))
            .collect();
        let mut o = Ocean::new(cfg(), complete(n, dt), 3, dt);
        let mut lost = 0;
        let mut received = 0;
        for k in 0..6000_u64 {
            let t = k as f64 * dt;
            // Everyone drifts on a circle of 150 m radius, each at its own angle.
            let pos: Vec<[f64; 2]> = (0..=n)
                .map(|j| {
                    let a = f64::from(j) * 0.6 + t * 0.01;
                    [150.0 * libm::cos(a), 150.0 * libm::sin(a)]
                })
                .collect();
            let txs: Vec<Transmission> = sched
                .iter()
                .filter_map(|s| s.at_step(k).map(|(_, start)| tx(s.node, start, airtime)))
                .collect();
            o.transmit(k, &txs, &pos);
            for d in o.decide((k + 1) as f64 * dt) {
                match d.fate {
                    Fate::Arrives(_) => received += 1,
                    Fate::Lost(_) => lost += 1,
                }
            }
        }
        assert_eq!(lost, 0);
        // Every one of the 100 frames: 11 transmissions, each to the other 10 agents (the
        // beacon to all 10, a vehicle to 9).
        assert_eq!(received, 100 * (10 + 10 * 9));
    }

    #[test]
    fn no_fate_decided_later_is_used_within_a_horizon_given_earlier() {
        // Five agents and the beacon on ALOHA, moving; after every round each agent is told
        // how far it may go: every fate decided in a later round must arrive after that.
        let dt = 0.1;
        let n = 5;
        let period = 1.0;
        let airtime = 0.15;
        let into = complete(n, dt);
        let modems = Modems {
            senders: (0..=n)
                .map(|j| {
                    crate::world::modem::Sender::new(
                        crate::world::modem::Encoding::F64,
                        crate::world::modem::Trigger::new(None, None),
                        Chances::Scheduled(Schedule::aloha(j, period, airtime, 5, dt)),
                    )
                })
                .collect(),
            airtime: vec![Some((750, 5000.0, airtime)); n as usize + 1],
            shared: Some(cfg()),
        };
        let mut o = Ocean::new(cfg(), into, 5, dt);
        let mut given: Vec<u64> = vec![0; n as usize];
        let (mut used, mut ahead) = (0, 0);
        for k in 0..3000_u64 {
            let t = k as f64 * dt;
            let pos: Vec<[f64; 2]> = (0..=n)
                .map(|j| {
                    [
                        300.0 * libm::cos(f64::from(j) + t * 0.05),
                        200.0 * libm::sin(t * 0.1),
                    ]
                })
                .collect();
            let txs = modems.transmissions(k, &vec![true; n as usize + 1]);
            o.transmit(k, &txs, &pos);
            for d in o.decide((k + 1) as f64 * dt) {
                if let Fate::Arrives(m) = d.fate {
                    assert!(
                        m > given[d.to as usize - 1],
                        "{d:?} within {given:?} at {k}"
                    );
                    used += 1;
                }
            }
            for to in 1..=n {
                let h = o.horizon(to, k, |j| modems.next_chance(j, k));
                assert!(h > k, "at least the next step");
                ahead += h - k;
                given[to as usize - 1] = given[to as usize - 1].max(h);
            }
        }
        assert!(used > 1000, "{used}");
        // The lookahead is worth having even here, where each agent hears five nodes that
        // speak every ten steps: more than the one step a round always gives, on average.
        let mean = ahead as f64 / (3000.0 * f64::from(n));
        assert!(mean > 1.5, "{mean}");
    }

    #[test]
    fn aloha_follows_s_equals_g_e_to_the_minus_2g() {
        // 100 senders 10 m from one listening agent (no SNR loss), every pair of
        // receptions colliding; per period each sends once at a seeded random offset.
        let dt = 0.01;
        let n = 100_u32;
        let period = 1.0;
        for g in [0.1, 0.25, 0.5, 1.0, 1.5] {
            let airtime = g * period / f64::from(n);
            // Agent 1 listens; the others (2..=n+1) only send.
            let into = {
                let mut v = complete(n + 1, dt);
                for l in v.iter_mut().skip(1) {
                    for e in l.edges[0].iter_mut() {
                        *e = None;
                    }
                }
                v
            };
            let mut o = Ocean::new(cfg(), into, 11, dt);
            let steps = 40_000_u64;
            // Every sender's 400 transmissions, by send step.
            let mut by_step: Vec<Vec<Transmission>> = vec![Vec::new(); steps as usize];
            for j in 2..=n + 1 {
                let s = Schedule::aloha(j, period, airtime, 11, dt);
                for p in 0..(steps as f64 * dt / period) as u64 {
                    let start = s.start_s(p);
                    by_step[s.step_of(start) as usize].push(tx(j, start, airtime));
                }
            }
            let pos: Vec<[f64; 2]> = (0..=n + 1)
                .map(|j| if j == 1 { [0.0, 0.0] } else { [10.0, 0.0] })
                .collect();
            let mut ok = 0_u64;
            for (k, txs) in by_step.iter().enumerate() {
                o.transmit(k as u64, txs, &pos);
                ok += o
                    .decide((k + 1) as f64 * dt)
                    .iter()
                    .filter(|d| d.to == 1 && matches!(d.fate, Fate::Arrives(_)))
                    .count() as u64;
            }
            let time = steps as f64 * dt;
            let s = ok as f64 * airtime / time;
            let expected = g * libm::exp(-2.0 * g);
            // 400 periods of 100 senders: the success fraction's standard error is about
            // sqrt(p(1-p)/40000) < 0.0025, times g.
            assert!(
                (s - expected).abs() < 0.015 * g.max(0.3),
                "G = {g}: S = {s}, G e^(-2G) = {expected}"
            );
        }
    }
}
