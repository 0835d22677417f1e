//! Randomised worlds (issue 36): per environment, scenario keys drawn from documented
//! distributions, keyed by the environment's seed, so that the same seed gives the same
//! world in every call, process and machine ([`crate::world::random`], purpose `Randomize`).
//!
//! A [`Draw`] names a key path ([`crate::config::keys`]: `vehicles[*].mass_kg`,
//! `environment.current_m_s[0]`, `channel.loss`), a distribution and how the drawn number
//! enters:
//!
//! | distribution | parameters (a, b) | draws |
//! |---|---|---|
//! | `uniform` | a ≤ b | x ~ U[a, b) |
//! | `normal` | mean a, standard deviation b ≥ 0 | x ~ N(a, b²) |
//! | `loguniform` | 0 < a ≤ b | ln x ~ U[ln a, ln b) |
//!
//! and `set` (the key becomes x), `scale` (the key's value times x) or `add` (plus x). A
//! `[*]` draws once per element (each vehicle its own mass), with the element's index in the
//! generator's key. The drawn scenario goes through the scenario's own checks like any
//! `set`: a draw that makes it invalid (a negative mass) is refused naming the key.

use toml::Value;

use crate::config::keys::{KeyError, leaves, scenario_of, set_path};
use crate::config::scenario::Scenario;
use crate::world::random::{Purpose, draws};

/// Why a randomisation cannot be used, naming the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RandomizeError {
    /// A key that the scenario does not have or that is not a number.
    #[error("randomize {key}: {why}")]
    Key {
        /// The key path as given.
        key: String,
        /// Why.
        why: String,
    },
    /// A distribution that cannot be drawn from.
    #[error("randomize {key}: {why}")]
    Distribution {
        /// The key path as given.
        key: String,
        /// Why.
        why: String,
    },
    /// The drawn scenario is not a valid one.
    #[error("randomize (seed {seed}): {why}")]
    Drawn {
        /// The seed drawn with.
        seed: u64,
        /// The scenario's complaint.
        why: String,
    },
}

/// A distribution (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// U[a, b).
    Uniform,
    /// N(a, b²).
    Normal,
    /// ln x ~ U[ln a, ln b).
    LogUniform,
}

impl Kind {
    /// `uniform`, `normal` or `loguniform`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "uniform" => Some(Kind::Uniform),
            "normal" => Some(Kind::Normal),
            "loguniform" => Some(Kind::LogUniform),
            _ => None,
        }
    }
}

/// How a drawn number enters its key (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Apply {
    /// The key becomes x.
    Set,
    /// The key's value times x.
    Scale,
    /// The key's value plus x.
    Add,
}

impl Apply {
    /// `set`, `scale` or `add`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "set" => Some(Apply::Set),
            "scale" => Some(Apply::Scale),
            "add" => Some(Apply::Add),
            _ => None,
        }
    }
}

/// One key drawn (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Draw {
    /// The key path.
    pub key: String,
    /// The distribution.
    pub kind: Kind,
    /// Its first parameter.
    pub a: f64,
    /// Its second parameter.
    pub b: f64,
    /// How the number enters.
    pub apply: Apply,
}

impl Draw {
    /// Its problem, if its parameters cannot be drawn from (NaN-safe).
    fn check(&self) -> Result<(), RandomizeError> {
        let (a, b) = (self.a, self.b);
        let bad = |why: String| {
            Err(RandomizeError::Distribution {
                key: self.key.clone(),
                why,
            })
        };
        if !a.is_finite() || !b.is_finite() {
            return bad(format!("parameters ({a}, {b}) must be finite"));
        }
        match self.kind {
            Kind::Uniform if a > b => bad(format!("uniform needs a <= b (got {a}, {b})")),
            Kind::Normal if b < 0.0 => {
                bad(format!("normal needs a standard deviation >= 0 (got {b})"))
            }
            Kind::LogUniform if !(a > 0.0 && a <= b) => {
                bad(format!("loguniform needs 0 < a <= b (got {a}, {b})"))
            }
            _ => Ok(()),
        }
    }

