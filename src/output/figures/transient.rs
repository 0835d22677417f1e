//! The transient that Figs. 4 and 5 zoom on, so their convergence is visible on any run
//! length.
//!
//! A figure's signals are *deviations*: per agent and component, an error series (for
//! Fig. 4 x̂ᵢ − x₀, ŷᵢ − y₀, ψ̂ᵢ − ψ₀; for Fig. 5 xᵢ − (x₀ + dᵢ), yᵢ − (y₀ + dᵢ),
//! ψᵢ − (ψ₀ + dᵢ)) with a tolerance of [`TOLERANCE`] = 2 % of the range (max − min over the
//! recorded run) of the leader's signal it is compared with (the reference's range is the
//! same: dᵢ is constant). The figure's *settling time* is the first recorded time from which
//! every deviation stays within its tolerance up to the end of the record ([`settling_time`]).
//! The zoomed window is [t₀, T] with T the settling time, or t₀ + [`MAX_FRACTION`] = 10 % of
//! the recorded run when the deviations never settle (the last sample is outside), when they
//! settle later than that, or when they are within tolerance from the first sample on
//! ([`window`]).

/// Fraction of a signal's range within which an agent counts as converged.
pub const TOLERANCE: f64 = 0.02;

/// The longest zoomed window, as a fraction of the recorded run.
pub const MAX_FRACTION: f64 = 0.1;

/// One agent's error in one component, sampled at `t`.
#[derive(Debug, Clone)]
pub struct Deviation<'a> {
    /// Sample times, s.
    pub t: &'a [f64],
    /// The error at each sample (same length as `t`; extra samples of either are ignored).
    pub error: Vec<f64>,
    /// Largest |error| that counts as converged.
    pub tolerance: f64,
}

/// `TOLERANCE` × (max − min) of the finite values of `signal` (0 when it has none).
pub fn tolerance_of(signal: &[f64]) -> f64 {
    let (lo, hi) = signal
        .iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    if hi >= lo { TOLERANCE * (hi - lo) } else { 0.0 }
}

/// The first sample time from which every deviation stays within its tolerance (a NaN
/// error is outside); `None` when one is outside at its last sample or has no samples.
pub fn settling_time(deviations: &[Deviation<'_>]) -> Option<f64> {
    let mut settled = f64::NEG_INFINITY;
    for d in deviations {
        let n = d.t.len().min(d.error.len());
        if n == 0 {
            return None;
        }
        let outside = |k: usize| !(d.error[k].abs() <= d.tolerance);
        let from = match (0..n).rev().find(|&k| outside(k)) {
            Some(k) if k == n - 1 => return None,
            Some(k) => k + 1,
            None => 0,
        };
        settled = settled.max(d.t[from]);
    }
    settled.is_finite().then_some(settled)
}

/// The zoomed window [t₀, `end`] of a figure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// Where it ends, s.
    pub end: f64,
    /// The settling time ([`settling_time`]), if the deviations settle.
    pub settled: Option<f64>,
    /// The window is the first [`MAX_FRACTION`] of the record, not the settling time.
    pub capped: bool,
}

impl Window {
    /// The zoomed panel's title: the window and why it ends there.
    pub fn title(&self) -> String {
        let pct = |f: f64| format!("{} %", f * 100.0);
        let within = format!("within {} of the leader's range", pct(TOLERANCE));
        let first = format!("the first {} s", seconds(self.end));
        match (self.capped, self.settled) {
            (false, _) => format!("{first}: from then on every agent stays {within}"),
            (true, None) => format!(
                "{first} ({} of the run; not {within} at the end)",
                pct(MAX_FRACTION)
            ),
            (true, Some(s)) => format!(
                "{first} ({} of the run; every agent {within} from {} s)",
                pct(MAX_FRACTION),
                seconds(s)
            ),
        }
    }
}

/// Seconds to three significant digits (at most three decimals).
fn seconds(v: f64) -> String {
    let decimals = match v.abs() {
        a if a >= 100.0 => 0,
        a if a >= 10.0 => 1,
        a if a >= 1.0 => 2,
        _ => 3,
    };
    format!("{v:.decimals$}")
}

