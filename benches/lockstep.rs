//! One in-process lockstep step of the paper's five agents on the ring, learning, without
//! outputs (`cargo bench --bench lockstep`): the simulation cost per 1 ms of simulated time.

use criterion::{Criterion, criterion_group, criterion_main};
use shoal::controller::Mode;
use shoal::lockstep::Lockstep;
use shoal::runner::Plan;
use shoal::scenario::{PAPER_SOURCE, Scenario};
use shoal::topology::Topology;

fn bench(c: &mut Criterion) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let topo = Topology::load(&root.join("topologies/ring.toml")).unwrap();
    let plan = Plan::new(
        Scenario::paper(),
        PAPER_SOURCE,
        topo,
        "ring",
        Mode::Learn,
        None,
    )
    .unwrap();
    let mut ls = Lockstep::new(&plan);
    for _ in 0..2000 {
        ls.step(|_, _, _, _| Ok(())).unwrap();
    }
    c.bench_function("lockstep/paper-ring-5/learn", |b| {
        b.iter(|| ls.step(|_, _, _, _| Ok(())).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
