//! A vehicle's modem, on the sending side (issue 35, decision B29): how many bits one estimate
//! takes ([`Encoding`]), whether the vehicle speaks at all at a chance to ([`Trigger`]), and
//! when its chances are on the shared medium ([`Schedule`]: TDMA slots or ALOHA offsets).
//!
//! **Encodings** of the 42 numbers of an estimate (χ̂: 6, Â: 36):
//!
//! | `encoding` | payload bits | what the receiver gets |
//! |---|---|---|
//! | `"f64"` (default) | 42 · 64 = 2688 | the values |
//! | `"f32"` | 42 · 32 = 1344 | each value rounded to the nearest `f32`: relative error ≤ 2⁻²⁴ |
//! | `"q16"` | 42 · 16 + 2 · 32 = 736 | each value as a 16-bit integer q ∈ [−32767, 32767] over its group's range [−s, s], x' = q·s/32767, one `f32` scale s per group (χ̂ and Â), s = max\|x\| of the group rounded up to an `f32`: \|x' − x\| ≤ s/65534 (half a step) |
//!
//! The sender encodes, the receiver's observer uses the decoded values (so the quantization
//! error enters layer 1 as it would at sea); the sender's own observer keeps its exact
//! estimate. A value that is not finite is sent as it is (the run stops on it anyway).
//!
//! **Event-triggered sending** (`event_threshold`, `max_silence_s`): at each chance to send,
//! the vehicle sends only if what its receivers hold of it is off by more than the threshold
//! in some of the 42 values, or if it has been silent for `max_silence_s` or longer; the
//! first chance after the start (or a restart: a modem that restarts has forgotten what it
//! sent) always sends. What the receivers hold is the last message sent, as they hold it: with
//! `neighbour_hold = "zoh"` its values, with `"model"` its χ̂ propagated by its Â to now
//! (e^{Â(t − t_s)} χ̂(t_s), the caller's `predict`) and its Â; so under the model hold a
//! vehicle whose estimate follows its own model stays silent.
//!
//! **Schedules** on the shared medium (on the per-link medium a link's chances are its
//! `period_s`, as before), each vehicle with its period P (a whole number of steps) and its
//! airtime A = (header + payload bits) / bitrate:
//!
//! * `"tdma"`: one frame per period, one slot per transmitting node in ascending id (node 0,
//!   the leader's beacon, first), each slot its node's airtime plus the guard; node n's p-th
//!   transmission starts at p·P + Σ (slots before n). Every node has the same period, and the
//!   frame must fit in it (refused otherwise, naming both).
//! * `"aloha"`: node n's p-th transmission starts at p·Pₙ + U·(Pₙ − Aₙ), U uniform in [0, 1)
//!   keyed (seed, mac, n, p): once per period at a seeded random offset, never running into
//!   its next period.
//!
//! A transmission that starts at t in [t_k, t_{k+1}) carries the estimate of t_k: its send
//! step is k = ⌊t/h⌋ (to 10⁻⁹ of a step, so a start on a boundary is that boundary's).

use serde::{Deserialize, Serialize};

use crate::check::{Problems, whole_steps};
use crate::world::acoustics::{Acoustics, Modulation, from_db};
use crate::world::random::{self, Purpose};

/// How many numbers an estimate message carries: χ̂ (6) and Â (36).
pub const VALUES: u32 = 42;

/// How an estimate is put into bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Encoding {
    /// 64-bit floats: the values as they are (the default; today's 2688 bits).
    #[default]
    F64,
    /// 32-bit floats.
    F32,
    /// 16-bit integers over a per-message, per-group range (module docs).
    Q16,
}