/// The zoomed window of a figure whose record has the times `t`, starting at `t[0]`: up to
/// the settling time if it lies after the start and within the first [`MAX_FRACTION`] of the
/// record, else that fraction.
pub fn window(t: &[f64], deviations: &[Deviation<'_>]) -> Window {
    let settled = settling_time(deviations);
    let (Some(&t0), Some(&t1)) = (t.first(), t.last()) else {
        return Window {
            end: 0.0,
            settled,
            capped: true,
        };
    };
    let cap = t0 + MAX_FRACTION * (t1 - t0);
    match settled {
        Some(s) if s > t0 && s <= cap => Window {
            end: s,
            settled,
            capped: false,
        },
        _ => Window {
            end: cap,
            settled,
            capped: true,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 100 s at 20 ms.
    fn times() -> Vec<f64> {
        (0..=5000).map(|k| f64::from(k) * 0.02).collect()
    }

    fn deviation(t: &[f64], error: Vec<f64>, tolerance: f64) -> Deviation<'_> {
        Deviation {
            t,
            error,
            tolerance,
        }
    }

    #[test]
    fn a_series_that_converges_at_a_known_time_gives_that_window() {
        let t = times();
        // A decaying oscillation 50 e^{−t/2} cos 3t against 2 % of a 100-wide range: it last
        // leaves ±2 near t = 6.3 s (found by brute force below); its window ends on the sample
        // after that.
        let slow: Vec<f64> = t
            .iter()
            .map(|&s| 50.0 * libm::exp(-s / 2.0) * libm::cos(3.0 * s))
            .collect();
        let tol = tolerance_of(&[-50.0, 20.0, 50.0, f64::NAN]);
        assert_eq!(tol, 2.0);
        let expected = t[slow.iter().rposition(|e| e.abs() > tol).unwrap() + 1];
        assert!((5.0..7.0).contains(&expected), "{expected}");
        // A second agent within tolerance from 4 s on: the slower one decides.
        let at4 = t.iter().position(|&s| s >= 4.0).unwrap();
        let fast: Vec<f64> = (0..t.len())
            .map(|k| if k < at4 { -10.0 } else { 1.5 })
            .collect();
        let both = [deviation(&t, fast.clone(), tol), deviation(&t, slow, tol)];
        assert_eq!(settling_time(&both), Some(expected));
        let w = window(&t, &both);
        assert_eq!((w.end, w.capped), (expected, false));
        assert!(w.title().contains("from then on"), "{}", w.title());
        let w = window(&t, &[deviation(&t, fast, tol)]);
        assert_eq!((w.end, w.capped), (t[at4], false));
    }

    #[test]
    fn a_series_that_never_converges_or_too_late_gives_the_first_tenth() {
        let t = times();
        let tenth = 0.1 * t[5000];
        // Never: outside at the last sample (one spike at the end is enough).
        let mut e = vec![0.0; t.len()];
        e[5000] = 3.0;
        let w = window(&t, &[deviation(&t, e, 1.0)]);
        assert_eq!(
            w,
            Window {
                end: tenth,
                settled: None,
                capped: true
            }
        );
        assert!(
            w.title().contains("10 % of the run; not within 2 %"),
            "{}",
            w.title()
        );
        // Too late: within tolerance from 40 s on, beyond the first 10 s.
        let at40 = t.iter().position(|&s| s >= 40.0).unwrap();
        let e: Vec<f64> = (0..t.len())
            .map(|k| if k < at40 { 5.0 } else { 0.0 })
            .collect();
        let w = window(&t, &[deviation(&t, e, 1.0)]);
        assert_eq!((w.end, w.settled, w.capped), (tenth, Some(t[at40]), true));
        // Within tolerance from the first sample: nothing to zoom on but the first 10 %.
        let w = window(&t, &[deviation(&t, vec![0.5; t.len()], 1.0)]);
        assert_eq!((w.end, w.settled), (tenth, Some(0.0)));
        // NaN is outside; so is anything against a constant signal's tolerance of 0.
        assert_eq!(
            settling_time(&[deviation(&t, vec![f64::NAN; t.len()], 1.0)]),
            None
        );
        assert_eq!(tolerance_of(&[3.0, 3.0]), 0.0);
        let titled = |end: f64| {
            Window {
                end,
                settled: None,
                capped: true,
            }
            .title()
        };
        assert!(titled(29.998).starts_with("the first 30.0 s (10 % of the run"));
        assert!(titled(7.3412).starts_with("the first 7.34 s"));
        assert!(titled(0.25).starts_with("the first 0.250 s"));
        assert_eq!(
            settling_time(&[deviation(&t, vec![1e-12; t.len()], 0.0)]),
            None
        );
    }
}
