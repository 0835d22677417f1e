//! One in-process lockstep step of the paper's five agents on the ring, learning, without
//! outputs (`cargo bench --bench lockstep`): the simulation cost per 1 ms of simulated time.

use criterion::{Criterion, criterion_group, criterion_main};
use shoal::config::plan::Plan;
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::controller::Mode;
use shoal::run::in_process::Lockstep;
use shoal::world::topology::Topology;

fn bench(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let topo = Topology::load(&root.join("topologies/ring.toml")).unwrap();
    // One 1 ms step of one substep (§16's step), outputs every 10 ms.
    let mut s = Scenario::paper();
    s.dt_s = 0.001;
    s.substeps = 1;
    s.output.telemetry_interval_s = 0.01;
    s.metrics.approx_sample_interval_s = 0.01;
    let plan = Plan::new(s, PAPER_SOURCE, topo, "ring", Mode::Learn, None).unwrap();
    let mut ls = Lockstep::new(&plan);
    for _ in 0..2000 {
        ls.step(|_, _| {}).unwrap();
    }
    c.bench_function("lockstep/paper-ring-5/learn", |b| {
        b.iter(|| ls.step(|_, _| {}).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
