//! The acoustic channel: what of a node's estimates reaches the agents that hear it, and
//! when (decision B13 in `docs/model-decisions.md`).
//!
//! Every step k every node j hands its t_k message ([`crate::model::agent::Message`]) (its estimate and, for the physics of
//! the channel only, its true position) to the runtime, which carries it to each agent i that
//! hears j in some epoch of the graph. What i's *observer* gets of it is decided here, on i's
//! side, by the link j → i ([`Link`]), from nothing but the message, i's own true position at
//! t_k, the scenario seed and k, so every runner decides the same:
//!
//! * the edge must exist in the epoch of t_k (switching graphs, [`crate::world::topology`]) and j must
//!   send at k (`period_s`: at the steps k ≡ 0 mod period/h);
//! * the message is lost with probability p(range) ([`Link::loss_probability`]), decided by
//!   the draw keyed (seed, loss, edge, k) ([`crate::world::random`]);
//! * otherwise it arrives after `delay_s` (fixed model) or after range / c + bits / bitrate
//!   (acoustic model; range between the vehicles' true positions at t_k, bits
//!   [`PAYLOAD_BITS`]) and is used from the first step boundary at or after its arrival: a
//!   message that arrives within step m is used from t_{m+1};
//! * of the messages that have arrived, i holds the one sent last (a late straggler never
//!   replaces a newer estimate); [`Inbox::held`] gives it with its age in steps.
//!
//! The defaults (every edge ideal: no delay, period h, no loss, one static graph) deliver
//! every t_k message at t_k, which is the lockstep of model-decisions §16 bit for bit.
//!
//! An agent that restarts loses what its modem had: its inboxes start empty at its restart
//! boundary (messages still in flight to it are counted as lost).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::check::{Problems, whole_steps};
use crate::world::modem::{Medium, ModemParams};
use crate::world::random::{self, Purpose};

/// Bits of one estimate message with the default encoding and no header: χ̂ (6) and Â (36)
/// as 64-bit floats ([`crate::world::modem::Encoding`] gives the others).
pub const PAYLOAD_BITS: u32 = 42 * 64;

/// Which delay model a link uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkModel {
    /// A fixed latency `delay_s`.
    #[default]
    Fixed,
    /// `delay_s` + range / `sound_speed_m_s` + [`PAYLOAD_BITS`] / `bitrate_bps`.
    Acoustic,
}

/// A link's parameters as written: the scenario's `[channel]` table (defaults for every
/// edge) and the same keys on an edge of the topology file (that edge only). Every key is
/// optional; an edge's key wins over the scenario's, which wins over the default.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkParams {
    /// `"fixed"` or `"acoustic"`. Default `"fixed"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<LinkModel>,
    /// Fixed latency, s (with `"acoustic"`: added to propagation and transmission, e.g. a
    /// modem's processing time). Default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_s: Option<f64>,
    /// Speed of sound, m/s (acoustic model). Default 1500.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sound_speed_m_s: Option<f64>,
    /// Modem bit rate, bit/s (acoustic model; required there). No default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bitrate_bps: Option<f64>,
    /// How often the sender may send on this link, s (a whole number of steps; on the
    /// acoustic model at least the transmission time). Default: every step (`dt_s`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_s: Option<f64>,
    /// Probability that a message is lost whatever the range, in [0, 1]. Default 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss: Option<f64>,
    /// Range at which range-dependent loss reaches one half, m: a logistic
    /// 1 / (1 + e^{−(r − loss_range_m)/loss_range_width_m}) on top of `loss`. Default: no
    /// range-dependent loss.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_range_m: Option<f64>,
    /// Width of the logistic, m (> 0). Default `loss_range_m` / 10.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_range_width_m: Option<f64>,
}

impl LinkParams {
    /// These parameters with every key `self` leaves open taken from `base`.
    pub fn over(&self, base: &LinkParams) -> LinkParams {
        LinkParams {
            model: self.model.or(base.model),
            delay_s: self.delay_s.or(base.delay_s),
            sound_speed_m_s: self.sound_speed_m_s.or(base.sound_speed_m_s),
            bitrate_bps: self.bitrate_bps.or(base.bitrate_bps),
            period_s: self.period_s.or(base.period_s),
            loss: self.loss.or(base.loss),
            loss_range_m: self.loss_range_m.or(base.loss_range_m),
            loss_range_width_m: self.loss_range_width_m.or(base.loss_range_width_m),
        }
    }

