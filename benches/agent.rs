//! One agent-step (1 ms, one RK4 substep) of the paper's agent 1, learning vs recall, on
//! lattices of 8³, 16³ (the paper's) and 24³ neurons per output; the same with the model
//! neighbour hold; and one observer derivative (`cargo bench --bench agent`).
//!
//! Floating-point work of a learning agent-step (N = P³ neurons, 3 outputs, 3N weights): three
//! stage contractions ŴᵀS (the first stage's comes from the previous weight pass), 6N flops
//! each, and one fused pass of 12 flops per weight (p·w + four stage terms, |w|, the next
//! contraction), 54N flops in all plus ≈ 8 kflop for the rest (activations, plant,
//! controller, observer); a recall step does four contractions, 24N flops. The bench prints
//! those counts so achieved GFLOP/s = flops / time.
//!
//! `memory-floor/<P>^3` is the data movement alone, for the same 3N weights: `4-reads` four
//! read passes (one FMA per weight), what any exact RK4 step needs, since its four stage
//! contractions depend on each other; `3-reads+1-rw` three read passes and one read-write
//! pass, what this simulator's learning step moves (512-bit vectors, one FMA per weight).
//! agent-step / floor says how much of a step is anything but streaming Ŵ.
//!
//! `agent-step/kind/<kind>`: the same 1 ms step of agent 1 on the paper's 16³ lattice under each
//! law of `[controller] kind` (issue 34), learning where the law learns: what a baseline costs
//! per agent-step beside the DDL law (the `mpc` law solves its QP every substep, here without
//! thrust limits, so one Cholesky solve of its 60 unknowns; `mpc-limited` with the acoustic
//! scenario's limits scaled to the paper's vehicles, 3.6e5 N, 2.5e5 N, 5.3e5 N·m, where the
//! unconstrained minimiser breaks them and Clarabel solves).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use shoal::Vec6;
use shoal::config::scenario::Scenario;
use shoal::model::agent::Agent;
use shoal::model::agent::Message;
use shoal::model::controller::Mode;
use shoal::model::leader::{LeaderTrajectory, a0_matrix};
use shoal::model::observer::NeighbourHold;
use shoal::model::observer::{Coupling, Estimate, ObserverGains, derivative};
use shoal::model::rbf::weights_from;
use shoal::model::weights::Knowledge;
use shoal::world::channel::LinksInto;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    for p in [8u32, 16, 24] {
        for hold in [NeighbourHold::Zoh, NeighbourHold::Model] {
            // One 1 ms step of one substep (§16's step).
            let mut s = Scenario::paper();
            s.dt_s = 0.001;
            s.substeps = 1;
            s.lattice.points_per_axis = p;
            s.neighbour_hold = hold;
            // Agent 1 hears the leader; warm it up for 2 s so the weights are not all zero.
            let (mut agent, links, e) = warmed_up(&s, 2000);
            let knowledge = Knowledge {
                agent: 1,
                lattice: *agent.lattice().spec(),
                window_s: [0.0, 2.0],
                samples: 1,
                weights: agent.weights().to_vec(),
            };
            let mut recall = Agent::rejoin(
                &s.agent(1).unwrap(),
                &links,
                Some(&knowledge),
                agent.current_step(),
                (agent.eta(), agent.nu()),
                agent.estimate(),
            );
            let n = (p as u64).pow(3);
            if hold == NeighbourHold::Zoh {
                println!(
                    "agent-step/{p}^3: learning ≈ {} flops, recall ≈ {} flops",
                    54 * n + 8000,
                    24 * n + 8000
                );
            }
            let name = match hold {
                NeighbourHold::Zoh => format!("agent-step/{p}^3"),
                NeighbourHold::Model => format!("agent-step/{p}^3/model-hold"),
            };
            let mut g = c.benchmark_group(name);
            g.bench_function(BenchmarkId::new("learn", n), |b| {
                b.iter(|| agent.step([&e]).unwrap())
            });
            g.bench_function(BenchmarkId::new("recall", n), |b| {
                b.iter(|| recall.step([&e]).unwrap())
            });
            g.finish();
            if hold == NeighbourHold::Zoh {
                memory_floor(c, p, agent.weights().len());
            }
        }
    }
    kinds(c);
    let s = Scenario::paper();
    let gains = ObserverGains {
        beta1: s.observer.beta1,
        beta2: s.observer.beta2,
    };
    let a0 = a0_matrix(&s.leader.a0);
    let own = Estimate {
        chi: Vec6::repeat(0.5),
        a: a0 * 0.9,
    };
    let leader = Estimate {
        chi: Vec6::from(s.leader.chi0),
        a: a0,
    };
    let coupling = Coupling::zoh([(1.0, &leader), (1.0, &own)]);
    c.bench_function("observer/derivative", |b| {
        b.iter(|| black_box(derivative(&gains, black_box(&own), black_box(&coupling))))
    });
}

