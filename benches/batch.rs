//! One step of a batch of B fleets (issue 36, `shoal::run::batch`): the acoustic scenario's
//! five vehicles (dt 0.1 s, ten RK4 substeps, 8³ neurons), vehicle 2 driven by the caller,
//! the others learning with the paper's law, for B ∈ {1, 16, 64, 256} on one and two threads
//! (`cargo bench -p shoal-benches --bench batch`). Agent-steps per second = 5 B / time; the
//! two-thread figure against the one-thread one is the batch's scaling on this machine.

use std::sync::Arc;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use shoal::config::scenario::Scenario;
use shoal::run::batch::{Batch, PlanFor};
use shoal_test_support::{learn_plan, root};

fn plans() -> PlanFor {
    let mut s = Scenario::load(&root().join("scenarios/acoustic.toml")).expect("shipped");
    // Long enough that no environment ends within a bench.
    s.duration_s = 1e6;
    Arc::new(move |b, e| {
        let mut s = s.clone();
        s.seed = b as u64 + 1_000_000 * e;
        Ok(learn_plan(s, "ring"))
    })
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("batch-step");
    g.sample_size(20);
    for b in [1usize, 16, 64, 256] {
        for threads in [1usize, 2] {
            let mut batch = Batch::new(b, plans(), &[2], false, threads).expect("a batch");
            let tau = vec![1.0; b * 3];
            g.throughput(Throughput::Elements(5 * b as u64));
            g.bench_function(
                BenchmarkId::new(format!("B={b}"), format!("{threads}-threads")),
                |x| x.iter(|| batch.step(&tau).expect("a step")),
            );
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
