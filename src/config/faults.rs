//! Fault injection and recovery: planned kills, the restart budget, and how a restarted
//! agent rejoins (docs/model-decisions.md B9).
//!
//! An agent process stands for a vehicle's onboard computer. When it dies its memory (the
//! observer state χ̂, Â and Ŵ) is lost; the vehicle's physical state is not. A restart
//! happens at a step boundary k, the agent's last completed one (the step after its last
//! record; other agents may be further on or behind):
//!
//! * the new agent starts at t_k from its vehicle's η(t_k), ν(t_k) (kept by the
//!   supervisor), with the W̄ of its knowledge file (`--weights DIR`), running the
//!   constant-W̄ law of eq. (42) from then on, whatever the run's mode;
//! * its observer restarts from zero (the paper's initial condition) or from the mean of
//!   its in-neighbours' estimates for t_k as they published them ([`RejoinObserver`],
//!   [`rejoin_estimate`]): only neighbours' data. An in-neighbour that restarts at the same
//!   boundary counts with the estimate it published for t_k before it went down (left out,
//!   two adjacent agents killed together would restart from nothing); node 0 (the leader)
//!   counts like any neighbour;
//! * while an agent is down its simulated time holds, and so does that of every agent that
//!   hears it (directly or through others) once it needs the agent's next estimate; the
//!   rest go on. Every quantity of the rejoin is taken at t_k, so a planned schedule gives
//!   the same bits on every run and in every backend.
//!
//! Planned kills ([`Kill`], `--kill i@t`) take effect at the first step boundary at or after
//! t. Crashes (an agent process that dies for any other reason) are restarted the same way,
//! within an OTP-style budget ([`RestartBudget`]): at most `max_restarts` unplanned restarts
//! in any `restart_window_s` of wall time, with exponential back-off between repeated
//! attempts for one agent ([`backoff`]).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::model::observer::Estimate;

/// Errors of fault options.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// A `--kill` argument that is not `AGENT@SECONDS`.
    #[error("--kill {given:?}: {why} (expected AGENT@SECONDS, e.g. 3@20)")]
    Parse {
        /// The argument.
        given: String,
        /// What is wrong.
        why: String,
    },
    /// A kill that does not fit the run.
    #[error("--kill {kill}: {why}")]
    Invalid {
        /// The kill, as `i@t`.
        kill: String,
        /// What is wrong.
        why: String,
    },
    /// A bad budget.
    #[error("{0}")]
    Budget(String),
}

/// How a restarted agent's observer starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RejoinObserver {
    /// χ̂ = 0, Â = 0 (the paper's initial condition).
    Zero,
    /// The mean of the estimates the in-neighbours published for the restart boundary
    /// (default).
    #[default]
    Neighbours,
}

impl RejoinObserver {
    /// `"zero"` or `"neighbours"`.
    pub fn as_str(self) -> &'static str {
        match self {
            RejoinObserver::Zero => "zero",
            RejoinObserver::Neighbours => "neighbours",
        }
    }
}

impl std::str::FromStr for RejoinObserver {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "zero" => Ok(RejoinObserver::Zero),
            "neighbours" => Ok(RejoinObserver::Neighbours),
            _ => Err(format!("{s:?} is not zero or neighbours")),
        }
    }
}

/// The observer a restarted agent starts with: zero, or the mean of `neighbours` (its
/// in-neighbours' published estimates for the boundary, ascending node id; zero if it hears
/// nobody). Both backends call this, so both get the same bits.
pub fn rejoin_estimate<'a>(
    how: RejoinObserver,
    neighbours: impl IntoIterator<Item = &'a Estimate>,
) -> Estimate {
    let mut e = Estimate::zero();
    if how == RejoinObserver::Zero {
        return e;
    }
    let mut count = 0u32;
    for n in neighbours {
        e.chi += n.chi;
        e.a += n.a;
        count += 1;
    }
    if count > 0 {
        let c = f64::from(count);
        e.chi /= c;
        e.a /= c;
    }
    e
}

/// The observer value of an agent restarting at boundary k with its vehicle at `eta`: by
/// `how` over the t_k `messages` of the nodes it hears (in the order of `links.nodes`) that
/// its fresh links deliver at once ([`crate::world::channel::Links::heard_at_once`]; on an ideal
/// channel every in-neighbour's).
pub fn rejoin_value<'a>(
    links: &crate::world::channel::LinksInto,
    seed: u64,
    how: RejoinObserver,
    k: u64,
    eta: crate::Vec3,
    messages: impl IntoIterator<Item = &'a crate::model::agent::Message>,
) -> Estimate {
    if how == RejoinObserver::Zero {
        return rejoin_estimate(how, std::iter::empty());
    }
    let mut fresh: crate::world::channel::Links<Estimate> =
        crate::world::channel::Links::new(links, seed);
    let heard = fresh.heard_at_once(
        k,
        [eta.x, eta.y],
        messages
            .into_iter()
            .map(|m| (m.position, m.sent, &m.estimate)),
    );
    rejoin_estimate(how, heard)
}