    /// Checks the values given, each on its own (`key` prefixes the names, e.g. `channel` or
    /// `edges[3]`); what depends on the step or on other keys is checked by [`Link::resolve`].
    pub(crate) fn check(&self, key: &str, p: &mut Problems) {
        let sep = if key.is_empty() { "" } else { "." };
        let name = |k: &str| format!("{key}{sep}{k}");
        if let Some(v) = self.delay_s {
            p.non_negative(&name("delay_s"), v);
        }
        if let Some(v) = self.sound_speed_m_s {
            p.positive(&name("sound_speed_m_s"), v);
        }
        if let Some(v) = self.bitrate_bps {
            p.positive(&name("bitrate_bps"), v);
        }
        if let Some(v) = self.period_s {
            p.positive(&name("period_s"), v);
        }
        if let Some(v) = self.loss
            && !(0.0..=1.0).contains(&v)
        {
            p.push(format!("{} must be in [0, 1] (got {v})", name("loss")));
        }
        if let Some(v) = self.loss_range_m {
            p.non_negative(&name("loss_range_m"), v);
        }
        if let Some(v) = self.loss_range_width_m {
            p.positive(&name("loss_range_width_m"), v);
        }
    }
}

/// The scenario's `[channel]` table: every edge's default link ([`LinkParams`], which an
/// edge may override) and the modem's keys ([`ModemParams`], the scenario's only: a vehicle
/// has one modem).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ChannelTable {
    /// The default link of every edge.
    #[serde(flatten)]
    pub link: LinkParams,
    /// The modem and the medium.
    #[serde(flatten)]
    pub modem: ModemParams,
    /// Any other key: refused by [`ChannelTable::check`], naming it (serde cannot reject
    /// unknown keys next to a flattened table by itself).
    #[serde(flatten, skip_serializing)]
    pub unknown: std::collections::BTreeMap<String, toml::Value>,
}

/// The keys of [`LinkParams`], for errors.
pub const LINK_KEYS: &str = "model, delay_s, sound_speed_m_s, bitrate_bps, period_s, loss, loss_range_m, loss_range_width_m";

/// The keys of [`ModemParams`], for errors.
pub const MODEM_KEYS: [&str; 14] = [
    "medium",
    "mac",
    "encoding",
    "header_bits",
    "event_threshold",
    "max_silence_s",
    "carrier_khz",
    "bandwidth_khz",
    "source_level_db",
    "noise_level_db",
    "spreading",
    "modulation",
    "capture_db",
    "guard_s",
];

impl ChannelTable {
    /// Checks the table under `key` (`channel`) at step `dt`.
    pub fn check(&self, key: &str, dt: f64, p: &mut Problems) {
        for k in self.unknown.keys() {
            p.push(format!(
                "{key}: unknown key `{k}` ([channel] takes the link keys {LINK_KEYS} and the modem's {})",
                MODEM_KEYS.join(", ")
            ));
        }
        self.link.check(key, p);
        self.modem.check(key, dt, p);
        if self.modem.medium() == Medium::Shared {
            let name = |k: &str| format!("{key}.{k}");
            if self.link.model == Some(LinkModel::Fixed) {
                p.push(format!(
                    "{} = \"fixed\" does not go with {} = \"shared\": the shared medium is acoustic (leave model out or set \"acoustic\")",
                    name("model"),
                    name("medium")
                ));
            }
            for (k, given) in [
                ("loss", self.link.loss.is_some()),
                ("loss_range_m", self.link.loss_range_m.is_some()),
                ("loss_range_width_m", self.link.loss_range_width_m.is_some()),
            ] {
                if given {
                    p.push(format!(
                        "{} does not go with {} = \"shared\": there a message is lost to its SNR, collisions and the half-duplex modem (the physics' keys), not to a fixed probability",
                        name(k),
                        name("medium")
                    ));
                }
            }
        }
    }
}

/// How long a message takes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Delay {
    /// A fixed latency, s.
    Fixed(f64),
    /// `extra_s` + range / `sound_speed_m_s` + `transmission_s`.
    Acoustic {
        /// The fixed part, s.
        extra_s: f64,
        /// c, m/s.
        sound_speed_m_s: f64,
        /// [`PAYLOAD_BITS`] / bitrate, s.
        transmission_s: f64,
    },
}

/// One resolved link j → i.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Link {
    /// j.
    pub from: u32,
    /// i.
    pub to: u32,
    /// Its delay model.
    pub delay: Delay,
    /// The sender sends at the steps k ≡ 0 mod this.
    pub period_steps: u64,
    /// The range-independent loss probability.
    pub loss: f64,
    /// (r₅₀, width) of the range-dependent loss, m.
    pub loss_range: Option<(f64, f64)>,
    dt: f64,
}

