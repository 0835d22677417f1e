//! Many fleets per call (issue 36, `shoal::run::batch`): every environment of a batch is the
//! run a single `Sim` of its plan gives, bit for bit, whatever the number of threads; a
//! diverging environment is reported and reset and its neighbours keep their bits; bad
//! inputs are refused naming them.

use std::sync::Arc;

use shoal::Vec3;
use shoal::config::scenario::Scenario;
use shoal::run::batch::{Batch, Ended, PlanFor};
use shoal::run::error::RunError;
use shoal::run::stepping::Sim;
use shoal_test_support::{learn_plan, root};

/// The acoustic world (noise, loss and the current drawn from the seed) for 2 s (20 steps);
/// environment b's episode e has seed 100 + b + 1000 e, and environment `wild` (if any) a
/// learning gain that diverges within 0.2 s.
fn plans(wild: Option<usize>) -> PlanFor {
    let mut s = Scenario::load(&root().join("scenarios/acoustic.toml")).unwrap();
    s.duration_s = 2.0;
    Arc::new(move |b, e| {
        let mut s = s.clone();
        s.seed = 100 + b as u64 + 1000 * e;
        if Some(b) == wild {
            s.controller.gamma = 1e12;
        }
        Ok(learn_plan(s, "ring"))
    })
}

