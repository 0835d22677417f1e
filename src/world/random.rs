//! Seeded draws, keyed by what they are for: the only randomness in shoal.
//!
//! Every random number of a run (a message lost or not, a sensor's noise, a generated graph's
//! edges, a generated vehicle's coefficients and start) comes from
//! [`draws`]`(seed, purpose, id, step)`: a ChaCha8 stream (`rand_chacha`, a counter-based
//! generator) whose 256-bit key is (scenario `seed`, [`Purpose`], `id`) and whose stream
//! number is the step. A draw therefore depends on nothing but its key: not on which
//! process makes it, in which order, or how many draws were made before. In-process,
//! multi-process and any other layout give the same bits; another seed gives other bits.
//!
//! `id` is an agent id for a vehicle's draws and [`edge_id`]`(from, to)` for a link's.

use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// What a draw is for (part of its key, so two purposes never share numbers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// Whether a message on a link is lost (id: [`edge_id`]).
    Loss = 1,
    /// A vehicle's measurement noise on η and ν (id: the agent).
    Noise = 2,
    /// Whether a generated random graph has an edge (id: [`edge_id`], step 0;
    /// [`crate::world::topology::Generated`]).
    Graph = 3,
    /// A generated vehicle's perturbed coefficients (step 0) and initial spread (step 1)
    /// (id: the agent; [`crate::config::fleet`]).
    Fleet = 4,
    /// A vehicle's spread start (id: the agent, step 0; [`crate::config::start`]).
    Start = 5,
    /// A node's ALOHA offset in its p-th period (id: the node, step p;
    /// [`crate::world::modem::Schedule`]).
    Mac = 6,
    /// Whether a reception on the shared medium survives its SNR (id: [`edge_id`], step:
    /// the send step; [`crate::world::medium`]).
    Medium = 7,
    /// A randomised world's parameter (id: the draw's index in its list · 2³² + the element
    /// a `[*]` stands for, step 0; [`crate::config::randomize`]).
    Randomize = 8,
}

/// The id of the link `from → to` in a draw's key.
pub fn edge_id(from: u32, to: u32) -> u64 {
    (u64::from(from) << 32) | u64::from(to)
}

/// The draws of one key: call [`Draws::uniform`] and [`Draws::normal`] in a fixed order.
pub struct Draws(ChaCha8Rng);

/// The generator for (`seed`, `purpose`, `id`, `step`).
pub fn draws(seed: u64, purpose: Purpose, id: u64, step: u64) -> Draws {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(purpose as u64).to_le_bytes());
    key[16..24].copy_from_slice(&id.to_le_bytes());
    key[24..].copy_from_slice(b"shoal.v1");
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(step);
    Draws(rng)
}

impl Draws {
    /// Uniform on [0, 1), 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box–Muller from two uniforms; the second of the pair is dropped, so
    /// every call takes exactly two 64-bit words).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]: ln is finite
        let u2 = self.uniform();
        (-2.0 * libm::log(u1)).sqrt() * libm::cos(std::f64::consts::TAU * u2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_gives_the_same_numbers_and_other_keys_others() {
        let a: Vec<f64> = (0..4)
            .map(|_| draws(7, Purpose::Loss, 3, 10).uniform())
            .collect();
        assert!(a.iter().all(|x| *x == a[0]));
        let mut seen = vec![a[0]];
        for d in [
            draws(8, Purpose::Loss, 3, 10).uniform(),
            draws(7, Purpose::Noise, 3, 10).uniform(),
            draws(7, Purpose::Loss, 4, 10).uniform(),
            draws(7, Purpose::Loss, 3, 11).uniform(),
        ] {
            assert!(!seen.contains(&d), "{d} repeats {seen:?}");
            seen.push(d);
        }
    }

    #[test]
    fn uniform_and_normal_have_their_moments() {
        let n = 20_000;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let mut d = draws(1, Purpose::Noise, 1, k);
            let u = d.uniform();
            assert!((0.0..1.0).contains(&u));
            su += u;
            let z = d.normal();
            sn += z;
            sn2 += z * z;
        }
        let nf = n as f64;
        assert!((su / nf - 0.5).abs() < 0.01, "mean {}", su / nf);
        assert!((sn / nf).abs() < 0.03, "mean {}", sn / nf);
        assert!((sn2 / nf - 1.0).abs() < 0.04, "var {}", sn2 / nf);
    }

    #[test]
    fn edge_ids_are_distinct_by_direction() {
        assert_ne!(edge_id(1, 2), edge_id(2, 1));
        assert_eq!(edge_id(0, 1), 1);
    }
}