impl Encoding {
    /// Its name in the scenario file.
    pub fn as_str(self) -> &'static str {
        match self {
            Encoding::F64 => "f64",
            Encoding::F32 => "f32",
            Encoding::Q16 => "q16",
        }
    }

    /// The payload of one message, bits.
    pub fn payload_bits(self) -> u32 {
        match self {
            Encoding::F64 => VALUES * 64,
            Encoding::F32 => VALUES * 32,
            Encoding::Q16 => VALUES * 16 + 2 * 32,
        }
    }

    /// The values the receiver decodes from `chi` and `a` (in place).
    pub fn apply(self, chi: &mut [f64], a: &mut [f64]) {
        match self {
            Encoding::F64 => {}
            Encoding::F32 => {
                for v in chi.iter_mut().chain(a.iter_mut()) {
                    *v = f64::from(*v as f32);
                }
            }
            Encoding::Q16 => {
                quantize(chi);
                quantize(a);
            }
        }
    }

    /// The bound on |x' − x| of [`Encoding::apply`] for a value x of a group whose largest
    /// magnitude is `max_abs` (for tests and docs/acoustic.md).
    pub fn error_bound(self, x: f64, max_abs: f64) -> f64 {
        match self {
            Encoding::F64 => 0.0,
            Encoding::F32 => x.abs() * f64::from(f32::EPSILON) / 2.0 + f64::from(f32::MIN_POSITIVE),
            Encoding::Q16 => scale_of(max_abs) / 65534.0 * (1.0 + 1e-12),
        }
    }
}

/// q16's scale of a group with largest magnitude `max_abs`: it rounded up to an `f32`.
fn scale_of(max_abs: f64) -> f64 {
    let s = max_abs as f32;
    let s = if f64::from(s) < max_abs {
        s.next_up()
    } else {
        s
    };
    f64::from(s)
}

/// q16 of one group, in place (module docs).
fn quantize(group: &mut [f64]) {
    if group.iter().any(|v| !v.is_finite()) {
        return;
    }
    let max_abs = group.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if max_abs == 0.0 {
        return;
    }
    let s = scale_of(max_abs);
    for v in group.iter_mut() {
        let q = (*v / s * 32767.0).round().clamp(-32767.0, 32767.0);
        *v = q * s / 32767.0;
    }
}

/// What a receiver holds of a message's χ̂ (`chi`, `a`) some steps after it was sent
/// ([`Trigger::decide`]).
pub type Predict<'a> = dyn Fn(&[f64], &[f64], u64) -> [f64; 6] + 'a;

/// The zero-order hold's [`Predict`]: the values as they arrived.
pub fn held_as_sent(chi: &[f64], _a: &[f64], _steps: u64) -> [f64; 6] {
    std::array::from_fn(|i| chi[i])
}

/// The event trigger of one sender (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trigger {
    threshold: Option<f64>,
    max_silence_steps: Option<u64>,
    /// The step and the 42 values of the last message sent.
    last: Option<(u64, [f64; 42])>,
}

impl Trigger {
    /// A trigger sending when some value moved by more than `threshold` (`None`: at every
    /// chance) or after `max_silence_steps` steps of silence (`None`: no limit).
    pub fn new(threshold: Option<f64>, max_silence_steps: Option<u64>) -> Self {
        Self {
            threshold,
            max_silence_steps,
            last: None,
        }
    }

    /// At a chance to send at step k with these values: whether to send (and if so,
    /// remembers them). `predict(chi, a, steps)` is the χ̂ a receiver holds `steps` steps
    /// after a message of (`chi`, `a`) (module docs).
    pub fn decide(&mut self, k: u64, chi: &[f64], a: &[f64], predict: &Predict<'_>) -> bool {
        let send = match (&self.last, self.threshold) {
            (None, _) | (_, None) => true,
            (Some((at, last)), Some(threshold)) => {
                let held = predict(&last[..6], &last[6..], k - at);
                let far = |v: &f64, l: &f64| !((v - l).abs() <= threshold);
                let moved = chi.iter().zip(&held).any(|(v, l)| far(v, l))
                    || a.iter().zip(&last[6..]).any(|(v, l)| far(v, l));
                moved || self.max_silence_steps.is_some_and(|m| k - at >= m)
            }
        };
        if send {
            let mut values = [0.0; 42];
            for (slot, v) in values.iter_mut().zip(chi.iter().chain(a)) {
                *slot = *v;
            }
            self.last = Some((k, values));
        }
        send
    }

    /// A restart: it has forgotten what it sent.
    pub fn restart(&mut self) {
        self.last = None;
    }
}

/// The medium access control of the shared medium.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mac {
    /// Time slots, one per transmitting node (the default).
    #[default]
    Tdma,
    /// Once per period at a seeded random offset.
    Aloha,
}

impl Mac {
    /// Its name in the scenario file.
    pub fn as_str(self) -> &'static str {
        match self {
            Mac::Tdma => "tdma",
            Mac::Aloha => "aloha",
        }
    }
}