impl Link {
    /// The link `from → to` with `params` (already merged with the scenario's defaults) for
    /// messages of `bits` (header and payload, [`ModemParams::message_bits`]) at step `dt`;
    /// `key` names where its keys came from in errors (e.g. `edge 2 -> 3`).
    pub fn resolve(
        from: u32,
        to: u32,
        params: &LinkParams,
        bits: u32,
        dt: f64,
        key: &str,
    ) -> Result<Link, String> {
        let extra_s = params.delay_s.unwrap_or(0.0);
        let delay = match params.model.unwrap_or_default() {
            LinkModel::Fixed => Delay::Fixed(extra_s),
            LinkModel::Acoustic => {
                let Some(bitrate) = params.bitrate_bps else {
                    return Err(format!(
                        "{key}: model = \"acoustic\" needs bitrate_bps (in [channel] or on the edge)"
                    ));
                };
                Delay::Acoustic {
                    extra_s,
                    sound_speed_m_s: params.sound_speed_m_s.unwrap_or(1500.0),
                    transmission_s: f64::from(bits) / bitrate,
                }
            }
        };
        let period_s = params.period_s.unwrap_or(dt);
        let Some(period_steps) = whole_steps(period_s, dt) else {
            return Err(format!(
                "{key}: period_s must be a whole number of steps of dt_s = {dt} (got {period_s})"
            ));
        };
        if let Delay::Acoustic { transmission_s, .. } = delay
            && period_s < transmission_s * (1.0 - 1e-12)
        {
            return Err(format!(
                "{key}: period_s = {period_s} is below the transmission time of one message, {transmission_s} s ({bits} bits at bitrate_bps = {}): a modem cannot send faster than that",
                params.bitrate_bps.unwrap_or(f64::NAN)
            ));
        }
        let loss_range = params
            .loss_range_m
            .map(|r50| (r50, params.loss_range_width_m.unwrap_or(r50 / 10.0)));
        if let Some((r50, w)) = loss_range
            && !(w > 0.0)
        {
            return Err(format!(
                "{key}: loss_range_width_m must be > 0 (got {w}; with loss_range_m = {r50} and no width given it is loss_range_m / 10)"
            ));
        }
        Ok(Link {
            from,
            to,
            delay,
            period_steps,
            loss: params.loss.unwrap_or(0.0),
            loss_range,
            dt,
        })
    }

    /// Whether the link delivers every message at once, at every step, never losing one.
    pub fn is_ideal(&self) -> bool {
        self.delay == Delay::Fixed(0.0)
            && self.period_steps == 1
            && self.loss == 0.0
            && self.loss_range.is_none()
    }

    /// Whether the sender sends on this link at step k.
    pub fn sends_at(&self, k: u64) -> bool {
        k.is_multiple_of(self.period_steps)
    }

    /// The delay of a message sent over `range_m`, s.
    pub fn delay_s(&self, range_m: f64) -> f64 {
        match self.delay {
            Delay::Fixed(d) => d,
            Delay::Acoustic {
                extra_s,
                sound_speed_m_s,
                transmission_s,
            } => extra_s + range_m / sound_speed_m_s + transmission_s,
        }
    }

    /// The probability that a message sent over `range_m` is lost:
    /// 1 − (1 − loss)(1 − L(r)), L the logistic of `loss_range_m`.
    pub fn loss_probability(&self, range_m: f64) -> f64 {
        match self.loss_range {
            None => self.loss,
            Some((r50, w)) => {
                let l = 1.0 / (1.0 + libm::exp(-(range_m - r50) / w));
                1.0 - (1.0 - self.loss) * (1.0 - l)
            }
        }
    }

    /// What becomes of the message sent at step k over `range_m`: `None` if lost, else the
    /// first step whose boundary is at or after its arrival.
    pub fn fate(&self, seed: u64, k: u64, range_m: f64) -> Option<u64> {
        let p = self.loss_probability(range_m);
        if p > 0.0
            && random::draws(seed, Purpose::Loss, random::edge_id(self.from, self.to), k).uniform()
                < p
        {
            return None;
        }
        let d = self.delay_s(range_m);
        Some(k + (d / self.dt - 1e-9).ceil().max(0.0) as u64)
    }
}

/// Counts of one link over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkStats {
    /// Messages the sender sent on it.
    pub sent: u64,
    /// Messages that arrived (used or, if a newer one had arrived first, dropped).
    pub delivered: u64,
    /// Messages lost (by the draw, or in flight when the receiver restarted).
    pub lost: u64,
    /// Σ age of the held estimate over the steps the edge existed and one was held, steps.
    pub age_sum_steps: u64,
    /// Those steps.
    pub age_steps: u64,
    /// The largest such age, steps.
    pub age_max_steps: u64,
}

/// What one agent has of one in-neighbour over one link: the messages in flight and the
/// newest one that has arrived.
#[derive(Debug, Clone)]
pub struct Inbox<T> {
    pending: VecDeque<(u64, u64, T)>,
    /// On the shared medium: messages sent whose fate the medium has not told yet, with
    /// their send step.
    undecided: VecDeque<(u64, T)>,
    held: Option<(u64, T)>,
    /// Its counts.
    pub stats: LinkStats,
}

impl<T> Default for Inbox<T> {
    fn default() -> Self {
        Self {
            pending: VecDeque::new(),
            undecided: VecDeque::new(),
            held: None,
            stats: LinkStats::default(),
        }
    }
}