    /// The number drawn for element `element` of draw `index` with `seed`.
    fn sample(&self, seed: u64, index: usize, element: usize) -> f64 {
        let id = ((index as u64) << 32) | element as u64;
        let mut d = draws(seed, Purpose::Randomize, id, 0);
        match self.kind {
            Kind::Uniform => self.a + (self.b - self.a) * d.uniform(),
            Kind::Normal => self.a + self.b * d.normal(),
            Kind::LogUniform => {
                let (la, lb) = (libm::log(self.a), libm::log(self.b));
                libm::exp(la + (lb - la) * d.uniform())
            }
        }
    }
}

/// A checked list of draws over a base scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Randomize {
    base: Value,
    draws: Vec<Draw>,
}

impl Randomize {
    /// `draws` over `base`: refused, naming the key, for a key `base` does not have or that
    /// is not a number, or a distribution that cannot be drawn from.
    pub fn new(base: &Scenario, draws: Vec<Draw>) -> Result<Self, RandomizeError> {
        let base = Value::try_from(base).expect("a scenario serialises");
        for d in &draws {
            d.check()?;
            leaves(&base, &d.key).map_err(|KeyError(why)| RandomizeError::Key {
                key: d.key.clone(),
                why,
            })?;
        }
        Ok(Self { base, draws })
    }

    /// The draws.
    pub fn draws(&self) -> &[Draw] {
        &self.draws
    }

    /// Every number drawn with `seed`: (concrete key, value set), in order.
    pub fn values(&self, seed: u64) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (index, d) in self.draws.iter().enumerate() {
            let here = leaves(&self.base, &d.key).expect("checked");
            for (element, (path, old)) in here.into_iter().enumerate() {
                let x = d.sample(seed, index, element);
                let v = match d.apply {
                    Apply::Set => x,
                    Apply::Scale => old * x,
                    Apply::Add => old + x,
                };
                out.push((path, v));
            }
        }
        out
    }

    /// The base scenario with the numbers drawn with `seed` (its seed left as it is: the
    /// caller sets the run's).
    pub fn scenario(&self, seed: u64) -> Result<Scenario, RandomizeError> {
        let mut v = self.base.clone();
        let drawn = |why: String| RandomizeError::Drawn { seed, why };
        for (path, x) in self.values(seed) {
            // An integer key takes the nearest integer.
            let value = if integer_at(&v, &path) == Some(true) {
                Value::Integer(libm::round(x) as i64)
            } else {
                Value::Float(x)
            };
            set_path(&mut v, &path, value).map_err(|KeyError(why)| drawn(why))?;
        }
        let s = scenario_of(v).map_err(|KeyError(why)| drawn(why))?;
        s.validate("<randomized scenario>")
            .map_err(|e| drawn(e.to_string()))?;
        Ok(s)
    }
}