/// When one node transmits on the shared medium (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schedule {
    /// The node.
    pub node: u32,
    /// P, s.
    pub period_s: f64,
    /// A, s.
    pub airtime_s: f64,
    /// The TDMA slot's offset in the frame, s (`None`: ALOHA).
    pub slot_offset_s: Option<f64>,
    seed: u64,
    dt: f64,
}

impl Schedule {
    /// Node `node`'s TDMA slot at `slot_offset_s` into each frame of `period_s`.
    pub fn tdma(node: u32, period_s: f64, airtime_s: f64, slot_offset_s: f64, dt: f64) -> Self {
        Self {
            node,
            period_s,
            airtime_s,
            slot_offset_s: Some(slot_offset_s),
            seed: 0,
            dt,
        }
    }

    /// Node `node`'s ALOHA schedule, its offsets drawn with `seed`.
    pub fn aloha(node: u32, period_s: f64, airtime_s: f64, seed: u64, dt: f64) -> Self {
        Self {
            node,
            period_s,
            airtime_s,
            slot_offset_s: None,
            seed,
            dt,
        }
    }

    /// The start of the p-th transmission, s.
    pub fn start_s(&self, p: u64) -> f64 {
        let base = p as f64 * self.period_s;
        match self.slot_offset_s {
            Some(o) => base + o,
            None => {
                let u = random::draws(self.seed, Purpose::Mac, u64::from(self.node), p).uniform();
                base + u * (self.period_s - self.airtime_s)
            }
        }
    }

    /// The send step of a transmission starting at `start_s`.
    pub fn step_of(&self, start_s: f64) -> u64 {
        (start_s / self.dt + 1e-9).floor().max(0.0) as u64
    }

    /// The transmission whose send step is k, if there is one: (p, its start, s). At most
    /// one, since the period is at least a step and every start lies within its period.
    pub fn at_step(&self, k: u64) -> Option<(u64, f64)> {
        let t = k as f64 * self.dt;
        // The p whose period holds t_k, and the one before (its start may fall in step k).
        let p = (t / self.period_s + 1e-9).floor() as u64;
        (p.saturating_sub(1)..=p + 1)
            .map(|q| (q, self.start_s(q)))
            .find(|&(_, s)| self.step_of(s) == k)
    }

    /// The start of its first transmission whose send step is after k, s.
    pub fn next_after(&self, k: u64) -> f64 {
        let t = (k + 1) as f64 * self.dt;
        let mut p = (t / self.period_s + 1e-9).floor() as u64;
        p = p.saturating_sub(1);
        loop {
            let s = self.start_s(p);
            if self.step_of(s) > k {
                return s;
            }
            p += 1;
        }
    }
}

/// When a node has a chance to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Chances {
    /// Never (a node nobody hears: it has nothing to send on).
    Never,
    /// At the steps k ≡ 0 mod this (the per-link medium: its links' common period; 1 when
    /// the links' own periods decide alone).
    Every(u64),
    /// Its slot or offset on the shared medium.
    Scheduled(Schedule),
}

impl Chances {
    /// Whether step k is a chance.
    pub fn at(&self, k: u64) -> bool {
        match self {
            Chances::Never => false,
            Chances::Every(p) => k.is_multiple_of(*p),
            Chances::Scheduled(s) => s.at_step(k).is_some(),
        }
    }
}

/// One node's modem on the sending side: at each step, whether its estimate goes out and
/// what of it the receivers decode (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sender {
    encoding: Encoding,
    trigger: Trigger,
    chances: Chances,
}

impl Sender {
    /// Today's sender: every step, the values as they are (the per-link medium's links then
    /// decide by their own periods).
    pub fn plain() -> Self {
        Self::new(Encoding::F64, Trigger::new(None, None), Chances::Every(1))
    }

    /// A sender with `encoding`, `trigger` and `chances`.
    pub fn new(encoding: Encoding, trigger: Trigger, chances: Chances) -> Self {
        Self {
            encoding,
            trigger,
            chances,
        }
    }

    /// Its chances.
    pub fn chances(&self) -> &Chances {
        &self.chances
    }