impl<T> Inbox<T> {
    /// The newest estimate that has arrived, with the step it was sent at.
    pub fn held(&self) -> Option<(u64, &T)> {
        self.held.as_ref().map(|(s, t)| (*s, t))
    }

    /// Forgets everything but the counts (a restart): what was in flight is lost.
    pub fn clear(&mut self) {
        self.stats.lost += (self.pending.len() + self.undecided.len()) as u64;
        self.pending.clear();
        self.undecided.clear();
        self.held = None;
    }

    /// The shared medium's fate of the message sent at `step`: it arrives at the given step,
    /// or is lost (`None`). A fate for a message it does not have (one it lost in a
    /// restart) is ignored.
    fn decide(&mut self, step: u64, arrival: Option<u64>) {
        let Some(i) = self.undecided.iter().position(|(s, _)| *s == step) else {
            return;
        };
        let (_, msg) = self.undecided.remove(i).expect("in range");
        match arrival {
            Some(at) => self.pending.push_back((at, step, msg)),
            None => self.stats.lost += 1,
        }
    }

    fn offer(&mut self, link: &Link, seed: u64, k: u64, range_m: f64, msg: T) {
        self.stats.sent += 1;
        match link.fate(seed, k, range_m) {
            None => self.stats.lost += 1,
            Some(at) => self.pending.push_back((at, k, msg)),
        }
    }

    /// Takes everything that has arrived by step k.
    fn deliver(&mut self, k: u64) {
        let mut i = 0;
        while i < self.pending.len() {
            if self.pending[i].0 <= k {
                let (_, sent, msg) = self.pending.remove(i).expect("in range");
                self.stats.delivered += 1;
                if self.held.as_ref().is_none_or(|(s, _)| sent > *s) {
                    self.held = Some((sent, msg));
                }
            } else {
                i += 1;
            }
        }
    }
}

/// Where a step's in-neighbour stands for the observer: its weight in the epoch of the step
/// and the estimate it holds, with its age in steps (`None`: never heard, contributes
/// nothing).
#[derive(Debug, Clone, Copy)]
pub struct Held<'a, T> {
    /// The node j.
    pub node: u32,
    /// aᵢⱼ in the step's epoch (> 0).
    pub weight: f64,
    /// (age in steps, message), or `None` if nothing has arrived yet.
    pub message: Option<(u64, &'a T)>,
}

/// The receiving side of every link into one agent, over every epoch of the graph.
#[derive(Debug, Clone)]
pub struct Links<T> {
    seed: u64,
    /// On the shared medium: the medium decides each message's fate ([`Links::decide`]).
    shared: bool,
    /// The nodes it may hear (the union over epochs), ascending.
    nodes: Vec<u32>,
    /// First step of each epoch, ascending from 0.
    epoch_starts: Vec<u64>,
    /// Per epoch, per node of `nodes`: (aᵢⱼ, link) if the edge exists then.
    edges: Vec<Vec<Option<(f64, Link)>>>,
    inboxes: Vec<Inbox<T>>,
    epoch: usize,
    ideal: bool,
    /// The step of the last [`Links::receive`].
    k: u64,
}

/// The links into agent `i` of a run: what [`Links::new`] needs, from the plan's channel
/// ([`crate::world::topology::Topology::links_into`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LinksInto {
    /// The nodes agent i may hear, ascending.
    pub nodes: Vec<u32>,
    /// First step of each epoch.
    pub epoch_starts: Vec<u64>,
    /// Per epoch, per node: (aᵢⱼ, link) if the edge exists in it.
    pub edges: Vec<Vec<Option<(f64, Link)>>>,
}

impl LinksInto {
    /// Ideal links from `nodes` ((j, aᵢⱼ), ascending j) into agent `to` of a static graph at
    /// step `dt` (tests and benchmarks; runs take theirs from the topology).
    pub fn ideal(to: u32, nodes: &[(u32, f64)], dt: f64) -> Self {
        Self {
            nodes: nodes.iter().map(|(j, _)| *j).collect(),
            epoch_starts: vec![0],
            edges: vec![
                nodes
                    .iter()
                    .map(|&(j, w)| {
                        let l = Link::resolve(j, to, &LinkParams::default(), PAYLOAD_BITS, dt, "")
                            .expect("the default link resolves");
                        Some((w, l))
                    })
                    .collect(),
            ],
        }
    }
}

impl<T> Links<T> {
    /// Empty inboxes for the links `into`, drawing with `seed`, each link deciding its own
    /// messages' fates (the per-link medium).
    pub fn new(into: &LinksInto, seed: u64) -> Self {
        Self::on(into, seed, false)
    }

