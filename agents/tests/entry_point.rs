//! The library's entry point (`shoal::run::Run`) on both backends of one machine, through
//! the API alone: the same plan gives the same `final_state_sha256`, the same in-memory
//! telemetry to the bit and the same W̄, with nothing written, and nothing left behind.
//! (The multi-host backend through the same API: tests/features/tests/hosts.rs.)

use shoal::config::scenario::Scenario;
use shoal::output::Outputs;
use shoal::run::{Backend, Outcome, Run};
use shoal_test_support::{Iox, learn_plan};

fn run(p: &shoal::config::plan::Plan, backend: Backend) -> Outcome {
    Run::new(p.clone(), backend, Outputs::memory())
        .unwrap()
        .execute(&mut |_| {})
        .unwrap()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn the_entry_point_gives_the_same_bits_on_every_backend_and_writes_nothing() {
    let cwd_before: Vec<_> = std::fs::read_dir(".")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    let mut s = Scenario::paper();
    s.duration_s = 1.0;
    // A lossy, delayed channel and a planned-free run: everything the loop feeds the sinks.
    s.channel.link.delay_s = Some(0.04);
    s.channel.link.loss = Some(0.2);
    let p = learn_plan(s, "ring");
    let inproc = run(&p, Backend::InProcess);
    let iox = Iox::new("entry");
    let multi = run(&p, Backend::MultiProcess(iox.mp()));
    assert_eq!(
        multi.summary.final_state_sha256,
        inproc.summary.final_state_sha256
    );
    assert_eq!(multi.summary.agents, inproc.summary.agents);
    let (a, b) = (inproc.memory.unwrap(), multi.memory.unwrap());
    assert_eq!(a.telemetry.columns, b.telemetry.columns);
    assert_eq!(a.telemetry.steps, b.telemetry.steps);
    assert_eq!(bits(&a.telemetry.values), bits(&b.telemetry.values));
    assert_eq!(bits(&a.wbar), bits(&b.wbar));
    // 1 s of 20 ms telemetry rows (t_0 … t_49), five agents, learned W̄ of 3·16³ weights
    // each.
    assert_eq!(a.telemetry.rows(), 50);
    assert_eq!(a.telemetry.agents, 5);
    assert_eq!((a.neurons, a.wbar.len()), (4096, 5 * 3 * 4096));
    assert!(a.wbar.iter().any(|w| *w != 0.0), "W-bar was learned");
    assert!(inproc.files.is_empty() && multi.files.is_empty());
    let cwd_after: Vec<_> = std::fs::read_dir(".")
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    assert_eq!(
        cwd_before, cwd_after,
        "a run to memory wrote into the directory"
    );
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}