/// A planned kill: agent `agent` at the first step boundary at or after `t_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Kill {
    /// The agent id.
    pub agent: u32,
    /// Simulated time, s.
    pub t_s: f64,
}

impl std::fmt::Display for Kill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.agent, self.t_s)
    }
}

impl std::str::FromStr for Kill {
    type Err = FaultError;
    fn from_str(s: &str) -> Result<Self, FaultError> {
        let bad = |why: &str| FaultError::Parse {
            given: s.to_string(),
            why: why.to_string(),
        };
        let (a, t) = s.split_once('@').ok_or_else(|| bad("no '@'"))?;
        let agent: u32 = a
            .trim()
            .parse()
            .map_err(|_| bad(&format!("agent {a:?} is not a whole number")))?;
        let t_s: f64 = t
            .trim()
            .parse()
            .map_err(|_| bad(&format!("time {t:?} is not a number of seconds")))?;
        Ok(Kill { agent, t_s })
    }
}

impl Kill {
    /// The step boundary k (t_k = k·dt ≥ t_s, the first such) of this kill.
    pub fn step(&self, dt_s: f64) -> u64 {
        // A tolerance of 1e-9 steps keeps 0.3 at boundary 300 for dt = 1 ms.
        (self.t_s / dt_s - 1e-9).ceil().max(0.0) as u64
    }
}

/// Default `--max-restarts`.
pub const DEFAULT_MAX_RESTARTS: u32 = 5;
/// Default `--restart-window-s`.
pub const DEFAULT_RESTART_WINDOW_S: f64 = 60.0;
/// First back-off delay (the second attempt for one agent; the first is immediate).
pub const BACKOFF_FIRST: Duration = Duration::from_millis(100);
/// Largest back-off delay.
pub const BACKOFF_MAX: Duration = Duration::from_secs(5);

/// Fault options of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Faults {
    /// Planned kills, in the order given.
    #[serde(default)]
    pub kills: Vec<Kill>,
    /// How a restarted agent's observer starts.
    #[serde(default)]
    pub rejoin_observer: RejoinObserver,
    /// Unplanned restarts allowed within `restart_window_s`.
    pub max_restarts: u32,
    /// The budget's window, wall-clock seconds.
    pub restart_window_s: f64,
}

impl Default for Faults {
    fn default() -> Self {
        Self {
            kills: Vec::new(),
            rejoin_observer: RejoinObserver::Neighbours,
            max_restarts: DEFAULT_MAX_RESTARTS,
            restart_window_s: DEFAULT_RESTART_WINDOW_S,
        }
    }
}

impl Faults {
    /// Checks the kills against a run of `agents` agents and `steps` steps of `dt_s`, and
    /// the budget. A kill must name an agent, lie in [0, duration) and not repeat.
    pub fn validate(&self, agents: u32, steps: u64, dt_s: f64) -> Result<(), FaultError> {
        if !(self.restart_window_s > 0.0 && self.restart_window_s.is_finite()) {
            return Err(FaultError::Budget(format!(
                "--restart-window-s must be > 0 (got {})",
                self.restart_window_s
            )));
        }
        let mut seen = std::collections::BTreeSet::new();
        for k in &self.kills {
            let invalid = |why: String| FaultError::Invalid {
                kill: k.to_string(),
                why,
            };
            if !(1..=agents).contains(&k.agent) {
                return Err(invalid(format!(
                    "agent {} is not an agent of the run (agents are 1..={agents})",
                    k.agent
                )));
            }
            if !(k.t_s >= 0.0 && k.t_s.is_finite()) {
                return Err(invalid(format!("t = {} s must be >= 0", k.t_s)));
            }
            let step = k.step(dt_s);
            if step >= steps {
                return Err(invalid(format!(
                    "t = {} s is not before the end of the run ({} s)",
                    k.t_s,
                    steps as f64 * dt_s
                )));
            }
            if !seen.insert((k.agent, step)) {
                return Err(invalid(format!(
                    "agent {} is already killed at step {step}",
                    k.agent
                )));
            }
        }
        Ok(())
    }

    /// The planned kills by step boundary, agents ascending.
    pub fn schedule(&self, dt_s: f64) -> std::collections::BTreeMap<u64, Vec<u32>> {
        let mut m = std::collections::BTreeMap::<u64, Vec<u32>>::new();
        for k in &self.kills {
            m.entry(k.step(dt_s)).or_default().push(k.agent);
        }
        for v in m.values_mut() {
            v.sort_unstable();
        }
        m
    }
}

/// The OTP-style budget of unplanned restarts: at most `max` within any `window`.
#[derive(Debug, Clone)]
pub struct RestartBudget {
    max: u32,
    window: Duration,
    recent: VecDeque<Instant>,
}