    /// Empty inboxes for the links `into` on the shared medium (`shared`: the medium tells
    /// each message's fate, [`Links::decide`]) or the per-link one.
    pub fn on(into: &LinksInto, seed: u64, shared: bool) -> Self {
        let ideal = into.epoch_starts.len() == 1
            && into.edges[0]
                .iter()
                .all(|e| e.as_ref().is_some_and(|(_, l)| l.is_ideal()));
        Self {
            seed,
            shared,
            nodes: into.nodes.clone(),
            epoch_starts: into.epoch_starts.clone(),
            edges: into.edges.clone(),
            inboxes: into.nodes.iter().map(|_| Inbox::default()).collect(),
            epoch: 0,
            ideal: ideal && !shared,
            k: 0,
        }
    }

    /// The nodes it may hear, ascending: the order [`Links::receive`] expects them in.
    pub fn nodes(&self) -> &[u32] {
        &self.nodes
    }

    /// Whether every link is ideal and the graph static (then every step holds exactly the
    /// t_k messages).
    pub fn is_ideal(&self) -> bool {
        self.ideal
    }

    /// The inboxes, in the order of [`Links::nodes`].
    pub fn inboxes(&self) -> &[Inbox<T>] {
        &self.inboxes
    }

    /// The edges of the epoch step k is in, in the order of [`Links::nodes`].
    fn epoch_of(&mut self, k: u64) -> usize {
        if self.epoch_starts.get(self.epoch).is_some_and(|&s| s > k) {
            self.epoch = 0;
        }
        while self
            .epoch_starts
            .get(self.epoch + 1)
            .is_some_and(|&s| s <= k)
        {
            self.epoch += 1;
        }
        self.epoch
    }

    /// The shared medium's fate of the message node `from` sent at `step` (`Some(m)`: used
    /// from step m; `None`: lost). Call before [`Links::receive`] of the step it arrives at.
    pub fn decide(&mut self, from: u32, step: u64, arrival: Option<u64>) {
        if let Some(i) = self.nodes.iter().position(|&j| j == from) {
            self.inboxes[i].decide(step, arrival);
        }
    }

    /// Step k: `messages` are the t_k messages of [`Links::nodes`], in that order, with the
    /// senders' positions and whether their modems sent them; `position` is this agent's at
    /// t_k. Sends what is sent, takes what has arrived, and counts the ages of what is held
    /// on the edges of the epoch.
    pub fn receive(
        &mut self,
        k: u64,
        position: [f64; 2],
        messages: impl IntoIterator<Item = ([f64; 2], bool, T)>,
    ) {
        let e = self.epoch_of(k);
        self.k = k;
        for ((inbox, edge), (from, sent, msg)) in
            self.inboxes.iter_mut().zip(&self.edges[e]).zip(messages)
        {
            let Some((_, link)) = edge else { continue };
            if !sent {
                continue;
            }
            if self.shared {
                inbox.stats.sent += 1;
                inbox.undecided.push_back((k, msg));
                continue;
            }
            if !link.sends_at(k) {
                continue;
            }
            let range = if self.ideal {
                0.0
            } else {
                libm::hypot(from[0] - position[0], from[1] - position[1])
            };
            inbox.offer(link, self.seed, k, range, msg);
        }
        for (inbox, edge) in self.inboxes.iter_mut().zip(&self.edges[e]) {
            inbox.deliver(k);
            if edge.is_some()
                && let Some((sent, _)) = inbox.held
            {
                let age = k - sent;
                inbox.stats.age_sum_steps += age;
                inbox.stats.age_steps += 1;
                inbox.stats.age_max_steps = inbox.stats.age_max_steps.max(age);
            }
        }
    }

    /// The in-neighbours of the epoch of the last [`Links::receive`], ascending, with what
    /// each holds then.
    pub fn held(&self) -> impl Iterator<Item = Held<'_, T>> {
        let k = self.k;
        self.nodes
            .iter()
            .zip(&self.edges[self.epoch])
            .zip(&self.inboxes)
            .filter_map(move |((&node, edge), inbox)| {
                let (weight, _) = edge.as_ref()?;
                Some(Held {
                    node,
                    weight: *weight,
                    message: inbox.held().map(|(sent, m)| (k - sent, m)),
                })
            })
    }

    /// At the last [`Links::receive`]: the age of the stalest estimate held from the
    /// in-neighbours of the epoch, in steps; `Some(0)` if it hears no one, `None` if one of
    /// them was never heard.
    pub fn stalest(&self) -> Option<u64> {
        let mut worst = 0;
        for h in self.held() {
            worst = worst.max(h.message?.0);
        }
        Some(worst)
    }

    /// A restart at boundary k: every inbox starts empty (counts are kept).
    pub fn restart(&mut self) {
        for inbox in &mut self.inboxes {
            inbox.clear();
        }
    }

    /// The messages among `messages` (as for [`Links::receive`]) that a fresh set of inboxes
    /// would hold at step k: what a restarted agent hears at its restart boundary.
    pub fn heard_at_once<'m>(
        &mut self,
        k: u64,
        position: [f64; 2],
        messages: impl IntoIterator<Item = ([f64; 2], bool, &'m T)>,
    ) -> Vec<&'m T> {
        let e = self.epoch_of(k);
        let mut heard = Vec::new();
        if self.shared {
            // Every message on the shared medium takes its airtime: none is heard at once.
            return heard;
        }
        for (edge, (from, sent, msg)) in self.edges[e].iter().zip(messages) {
            let Some((_, link)) = edge else { continue };
            if !sent || !link.sends_at(k) {
                continue;
            }
            let range = libm::hypot(from[0] - position[0], from[1] - position[1]);
            if link.fate(self.seed, k, range) == Some(k) {
                heard.push(msg);
            }
        }
        heard
    }
}