/// Vehicle 2's τ in environment b at step k.
fn tau_of(b: usize, k: u64) -> Vec3 {
    Vec3::new(10.0 * b as f64 - 20.0, 5.0 - k as f64, 0.5 * b as f64)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// `steps` steps of a batch of `n` environments on `threads` threads, vehicle 2 external.
fn batch_run(
    n: usize,
    threads: usize,
    steps: u64,
    wild: Option<usize>,
) -> (Batch, Vec<Vec<Ended>>) {
    let mut batch = Batch::new(n, plans(wild), &[2], false, threads).unwrap();
    let mut ends = Vec::new();
    for k in 0..steps {
        let tau: Vec<f64> = (0..n)
            .flat_map(|b| tau_of(b, k).as_slice().to_vec())
            .collect();
        batch.step(&tau).unwrap();
        ends.push(batch.ended());
    }
    (batch, ends)
}

#[test]
fn every_environment_is_its_own_sim_bit_for_bit_on_one_two_or_three_threads() {
    let (n, steps) = (8, 12);
    let (one, _) = batch_run(n, 1, steps, None);
    for b in 0..n {
        let mut sim = Sim::new(plans(None)(b, 0).unwrap(), &[2], false).unwrap();
        for k in 0..steps {
            sim.step(1, &[(2, tau_of(b, k))]).unwrap();
        }
        let s = sim.state();
        let buf = one.buffers();
        let rows = |v: &[f64], w: usize| bits(&v[b * 5 * w..(b + 1) * 5 * w]);
        assert_eq!(rows(&buf.eta, 3), bits(&s.eta), "env {b} eta");
        assert_eq!(rows(&buf.nu, 3), bits(&s.nu), "env {b} nu");
        assert_eq!(rows(&buf.chi_hat, 6), bits(&s.chi_hat), "env {b} chi_hat");
        assert_eq!(rows(&buf.a_hat, 36), bits(&s.a_hat), "env {b} a_hat");
        assert_eq!(rows(&buf.tau, 3), bits(&s.tau), "env {b} tau");
        assert_eq!(rows(&buf.tracking_error, 1), bits(&s.tracking_error));
        assert_eq!(buf.step[b], s.step);
    }
    // The environments differ (their seeds draw their noise), and vehicle 2 took its τ.
    let buf = one.buffers();
    assert_ne!(bits(&buf.eta[..15]), bits(&buf.eta[15..30]));
    assert_eq!(bits(&buf.tau[3..6]), bits(tau_of(0, steps - 1).as_slice()));
    for threads in [2, 3] {
        let (other, _) = batch_run(n, threads, steps, None);
        assert!(other.buffers() == one.buffers(), "{threads} threads");
    }
}

#[test]
fn an_environment_ends_and_is_reset_to_its_next_episode_at_the_next_step() {
    // 20 steps an episode: the 20th truncates, the 21st resets (τ ignored), then episode 1.
    let (batch, ends) = batch_run(3, 2, 22, None);
    assert!(ends[18].iter().all(|e| *e == Ended::No), "{:?}", ends[18]);
    assert!(ends[19].iter().all(|e| *e == Ended::Truncated));
    assert!(ends[20].iter().all(|e| *e == Ended::Reset));
    assert!(ends[21].iter().all(|e| *e == Ended::No));
    let buf = batch.buffers();
    assert_eq!(buf.step, [1, 1, 1]);
    assert_eq!(buf.episode, [1, 1, 1]);
    // Episode 1 of environment 0 is seed 1100's run.
    let mut sim = Sim::new(plans(None)(0, 1).unwrap(), &[2], false).unwrap();
    sim.step(1, &[(2, tau_of(0, 21))]).unwrap();
    assert_eq!(bits(&buf.eta[..15]), bits(&sim.state().eta));
}

#[test]
fn a_diverging_environment_is_reported_and_reset_and_its_neighbours_keep_their_bits() {
    let (calm, _) = batch_run(4, 2, 6, None);
    let (wild, ends) = batch_run(4, 2, 6, Some(2));
    let at = ends
        .iter()
        .position(|e| matches!(e[2], Ended::Diverged(_)))
        .expect("environment 2 diverges");
    let Ended::Diverged(why) = &ends[at][2] else {
        unreachable!()
    };
    assert!(why.contains("diverged"), "{why}");
    assert_eq!(ends[at + 1][2], Ended::Reset);
    for step in &ends {
        for b in [0, 1, 3] {
            assert_eq!(step[b], Ended::No, "environment {b}");
        }
    }
    let (c, w) = (calm.buffers(), wild.buffers());
    for b in [0, 1, 3] {
        let r = |v: &[f64]| bits(&v[b * 15..(b + 1) * 15]);
        assert_eq!(r(&c.eta), r(&w.eta), "environment {b}");
        assert_eq!(r(&c.nu), r(&w.nu), "environment {b}");
    }
}

#[test]
fn bad_batch_inputs_are_refused_naming_them() {
    let usage = |r: Result<Batch, RunError>| match r {
        Err(e) => e.to_string(),
        Ok(_) => panic!("accepted"),
    };
    assert!(usage(Batch::new(0, plans(None), &[2], false, 1)).contains("num_envs = 0"));
    assert!(usage(Batch::new(2, plans(None), &[2], false, 0)).contains("threads = 0"));
    assert!(usage(Batch::new(2, plans(None), &[9], false, 1)).contains("external vehicle 9"));
    let mut b = Batch::new(2, plans(None), &[2], false, 2).unwrap();
    let before = b.buffers().clone();
    let e = b.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("tau has 5 values") && e.contains("= 6"), "{e}");
    let e = b
        .step(&[0.0, 0.0, 0.0, 1.0, f64::NAN, 0.0])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("tau[1, 0, 1] = NaN") && e.contains("vehicle 2"),
        "{e}"
    );
    assert!(b.buffers() == &before, "nothing done");
}

#[test]
fn an_environment_being_reset_ignores_its_tau_even_when_it_is_not_finite() {
    // A policy's answer to a diverged state is often NaN: the step that resets that
    // environment ignores its τ, so NaN there is no error; elsewhere it still is.
    let mut batch = Batch::new(4, plans(Some(2)), &[2], false, 2).unwrap();
    let tau = |nan_in: Option<usize>| -> Vec<f64> {
        (0..4)
            .flat_map(|b| {
                if Some(b) == nan_in {
                    vec![f64::NAN; 3]
                } else {
                    tau_of(b, 0).as_slice().to_vec()
                }
            })
            .collect()
    };
    while !matches!(batch.ended()[2], Ended::Diverged(_)) {
        batch.step(&tau(None)).unwrap();
    }
    let e = batch.step(&tau(Some(1))).unwrap_err().to_string();
    assert!(e.contains("tau[1, 0, 0] = NaN"), "{e}");
    batch.step(&tau(Some(2))).unwrap();
    assert_eq!(batch.ended()[2], Ended::Reset);
}