/// Whether the value at the concrete `path` of `root` is an integer.
fn integer_at(root: &Value, path: &str) -> Option<bool> {
    let mut cur = root;
    for part in path.split('.') {
        let (name, mut rest) = match part.find('[') {
            Some(i) => (&part[..i], &part[i..]),
            None => (part, ""),
        };
        cur = cur.as_table()?.get(name)?;
        while let Some(close) = rest.find(']') {
            let i: usize = rest[1..close].parse().ok()?;
            cur = cur.as_array()?.get(i)?;
            rest = &rest[close + 1..];
        }
    }
    Some(cur.is_integer())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn draw(key: &str, kind: Kind, a: f64, b: f64, apply: Apply) -> Draw {
        Draw {
            key: key.into(),
            kind,
            a,
            b,
            apply,
        }
    }

    fn base() -> Scenario {
        Scenario::paper()
    }

    #[test]
    fn the_same_seed_draws_the_same_world_and_each_vehicle_its_own() {
        let r = Randomize::new(
            &base(),
            vec![
                draw("vehicles[*].mass_kg", Kind::Uniform, 0.8, 1.2, Apply::Scale),
                draw(
                    "environment.current_m_s[0]",
                    Kind::Normal,
                    0.0,
                    0.1,
                    Apply::Add,
                ),
            ],
        )
        .unwrap();
        let (a, b, c) = (r.values(7), r.values(7), r.values(8));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let n = base().vehicles.len();
        assert_eq!(a.len(), n + 1);
        assert_eq!(a[0].0, "vehicles[0].mass_kg");
        // Each vehicle its own factor, within [0.8, 1.2) of its own mass.
        for (i, v) in base().vehicles.iter().enumerate() {
            let f = a[i].1 / v.mass_kg;
            assert!((0.8..1.2).contains(&f), "{f}");
        }
        assert_ne!(
            a[0].1 / base().vehicles[0].mass_kg,
            a[1].1 / base().vehicles[1].mass_kg
        );
        let s = r.scenario(7).unwrap();
        assert_eq!(s.vehicles[2].mass_kg.to_bits(), a[2].1.to_bits());
        assert_eq!(s.environment.current_m_s[0].to_bits(), a[n].1.to_bits());
    }

    #[test]
    fn unknown_keys_and_bad_distributions_are_refused_naming_them() {
        let refused = |d: Draw| Randomize::new(&base(), vec![d]).unwrap_err().to_string();
        let e = refused(draw(
            "vehicles[*].mass",
            Kind::Uniform,
            0.8,
            1.2,
            Apply::Scale,
        ));
        assert!(
            e.contains("randomize vehicles[*].mass") && e.contains("no such key"),
            "{e}"
        );
        let e = refused(draw("name", Kind::Uniform, 0.0, 1.0, Apply::Set));
        assert!(
            e.contains("randomize name") && e.contains("not a number"),
            "{e}"
        );
        let e = refused(draw("channel.loss", Kind::Uniform, 0.5, 0.1, Apply::Set));
        assert!(e.contains("uniform needs a <= b (got 0.5, 0.1)"), "{e}");
        let e = refused(draw("dt_s", Kind::Normal, 0.0, -1.0, Apply::Add));
        assert!(e.contains("standard deviation >= 0"), "{e}");
        let e = refused(draw("dt_s", Kind::LogUniform, 0.0, 1.0, Apply::Scale));
        assert!(e.contains("loguniform needs 0 < a <= b"), "{e}");
        let e = refused(draw("dt_s", Kind::Uniform, f64::NAN, 1.0, Apply::Scale));
        assert!(e.contains("must be finite"), "{e}");
        // A draw that makes the scenario invalid is refused by its own checks.
        let r = Randomize::new(
            &base(),
            vec![draw(
                "vehicles[0].mass_kg",
                Kind::Uniform,
                -2.0,
                -1.0,
                Apply::Set,
            )],
        )
        .unwrap();
        let e = r.scenario(1).unwrap_err().to_string();
        assert!(
            e.contains("randomize (seed 1)") && e.contains("mass"),
            "{e}"
        );
    }

    #[test]
    fn the_draws_over_ten_thousand_environments_have_their_distributions_mean_and_spread() {
        let r = Randomize::new(
            &base(),
            vec![
                draw("dt_s", Kind::Uniform, 2.0, 4.0, Apply::Set),
                draw("duration_s", Kind::Normal, 5.0, 0.5, Apply::Set),
                draw("controller.gamma", Kind::LogUniform, 1.0, 100.0, Apply::Set),
            ],
        )
        .unwrap();
        let n = 10_000;
        let mut cols = [Vec::new(), Vec::new(), Vec::new()];
        for seed in 0..n {
            for (c, (_, v)) in r.values(seed).into_iter().enumerate() {
                cols[c].push(v);
            }
        }
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64;
            (m, var.sqrt())
        };
        // Within 4 standard errors of the mean, 5 % of the spread.
        let close = |(m, s): (f64, f64), mean: f64, sd: f64| {
            assert!(
                (m - mean).abs() < 4.0 * sd / (n as f64).sqrt(),
                "mean {m} vs {mean}"
            );
            assert!((s - sd).abs() < 0.05 * sd, "sd {s} vs {sd}");
        };
        close(stats(&cols[0]), 3.0, 2.0 / 12f64.sqrt());
        assert!(cols[0].iter().all(|x| (2.0..4.0).contains(x)));
        close(stats(&cols[1]), 5.0, 0.5);
        let logs: Vec<f64> = cols[2].iter().map(|x| libm::log(*x)).collect();
        let l = libm::log(100.0);
        close(stats(&logs), l / 2.0, l / libm::sqrt(12.0));
    }
}
