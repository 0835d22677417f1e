//! The batch's scaling on this machine, side by side (issue 36): for B ∈ {16, 64, 256} a
//! batch on one thread and one on two (the acoustic scenario's five vehicles, vehicle 2
//! driven, as `benches/batch.rs`), their steps timed in alternating pairs so that the
//! machine's drift falls on both; prints each one's median step and the median, min and max
//! of the pairs' ratios (`cargo bench -p shoal-benches --bench batch_scaling`).

use std::sync::Arc;
use std::time::Instant;

use shoal::config::scenario::Scenario;
use shoal::run::batch::{Batch, PlanFor};
use shoal_test_support::{learn_plan, root};

fn plans() -> PlanFor {
    let mut s = Scenario::load(&root().join("scenarios/acoustic.toml")).expect("shipped");
    s.duration_s = 1e6;
    Arc::new(move |b, e| {
        let mut s = s.clone();
        s.seed = b as u64 + 1_000_000 * e;
        Ok(learn_plan(s, "ring"))
    })
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    const PAIRS: usize = 31;
    for b in [16usize, 64, 256] {
        let tau = vec![1.0; b * 3];
        let mut one = Batch::new(b, plans(), &[2], false, 1).expect("a batch");
        let mut two = Batch::new(b, plans(), &[2], false, 2).expect("a batch");
        for _ in 0..5 {
            one.step(&tau).expect("a step");
            two.step(&tau).expect("a step");
        }
        let (mut t1, mut t2, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..PAIRS {
            let s = Instant::now();
            one.step(&tau).expect("a step");
            let a = s.elapsed().as_secs_f64();
            let s = Instant::now();
            two.step(&tau).expect("a step");
            let c = s.elapsed().as_secs_f64();
            t1.push(a);
            t2.push(c);
            ratio.push(a / c);
        }
        let (m1, m2) = (median(&mut t1), median(&mut t2));
        let r = median(&mut ratio);
        println!(
            "B={b:4}: 1 thread {:8.3} ms, 2 threads {:8.3} ms, 1/2 threads median {r:.2} (min {:.2}, max {:.2}) over {PAIRS} pairs; {:.0} agent-steps/s on 2",
            m1 * 1e3,
            m2 * 1e3,
            ratio[0],
            ratio[PAIRS - 1],
            5.0 * b as f64 / m2
        );
    }
}