    /// Step k with the estimate's values `chi`, `a`: whether it sends, the values decoded
    /// in place when it does (the receivers' view; unchanged when it does not); `predict` is
    /// what its receivers hold of a message ([`Trigger::decide`]).
    pub fn send(&mut self, k: u64, chi: &mut [f64], a: &mut [f64], predict: &Predict<'_>) -> bool {
        let sent = self.chances.at(k) && self.trigger.decide(k, chi, a, predict);
        if sent {
            self.encoding.apply(chi, a);
        }
        sent
    }

    /// A restart: the modem has forgotten what it sent (its chances stay the schedule's).
    pub fn restart(&mut self) {
        self.trigger.restart();
    }
}

/// Which channel a run has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Medium {
    /// Every link j → i its own channel (decision B13; the default, today's bits).
    #[default]
    Links,
    /// One half-duplex broadcast medium for every vehicle ([`crate::world::medium`]).
    Shared,
}

/// The modem's and the medium's keys of the scenario's `[channel]` table (decision B29):
/// a vehicle has one modem, so none of them is an edge's. Every key is optional; the
/// physics' and the MAC's keys need `medium = "shared"`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModemParams {
    /// `"links"` (every edge its own channel) or `"shared"` (one medium). Default `"links"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub medium: Option<Medium>,
    /// `"tdma"` or `"aloha"` (shared medium). Default `"tdma"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mac: Option<Mac>,
    /// `"f64"`, `"f32"` or `"q16"` (module docs). Default `"f64"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoding: Option<Encoding>,
    /// Bits of a message besides its payload (addresses, sequence number, checksum), ≥ 0.
    /// Default 0 (the per-link model's 2688 bits).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub header_bits: Option<u32>,
    /// Send only when what the receivers hold of it (the last message sent, propagated by
    /// the model hold) is off by more than this in some value, ≥ 0. Default: send at every
    /// chance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub event_threshold: Option<f64>,
    /// With `event_threshold`: send anyway after this long a silence, s (a whole number of
    /// steps). Default: no limit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_silence_s: Option<f64>,
    /// The carrier frequency, kHz, > 0 (Thorp's absorption). Default 25.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carrier_khz: Option<f64>,
    /// The modem's band, kHz, > 0 (the noise it hears; Eb/N₀ = SINR·B/R). Default 5.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bandwidth_khz: Option<f64>,
    /// The source level, dB re 1 µPa at 1 m. Default 180.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source_level_db: Option<f64>,
    /// The ambient noise spectral level over the band, dB re 1 µPa²/Hz. Default 50 (a
    /// moderate sea state at 25 kHz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_level_db: Option<f64>,
    /// k of the transmission loss k·10·log₁₀(d), in [1, 2]. Default 1.5.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spreading: Option<f64>,
    /// `"fsk"` (non-coherent) or `"bpsk"` (coherent), for the bit error rate. Default `"fsk"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modulation: Option<Modulation>,
    /// The signal-to-interference ratio at which a modem captures the stronger of two
    /// overlapping packets, dB. Default 10.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub capture_db: Option<f64>,
    /// The guard after every TDMA slot, s, ≥ 0: it must cover the largest propagation delay
    /// between two vehicles, or slots may overlap at a receiver. Default 0.2 (300 m at
    /// 1500 m/s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guard_s: Option<f64>,
}

impl ModemParams {
    /// The medium.
    pub fn medium(&self) -> Medium {
        self.medium.unwrap_or_default()
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        self.encoding.unwrap_or_default()
    }

    /// Bits of one message: header and payload.
    pub fn message_bits(&self) -> u32 {
        self.header_bits.unwrap_or(0) + self.encoding().payload_bits()
    }

    /// Whether a sender always sends at its chances, with the f64 encoding and no header:
    /// today's per-link messages, bit for bit.
    pub fn is_plain(&self) -> bool {
        self.medium() == Medium::Links
            && self.encoding() == Encoding::F64
            && self.header_bits.unwrap_or(0) == 0
            && self.event_threshold.is_none()
    }

    /// The link budget of the shared medium.
    pub fn acoustics(&self) -> Acoustics {
        Acoustics {
            carrier_khz: self.carrier_khz.unwrap_or(25.0),
            bandwidth_hz: self.bandwidth_khz.unwrap_or(5.0) * 1000.0,
            source_level_db: self.source_level_db.unwrap_or(180.0),
            noise_level_db: self.noise_level_db.unwrap_or(50.0),
            spreading: self.spreading.unwrap_or(1.5),
            modulation: self.modulation.unwrap_or_default(),
        }
    }