/// Agent 1 of `s` (learning, hearing the leader only) after `steps` steps, its links and the
/// leader's message at the step it is at.
fn warmed_up(s: &Scenario, steps: usize) -> (Agent, LinksInto, Message) {
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    let links = LinksInto::ideal(1, &[(0, 1.0)], s.dt_s);
    let mut agent = Agent::new(&s.agent(1).unwrap(), &links, Mode::Learn, None);
    let estimate = |l: &LeaderTrajectory| {
        Message::of_leader(Estimate {
            chi: *l.state(),
            a: a0,
        })
    };
    for _ in 0..steps {
        agent.step([&estimate(&leader)]).unwrap();
        leader.advance();
    }
    let e = estimate(&leader);
    (agent, links, e)
}

/// One agent-step under each kind of law (module docs).
fn kinds(c: &mut Criterion) {
    use shoal::model::controller::Kind;
    let mut g = c.benchmark_group("agent-step/kind");
    for (name, kind, limited) in [
        ("ddl", Kind::Ddl, false),
        ("pid", Kind::Pid, false),
        ("smc", Kind::Smc, false),
        ("adaptive", Kind::Adaptive, false),
        ("mpc", Kind::Mpc, false),
        ("mpc-limited", Kind::Mpc, true),
    ] {
        let mut s = Scenario::paper();
        s.dt_s = 0.001;
        s.substeps = 1;
        s.controller.kind = kind;
        if limited {
            s.vehicles[0].tau_limit = Some([3.6e5, 2.5e5, 5.3e5]);
        }
        // Warmed up for 0.2 s: the start's transient, where the limits bind.
        let (mut agent, _, e) = warmed_up(&s, 200);
        g.bench_function(name, |b| b.iter(|| agent.step([&e]).unwrap()));
    }
    g.finish();
}

/// The streaming passes of one agent-step with nothing else (see the module docs), over
/// `len` weights, in 512-bit vectors (as the simulator's kernels on this machine kind).
#[cfg(target_arch = "x86_64")]
fn memory_floor(c: &mut Criterion, p: u32, len: usize) {
    use std::arch::x86_64::*;
    // Eight independent accumulators, so the FMA latency never binds.
    #[target_feature(enable = "avx512f")]
    fn read(w: &[f64], f: __m512d) -> f64 {
        let mut acc = [_mm512_setzero_pd(); 8];
        for chunk in w.chunks_exact(64) {
            for (t, a) in acc.iter_mut().enumerate() {
                // SAFETY: 8t + 7 < 64 = chunk.len().
                *a = _mm512_fmadd_pd(unsafe { _mm512_loadu_pd(chunk.as_ptr().add(8 * t)) }, f, *a);
            }
        }
        acc.iter().map(|&a| _mm512_reduce_add_pd(a)).sum()
    }
    #[target_feature(enable = "avx512f")]
    fn read_write(w: &mut [f64], f: __m512d) {
        let p = _mm512_set1_pd(0.999_999_999);
        for x8 in w.chunks_exact_mut(8) {
            // SAFETY: x8 holds 8 values.
            unsafe {
                let x = _mm512_loadu_pd(x8.as_ptr());
                _mm512_storeu_pd(x8.as_mut_ptr(), _mm512_fmadd_pd(x, p, f));
            }
        }
    }
    if !is_x86_feature_detected!("avx512f") {
        println!("memory-floor/{p}^3: not measured, this CPU lacks AVX-512F");
        return;
    }
    assert!(len.is_multiple_of(64), "3·P³ weights in whole chunks");
    // Cache-line aligned, as the simulator's weights.
    let mut w = weights_from(
        &(0..len)
            .map(|i| libm::sin(i as f64 * 0.37))
            .collect::<Vec<_>>(),
    );
    // SAFETY (all calls below): AVX-512F was detected above.
    let f = unsafe { _mm512_set1_pd(1e-9) };
    let n = (p as u64).pow(3);
    let mut g = c.benchmark_group(format!("memory-floor/{p}^3"));
    g.bench_function(BenchmarkId::new("4-reads", n), |b| {
        b.iter(|| {
            (0..4)
                .map(|_| unsafe { read(black_box(&w), f) })
                .sum::<f64>()
        })
    });
    g.bench_function(BenchmarkId::new("3-reads+1-rw", n), |b| {
        b.iter(|| {
            let s: f64 = (0..3).map(|_| unsafe { read(black_box(&w), f) }).sum();
            unsafe { read_write(black_box(&mut w), f) };
            s
        })
    });
    g.finish();
}

#[cfg(not(target_arch = "x86_64"))]
fn memory_floor(_: &mut Criterion, p: u32, _: usize) {
    println!("memory-floor/{p}^3: not measured off x86-64");
}

criterion_group!(benches, bench);
criterion_main!(benches);
