//! One agent-step (1 ms, one RK4 substep) of the paper's agent 1, learning vs recall
//! (`cargo bench --bench agent`).

use criterion::{Criterion, criterion_group, criterion_main};
use shoal::Vec6;
use shoal::agent::Agent;
use shoal::controller::Mode;
use shoal::leader::{LeaderTrajectory, a0_matrix};
use shoal::observer::Estimate;
use shoal::scenario::Scenario;
use shoal::weights::Knowledge;

fn bench(c: &mut Criterion) {
    let s = Scenario::paper();
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    // Agent 1 hears the leader; warm it up for 2 s so the weights are not all zero.
    let mut agent = Agent::new(&s, 1, Mode::Learn, None);
    let estimate = |l: &LeaderTrajectory| Estimate {
        chi: *l.state(),
        a: a0,
    };
    for _ in 0..2000 {
        agent.step([(1.0, &estimate(&leader))]).unwrap();
        leader.advance();
    }
    let knowledge = Knowledge {
        agent: 1,
        lattice: *agent.lattice().spec(),
        window_s: [0.0, 2.0],
        samples: 1,
        weights: agent.weights().to_vec(),
    };
    let mut recall = Agent::new(&s, 1, Mode::Recall, Some(&knowledge));
    let e = estimate(&leader);
    let mut g = c.benchmark_group("agent-step/16^3");
    g.bench_function("learn", |b| b.iter(|| agent.step([(1.0, &e)]).unwrap()));
    g.bench_function("recall", |b| b.iter(|| recall.step([(1.0, &e)]).unwrap()));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