/// One link's line of `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkSummary {
    /// j.
    pub from: u32,
    /// i.
    pub to: u32,
    /// Messages sent on it.
    pub sent: u64,
    /// Messages that arrived.
    pub delivered: u64,
    /// Messages lost.
    pub lost: u64,
    /// Mean age of the estimate i held from j, over the steps the edge existed and one was
    /// held, s (`null`: never heard).
    pub mean_age_s: Option<f64>,
    /// The largest such age, s.
    pub max_age_s: Option<f64>,
}

/// The channel seen from outside: the run loop follows every agent's links with the same
/// decisions its agents take ([`Links`] without payloads), fed with the vehicles' true
/// positions from the reports, so every backend reports the same link statistics.
#[derive(Debug, Clone)]
pub struct Monitor {
    links: Vec<Links<()>>,
    nodes: Vec<Vec<usize>>,
    stalest: Vec<Option<u64>>,
    stalest_sum: Vec<u64>,
    stalest_steps: Vec<u64>,
    stalest_max: Vec<u64>,
    unheard_steps: Vec<u64>,
    ideal: bool,
    dt: f64,
    k: u64,
}

impl Monitor {
    /// The number of agents.
    pub fn agents(&self) -> usize {
        self.links.len()
    }

    /// The links into every agent (index i − 1) of a run with `seed` and step `dt`, on the
    /// shared medium (`shared`) or the per-link one.
    pub fn new(into: &[LinksInto], seed: u64, dt: f64, shared: bool) -> Self {
        let links: Vec<Links<()>> = into.iter().map(|l| Links::on(l, seed, shared)).collect();
        let n = links.len();
        Self {
            ideal: links.iter().all(Links::is_ideal),
            nodes: into
                .iter()
                .map(|l| l.nodes.iter().map(|&j| j as usize).collect())
                .collect(),
            links,
            stalest: vec![Some(0); n],
            stalest_sum: vec![0; n],
            stalest_steps: vec![0; n],
            stalest_max: vec![0; n],
            unheard_steps: vec![0; n],
            dt,
            k: 0,
        }
    }

    /// Whether every link is ideal and the graph static.
    pub fn is_ideal(&self) -> bool {
        self.ideal
    }

    /// Agent index `idx` restarted at the current boundary.
    pub fn restart(&mut self, idx: usize) {
        self.links[idx].restart();
    }

    /// The shared medium's fate of the message node `from` sent at `step` to agent `to`
    /// (`Some(m)`: used from step m; `None`: lost), as the agent is told it.
    pub fn decide(&mut self, to: u32, from: u32, step: u64, arrival: Option<u64>) {
        self.links[to as usize - 1].decide(from, step, arrival);
    }

    /// Step k, with every node's true (x, y) at t_k and whether its t_k message went out
    /// (index = node, 0 the leader).
    pub fn observe(&mut self, k: u64, positions: &[[f64; 2]], sent: &[bool]) {
        self.k = k;
        for (idx, links) in self.links.iter_mut().enumerate() {
            let msgs = self.nodes[idx].iter().map(|&j| (positions[j], sent[j], ()));
            links.receive(k, positions[idx + 1], msgs);
            let s = links.stalest();
            self.stalest[idx] = s;
            match s {
                Some(a) => {
                    self.stalest_sum[idx] += a;
                    self.stalest_steps[idx] += 1;
                    self.stalest_max[idx] = self.stalest_max[idx].max(a);
                }
                None => self.unheard_steps[idx] += 1,
            }
        }
    }

    /// The age of agent index `idx`'s stalest held estimate at the last step, s (∞: an
    /// in-neighbour of the epoch was never heard).
    pub fn stalest_s(&self, idx: usize) -> f64 {
        self.stalest[idx].map_or(f64::INFINITY, |a| a as f64 * self.dt)
    }

    /// Agent index `idx` over the run: (mean, max) of [`Monitor::stalest_s`] over the steps
    /// where it was finite, s (`None`: it never was), and the number of steps at which some
    /// in-neighbour of the epoch had not been heard yet.
    pub fn stalest_summary(&self, idx: usize) -> (Option<f64>, Option<f64>, u64) {
        let n = self.stalest_steps[idx];
        let mean = (n > 0).then(|| self.stalest_sum[idx] as f64 / n as f64 * self.dt);
        let max = (n > 0).then(|| self.stalest_max[idx] as f64 * self.dt);
        (mean, max, self.unheard_steps[idx])
    }