    /// The capture threshold as a power ratio.
    pub fn capture_ratio(&self) -> f64 {
        from_db(self.capture_db.unwrap_or(10.0))
    }

    /// The TDMA guard, s.
    pub fn guard_s(&self) -> f64 {
        self.guard_s.unwrap_or(0.2)
    }

    /// A sender's trigger at step `dt` (checked values).
    pub fn trigger(&self, dt: f64) -> Trigger {
        Trigger::new(
            self.event_threshold,
            self.max_silence_s.and_then(|s| whole_steps(s, dt)),
        )
    }

    /// Checks the values under `key` (`channel`), each on its own and against `medium`,
    /// at step `dt`.
    pub fn check(&self, key: &str, dt: f64, p: &mut Problems) {
        let name = |k: &str| format!("{key}.{k}");
        if let Some(v) = self.event_threshold {
            p.non_negative(&name("event_threshold"), v);
        }
        if let Some(v) = self.max_silence_s {
            if self.event_threshold.is_none() {
                p.push(format!(
                    "{} = {v} needs {}: without a trigger a vehicle sends at every chance",
                    name("max_silence_s"),
                    name("event_threshold")
                ));
            } else if whole_steps(v, dt).is_none() {
                p.push(format!(
                    "{} must be a whole number of steps of dt_s = {dt} (got {v})",
                    name("max_silence_s")
                ));
            }
        }
        for (k, v) in [
            ("carrier_khz", self.carrier_khz),
            ("bandwidth_khz", self.bandwidth_khz),
        ] {
            if let Some(v) = v {
                p.positive(&name(k), v);
            }
        }
        for (k, v) in [
            ("source_level_db", self.source_level_db),
            ("noise_level_db", self.noise_level_db),
            ("capture_db", self.capture_db),
        ] {
            if let Some(v) = v {
                p.finite(&name(k), v);
            }
        }
        if let Some(v) = self.spreading
            && !(1.0..=2.0).contains(&v)
        {
            p.push(format!("{} must be in [1, 2] (got {v})", name("spreading")));
        }
        if let Some(v) = self.guard_s {
            p.non_negative(&name("guard_s"), v);
        }
        if self.medium() == Medium::Links {
            let shared_only = [
                ("mac", self.mac.is_some()),
                ("carrier_khz", self.carrier_khz.is_some()),
                ("bandwidth_khz", self.bandwidth_khz.is_some()),
                ("source_level_db", self.source_level_db.is_some()),
                ("noise_level_db", self.noise_level_db.is_some()),
                ("spreading", self.spreading.is_some()),
                ("modulation", self.modulation.is_some()),
                ("capture_db", self.capture_db.is_some()),
                ("guard_s", self.guard_s.is_some()),
            ];
            for (k, given) in shared_only {
                if given {
                    p.push(format!(
                        "{} is a key of the shared medium: it needs {} = \"shared\" (the per-link channel has no {k})",
                        name(k),
                        name("medium")
                    ));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(seed: u64) -> ([f64; 6], [f64; 36]) {
        let mut d = random::draws(seed, Purpose::Loss, 99, 0);
        let chi =
            std::array::from_fn(|i| (d.uniform() - 0.5) * [400.0, 300.0, 6.0, 2.0, 2.0, 0.2][i]);
        let a = std::array::from_fn(|_| (d.uniform() - 0.5) * 0.01);
        (chi, a)
    }

    #[test]
    fn the_encodings_decode_within_their_bounds() {
        for seed in 0..200 {
            let (chi, a) = values(seed);
            for enc in [Encoding::F64, Encoding::F32, Encoding::Q16] {
                let (mut c, mut m) = (chi, a);
                enc.apply(&mut c, &mut m);
                for (group, decoded) in [(&chi[..], &c[..]), (&a[..], &m[..])] {
                    let max_abs = group.iter().fold(0.0_f64, |x, v| x.max(v.abs()));
                    for (x, y) in group.iter().zip(decoded) {
                        let err = (x - y).abs();
                        assert!(err <= enc.error_bound(*x, max_abs), "{enc:?}: {x} -> {y}");
                    }
                }
                if enc == Encoding::F64 {
                    assert_eq!((c, m), (chi, a));
                }
            }
        }
        assert_eq!(Encoding::F64.payload_bits(), 2688);
        assert_eq!(Encoding::Q16.payload_bits(), 736);
    }

    #[test]
    fn q16_keeps_the_largest_value_and_zero_groups() {
        let mut chi = [100.0, -50.0, 0.0, 1.0, 0.0, 0.0];
        let mut a = [0.0; 36];
        Encoding::Q16.apply(&mut chi, &mut a);
        assert_eq!(chi[0], 100.0);
        assert_eq!(a, [0.0; 36]);
        // 1 m/s at a 100 m scale: a step of 100/32767, the error at most half of it.
        assert!((chi[3] - 1.0).abs() <= 100.0 / 65534.0);
    }

    impl Trigger {
        fn decide_zoh(&mut self, k: u64, chi: &[f64], a: &[f64]) -> bool {
            self.decide(k, chi, a, &held_as_sent)
        }
    }

    #[test]
    fn the_trigger_under_the_model_hold_compares_with_what_the_receivers_predict() {
        // A receiver predicts x(t) = x_s + 0.1 (t − t_s) per step: a vehicle moving so is
        // never off, one that stops is off after 0.5 / 0.1 = 5 steps (threshold 0.45).
        let predict = |chi: &[f64], _a: &[f64], steps: u64| -> [f64; 6] {
            std::array::from_fn(|i| {
                if i == 0 {
                    chi[0] + 0.1 * steps as f64
                } else {
                    chi[i]
                }
            })
        };
        let a = [0.0; 36];
        let mut t = Trigger::new(Some(0.45), None);
        assert!(t.decide(0, &[0.0; 6], &a, &predict));
        for k in 1..20 {
            let x = 0.1 * k as f64;
            assert!(
                !t.decide(k, &[x, 0.0, 0.0, 0.0, 0.0, 0.0], &a, &predict),
                "{k}"
            );
        }
        // It stops at 1.9: the prediction runs on.
        let stopped = [1.9, 0.0, 0.0, 0.0, 0.0, 0.0];
        let sends: Vec<u64> = (20..30)
            .filter(|&k| t.decide(k, &stopped, &a, &predict))
            .collect();
        assert_eq!(sends, vec![24, 29]);
    }

    #[test]
    fn the_trigger_sends_on_a_move_or_after_the_silence() {
        let mut t = Trigger::new(Some(0.1), Some(10));
        let a = [0.0; 36];
        assert!(t.decide_zoh(0, &[0.0; 6], &a), "the first chance sends");
        assert!(!t.decide_zoh(1, &[0.05, 0.0, 0.0, 0.0, 0.0, 0.0], &a));
        assert!(
            t.decide_zoh(2, &[0.15, 0.0, 0.0, 0.0, 0.0, 0.0], &a),
            "moved 0.15"
        );
        for k in 3..12 {
            assert!(
                !t.decide_zoh(k, &[0.15, 0.0, 0.0, 0.0, 0.0, 0.0], &a),
                "{k}"
            );
        }
        assert!(
            t.decide_zoh(12, &[0.15, 0.0, 0.0, 0.0, 0.0, 0.0], &a),
            "10 steps of silence"
        );
        t.restart();
        assert!(
            t.decide_zoh(13, &[0.15, 0.0, 0.0, 0.0, 0.0, 0.0], &a),
            "a restarted modem sends"
        );
        let mut every = Trigger::new(None, None);
        assert!((0..5).all(|k| every.decide_zoh(k, &[0.0; 6], &a)));
    }

    #[test]
    fn a_schedule_has_one_transmission_per_period_in_its_own_step() {
        let dt = 0.1;
        for s in [
            Schedule::tdma(2, 2.0, 0.15, 0.5, dt),
            Schedule::aloha(2, 2.0, 0.15, 7, dt),
            Schedule::aloha(3, 0.1, 0.05, 7, dt),
        ] {
            let mut seen = Vec::new();
            for k in 0..400 {
                if let Some((p, start)) = s.at_step(k) {
                    assert_eq!(s.step_of(start), k);
                    assert!(start >= p as f64 * s.period_s - 1e-12);
                    assert!(start + s.airtime_s <= (p + 1) as f64 * s.period_s + 1e-12);
                    seen.push(p);
                }
            }
            let periods = (400.0 * dt / s.period_s).round() as u64;
            assert_eq!(seen, (0..periods).collect::<Vec<_>>(), "{s:?}");
        }
    }
}