impl RestartBudget {
    /// A budget of `max` restarts per `window`.
    pub fn new(max: u32, window: Duration) -> Self {
        Self {
            max,
            window,
            recent: VecDeque::new(),
        }
    }

    /// Takes one restart at `now`; `false` if that exceeds the budget.
    pub fn take(&mut self, now: Instant) -> bool {
        while self
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) >= self.window)
        {
            self.recent.pop_front();
        }
        if self.recent.len() as u32 >= self.max {
            return false;
        }
        self.recent.push_back(now);
        true
    }
}

/// The delay before attempt `attempt` (1-based) to start one agent: none for the first,
/// then [`BACKOFF_FIRST`] doubling up to [`BACKOFF_MAX`].
pub fn backoff(attempt: u32) -> Duration {
    if attempt <= 1 {
        return Duration::ZERO;
    }
    let factor = 1u32 << (attempt - 2).min(16);
    (BACKOFF_FIRST * factor).min(BACKOFF_MAX)
}

/// Why an agent was restarted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reason {
    /// A planned `--kill`.
    Scheduled,
    /// The process died otherwise.
    Crashed,
}

impl Reason {
    /// `"scheduled"` or `"crashed"`, as in `summary.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Scheduled => "scheduled",
            Reason::Crashed => "crashed",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Mat6, Vec6};

    #[test]
    fn kills_parse_and_map_to_boundaries() {
        let k: Kill = "3@20".parse().unwrap();
        assert_eq!((k.agent, k.t_s), (3, 20.0));
        assert_eq!(k.step(0.001), 20_000);
        assert_eq!("5@35.5".parse::<Kill>().unwrap().step(0.001), 35_500);
        assert_eq!("1@0.0004".parse::<Kill>().unwrap().step(0.001), 1);
        assert_eq!("1@0.3".parse::<Kill>().unwrap().step(0.001), 300);
        for bad in ["3", "x@1", "3@y", "@1", "-1@2"] {
            let e = bad.parse::<Kill>().unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn validation_names_the_kill() {
        let f = |kills: &[&str]| Faults {
            kills: kills.iter().map(|k| k.parse().unwrap()).collect(),
            ..Faults::default()
        };
        assert!(f(&["3@1", "5@1", "3@2"]).validate(5, 3000, 0.001).is_ok());
        let e = f(&["6@1"])
            .validate(5, 3000, 0.001)
            .unwrap_err()
            .to_string();
        assert!(e.contains("6@1") && e.contains("1..=5"), "{e}");
        let e = f(&["2@3"])
            .validate(5, 3000, 0.001)
            .unwrap_err()
            .to_string();
        assert!(e.contains("end of the run"), "{e}");
        let e = f(&["2@NaN"])
            .validate(5, 3000, 0.001)
            .unwrap_err()
            .to_string();
        assert!(e.contains(">= 0"), "{e}");
        let e = f(&["2@1", "2@0.9999999"])
            .validate(5, 3000, 0.001)
            .unwrap_err()
            .to_string();
        assert!(e.contains("already killed"), "{e}");
        let g = Faults {
            restart_window_s: 0.0,
            ..Faults::default()
        };
        assert!(
            g.validate(5, 10, 0.001)
                .unwrap_err()
                .to_string()
                .contains("window")
        );
        let sched = f(&["3@1", "1@1", "2@2"]).schedule(0.001);
        assert_eq!(sched[&1000], vec![1, 3]);
        assert_eq!(sched[&2000], vec![2]);
    }

    #[test]
    fn budget_slides_and_backoff_doubles() {
        let mut b = RestartBudget::new(2, Duration::from_secs(10));
        let t0 = Instant::now();
        assert!(b.take(t0));
        assert!(b.take(t0 + Duration::from_secs(1)));
        assert!(!b.take(t0 + Duration::from_secs(2)));
        assert!(b.take(t0 + Duration::from_secs(11)));
        assert_eq!(backoff(1), Duration::ZERO);
        assert_eq!(backoff(2), BACKOFF_FIRST);
        assert_eq!(backoff(3), 2 * BACKOFF_FIRST);
        assert_eq!(backoff(40), BACKOFF_MAX);
    }

    #[test]
    fn rejoin_estimate_is_the_neighbours_mean() {
        let a = Estimate {
            chi: Vec6::repeat(1.0),
            a: Mat6::identity(),
        };
        let b = Estimate {
            chi: Vec6::repeat(3.0),
            a: Mat6::zeros(),
        };
        let m = rejoin_estimate(RejoinObserver::Neighbours, [&a, &b]);
        assert_eq!(m.chi, Vec6::repeat(2.0));
        assert_eq!(m.a, Mat6::identity() * 0.5);
        assert_eq!(
            rejoin_estimate(RejoinObserver::Zero, [&a]),
            Estimate::zero()
        );
        assert_eq!(
            rejoin_estimate(RejoinObserver::Neighbours, std::iter::empty()),
            Estimate::zero()
        );
    }
}