    /// Every link into agent index `idx`, as (j, age of what i holds from j at the last
    /// step in s (∞: never heard), counts); only the links of the current epoch.
    pub fn edges(&self, idx: usize) -> impl Iterator<Item = (u32, f64, LinkStats)> + '_ {
        self.links[idx].held().map(move |h| {
            let pos = self.links[idx]
                .nodes()
                .iter()
                .position(|&j| j == h.node)
                .expect("a node it hears");
            let age = h.message.map_or(f64::INFINITY, |(a, _)| a as f64 * self.dt);
            (h.node, age, self.links[idx].inboxes()[pos].stats)
        })
    }

    /// The `links` of `summary.json`: every link of every agent (union over epochs), by
    /// receiving agent, then sender.
    pub fn summary(&self) -> Vec<LinkSummary> {
        let mut out = Vec::new();
        for (idx, links) in self.links.iter().enumerate() {
            for (&j, inbox) in links.nodes().iter().zip(links.inboxes()) {
                let st = inbox.stats;
                out.push(LinkSummary {
                    from: j,
                    to: idx as u32 + 1,
                    sent: st.sent,
                    delivered: st.delivered,
                    lost: st.lost,
                    mean_age_s: (st.age_steps > 0)
                        .then(|| st.age_sum_steps as f64 / st.age_steps as f64 * self.dt),
                    max_age_s: (st.age_steps > 0).then_some(st.age_max_steps as f64 * self.dt),
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(p: LinkParams) -> Link {
        Link::resolve(1, 2, &p, PAYLOAD_BITS, 0.1, "edge 1 -> 2").unwrap()
    }

    fn single(l: Link) -> LinksInto {
        LinksInto {
            nodes: vec![1],
            epoch_starts: vec![0],
            edges: vec![vec![Some((1.0, l))]],
        }
    }

    #[test]
    fn defaults_are_ideal_and_deliver_at_once() {
        let l = link(LinkParams::default());
        assert!(l.is_ideal());
        assert_eq!(l.fate(1, 7, 1e3), Some(7));
        let mut links = Links::new(&single(l), 1);
        assert!(links.is_ideal());
        for k in 0..5 {
            links.receive(k, [0.0; 2], [([0.0; 2], true, k)]);
            let h: Vec<_> = links.held().collect();
            assert_eq!(h[0].message, Some((0, &k)));
        }
    }

    #[test]
    fn a_fixed_delay_is_quantised_up_to_the_next_boundary() {
        // 0.25 s at h = 0.1 s arrives within step 2 and is used from step 3.
        let l = link(LinkParams {
            delay_s: Some(0.25),
            ..Default::default()
        });
        assert_eq!(l.fate(0, 10, 0.0), Some(13));
        // Exactly two steps: used at k + 2.
        let l = link(LinkParams {
            delay_s: Some(0.2),
            ..Default::default()
        });
        assert_eq!(l.fate(0, 10, 0.0), Some(12));
        let mut links = Links::new(&single(l), 0);
        let mut seen = Vec::new();
        for k in 0..6u64 {
            links.receive(k, [0.0; 2], [([0.0; 2], true, k)]);
            seen.push(links.held().next().unwrap().message.map(|(a, m)| (a, *m)));
        }
        assert_eq!(
            seen,
            vec![
                None,
                None,
                Some((2, 0)),
                Some((2, 1)),
                Some((2, 2)),
                Some((2, 3))
            ]
        );
        assert_eq!(links.stalest(), Some(2));
    }

    #[test]
    fn the_acoustic_delay_is_propagation_plus_transmission() {
        let l = link(LinkParams {
            model: Some(LinkModel::Acoustic),
            bitrate_bps: Some(5376.0),
            period_s: Some(0.5),
            ..Default::default()
        });
        // 2688 bits at 5376 bit/s = 0.5 s, 150 m at 1500 m/s = 0.1 s.
        assert!((l.delay_s(150.0) - 0.6).abs() < 1e-15);
        assert_eq!(l.fate(0, 0, 150.0), Some(6));
        assert!(l.sends_at(0) && !l.sends_at(4) && l.sends_at(5));
    }

    #[test]
    fn a_period_below_the_transmission_time_is_refused() {
        let e = Link::resolve(
            3,
            4,
            &LinkParams {
                model: Some(LinkModel::Acoustic),
                bitrate_bps: Some(1000.0),
                period_s: Some(1.0),
                ..Default::default()
            },
            PAYLOAD_BITS,
            0.1,
            "edge 3 -> 4",
        )
        .unwrap_err();
        assert!(e.contains("edge 3 -> 4") && e.contains("2.688"), "{e}");
        let e = Link::resolve(
            3,
            4,
            &LinkParams {
                model: Some(LinkModel::Acoustic),
                ..Default::default()
            },
            PAYLOAD_BITS,
            0.1,
            "edge 3 -> 4",
        )
        .unwrap_err();
        assert!(e.contains("bitrate_bps"), "{e}");
        let e = Link::resolve(
            3,
            4,
            &LinkParams {
                period_s: Some(0.15),
                ..Default::default()
            },
            PAYLOAD_BITS,
            0.1,
            "edge 3 -> 4",
        )
        .unwrap_err();
        assert!(e.contains("period_s") && e.contains("0.15"), "{e}");
    }

    #[test]
    fn loss_follows_its_probability_and_the_seed() {
        let l = link(LinkParams {
            loss: Some(0.3),
            ..Default::default()
        });
        let lost = (0..20_000).filter(|&k| l.fate(5, k, 0.0).is_none()).count();
        assert!((lost as f64 / 20_000.0 - 0.3).abs() < 0.015, "{lost}");
        let a: Vec<_> = (0..64).map(|k| l.fate(5, k, 0.0)).collect();
        let b: Vec<_> = (0..64).map(|k| l.fate(5, k, 0.0)).collect();
        let c: Vec<_> = (0..64).map(|k| l.fate(6, k, 0.0)).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let all = link(LinkParams {
            loss: Some(1.0),
            ..Default::default()
        });
        assert!((0..100).all(|k| all.fate(1, k, 0.0).is_none()));
    }

    #[test]
    fn range_dependent_loss_is_a_logistic() {
        let l = link(LinkParams {
            loss: Some(0.1),
            loss_range_m: Some(500.0),
            loss_range_width_m: Some(50.0),
            ..Default::default()
        });
        assert!((l.loss_probability(500.0) - (1.0 - 0.9 * 0.5)).abs() < 1e-15);
        assert!((l.loss_probability(0.0) - 0.1).abs() < 1e-4);
        assert!(l.loss_probability(2000.0) > 0.999_999);
        let mut prev = 0.0;
        for r in (0..2000).step_by(50) {
            let p = l.loss_probability(f64::from(r));
            assert!(p >= prev);
            prev = p;
        }
    }

    #[test]
    fn a_late_straggler_never_replaces_a_newer_estimate() {
        // Delay by range: far at step 0 (arrives at 3), near at step 1 (arrives at 1).
        let l = link(LinkParams {
            model: Some(LinkModel::Acoustic),
            bitrate_bps: Some(1e9),
            ..Default::default()
        });
        let mut links = Links::new(&single(l), 0);
        links.receive(0, [0.0; 2], [([400.0, 0.0], true, 0u64)]);
        links.receive(1, [0.0; 2], [([1.0, 0.0], true, 1u64)]);
        links.receive(2, [0.0; 2], [([1.0, 0.0], true, 2u64)]);
        links.receive(3, [0.0; 2], [([1.0, 0.0], true, 3u64)]);
        // Any delay above zero is used from the next boundary: 1 and 2 arrived at 2 and 3,
        // 0 at 3, after them, and is dropped.
        assert_eq!(links.held().next().unwrap().message, Some((1, &2)));
        assert_eq!(links.inboxes()[0].stats.delivered, 3);
    }

    #[test]
    fn a_restart_empties_the_inboxes_and_counts_what_was_in_flight() {
        let l = link(LinkParams {
            delay_s: Some(0.3),
            ..Default::default()
        });
        let mut links = Links::new(&single(l), 0);
        for k in 0..5u64 {
            links.receive(k, [0.0; 2], [([0.0; 2], true, k)]);
        }
        links.restart();
        assert_eq!(links.stalest(), None);
        assert_eq!(links.inboxes()[0].stats.lost, 3);
        let heard = links.heard_at_once(5, [0.0; 2], [([0.0; 2], true, &5u64)]);
        assert!(heard.is_empty());
    }

    #[test]
    fn epochs_switch_the_edges_and_weights() {
        let l = link(LinkParams::default());
        let into = LinksInto {
            nodes: vec![0, 1],
            epoch_starts: vec![0, 3],
            edges: vec![vec![Some((1.0, l)), None], vec![None, Some((2.0, l))]],
        };
        let mut links = Links::new(&into, 0);
        assert!(!links.is_ideal());
        for k in 0..5u64 {
            links.receive(
                k,
                [0.0; 2],
                [([0.0; 2], true, 10 + k), ([0.0; 2], true, 20 + k)],
            );
            let h: Vec<_> = links.held().map(|h| (h.node, h.weight)).collect();
            if k < 3 {
                assert_eq!(h, vec![(0, 1.0)]);
            } else {
                assert_eq!(h, vec![(1, 2.0)]);
                assert_eq!(links.held().next().unwrap().message, Some((0, &(20 + k))));
            }
        }
        // Node 1 sent only from step 3 on.
        assert_eq!(links.inboxes()[1].stats.sent, 2);
        assert_eq!(links.inboxes()[0].stats.sent, 3);
    }
}
