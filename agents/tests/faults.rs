//! Fault injection with real `agent` processes and real signals: planned kills, kill -9
//! from outside, many restarts, the restart budget, and weights that go bad. Each test has
//! its own iceoryx2 prefix and root, checked empty afterwards.

use std::path::Path;
use std::time::{Duration, Instant};

use shoal::config::faults::{Faults, Reason, RejoinObserver};
use shoal::config::plan::Plan;
use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::output::metrics::Summary;
use shoal::run::error::BackendError;
use shoal::run::error::RunError;
use shoal_test_support::chaos::{self, agent_pid};
use shoal_test_support::{
    Iox, learn_weights, paper_ring_plan, plan_on, run_in_process, run_multi_process,
    telemetry_steps,
};

/// A recall plan on the ring of `duration_s` with these kills.
fn recall(
    duration_s: f64,
    weights: &Path,
    kills: &[String],
    rejoin_observer: RejoinObserver,
) -> Plan {
    faulty(Mode::Recall, duration_s, weights, kills, rejoin_observer)
}

/// A plan on the ring in `mode` with `weights` (what restarted agents reload) and kills.
fn faulty(
    mode: Mode,
    duration_s: f64,
    weights: &Path,
    kills: &[String],
    rejoin_observer: RejoinObserver,
) -> Plan {
    paper_ring_plan(mode, duration_s, Some(weights))
        .with_faults(Faults {
            kills: kills.iter().map(|k| k.parse().unwrap()).collect(),
            rejoin_observer,
            ..Faults::default()
        })
        .unwrap()
}

/// Rows of `telemetry.csv` per agent (index i − 1).
fn rows_per_agent(out: &Path) -> Vec<usize> {
    let text = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    let mut n = vec![0; 5];
    for line in text.lines().skip(1) {
        let agent: usize = line.split(',').nth(1).unwrap().parse().unwrap();
        n[agent - 1] += 1;
    }
    n
}

/// Waits until the run in `out` is well into its steps (its telemetry has been flushed once).
fn wait_for_steps(out: &Path) {
    let t0 = Instant::now();
    while std::fs::metadata(out.join("telemetry.csv")).map_or(0, |m| m.len()) < 70_000 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the run never got going"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits for agent `id` to run with a pid other than `not`, then SIGKILLs it.
fn kill_9(run_id: &str, id: u32, not: Option<u32>) -> u32 {
    let t0 = Instant::now();
    loop {
        if let Some(pid) = agent_pid(run_id, id).filter(|p| Some(*p) != not) {
            assert!(
                chaos::kill_9(pid),
                "agent {id} (pid {pid}) went before it was killed"
            );
            return pid;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "agent {id} never ran"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn planned_kills_give_the_same_bits_every_time_and_in_process() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let kills: Vec<String> = ["3@0.3", "5@0.55", "1@0.55"].map(String::from).to_vec();
    let p = recall(1.0, &w, &kills, RejoinObserver::Neighbours);
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let iox = Iox::new("planned");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let a = run_multi_process(&p, &dir.path().join("a"), &mp).unwrap();
    let b = run_multi_process(&p, &dir.path().join("b"), &mp).unwrap();
    assert_eq!(a.final_state_sha256, b.final_state_sha256, "twice");
    assert_eq!(
        a.final_state_sha256, inproc.final_state_sha256,
        "in-process"
    );
    assert_eq!(a.agents, inproc.agents, "the same metrics");
    let ta = std::fs::read(dir.path().join("a/telemetry.csv")).unwrap();
    let ti = std::fs::read(dir.path().join("in/telemetry.csv")).unwrap();
    assert!(ta == ti, "telemetry.csv differs");
    // The restarts: where, why, and what they did.
    let got: Vec<(u32, u64, Reason, u32)> = a
        .restarts
        .iter()
        .map(|r| (r.agent, r.step, r.reason, r.attempts))
        .collect();
    assert_eq!(
        got,
        vec![
            (3, 15, Reason::Scheduled, 1),
            (1, 28, Reason::Scheduled, 1),
            (5, 28, Reason::Scheduled, 1)
        ]
    );
    for r in &a.restarts {
        assert!(r.downtime_wall_ms > 0.0, "{r:?}");
        assert_eq!(r.effects.len(), 5);
        assert!(r.t_s == r.step as f64 * 0.02);
    }
    let restarts: Vec<u32> = a.agents.iter().map(|x| x.restarts).collect();
    assert_eq!(restarts, vec![1, 0, 1, 0, 1]);
    assert!(a.agents[2].peak_error_after_rejoin_m.unwrap() > 0.0);
    assert!(a.agents[1].peak_error_after_rejoin_m.is_none());
    // One telemetry row per 20 ms step.
    assert_eq!(rows_per_agent(&dir.path().join("a")), vec![50; 5]);
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn planned_kills_on_a_lossy_delayed_channel_give_the_same_bits_as_in_process() {
    // A restarted agent starts with empty inboxes and rejoins with what its fresh links
    // deliver at once (B13): both backends must agree on it, and on every link count.
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    for (delay, tag) in [(0.0, "lossy"), (0.06, "delayed")] {
        let mut s = Scenario::paper();
        s.duration_s = 1.0;
        s.seed = 5;
        s.channel.link.loss = Some(0.3);
        s.channel.link.delay_s = Some(delay);
        s.environment.nu_noise_std = [0.01, 0.01, 0.001];
        let p = plan_on(s, "ring", Mode::Recall, Some(&w))
            .with_faults(Faults {
                kills: ["2@0.3", "3@0.3", "5@0.62"]
                    .iter()
                    .map(|k| k.parse().unwrap())
                    .collect(),
                rejoin_observer: RejoinObserver::Neighbours,
                ..Faults::default()
            })
            .unwrap();
        let inproc = run_in_process(&p, &dir.path().join(format!("in-{tag}"))).unwrap();
        let iox = Iox::new(tag);
        let mut mp = iox.mp();
        mp.weights_dir = Some(w.clone());
        let multi = run_multi_process(&p, &dir.path().join(format!("mp-{tag}")), &mp).unwrap();
        assert_eq!(multi.final_state_sha256, inproc.final_state_sha256, "{tag}");
        assert_eq!(multi.agents, inproc.agents, "{tag}");
        assert_eq!(multi.links, inproc.links, "{tag}");
        assert_eq!(multi.restarts.len(), 3, "{tag}");
        for f in ["telemetry.csv", "links.csv"] {
            let a = std::fs::read(dir.path().join(format!("in-{tag}/{f}"))).unwrap();
            let b = std::fs::read(dir.path().join(format!("mp-{tag}/{f}"))).unwrap();
            assert!(a == b, "{tag}: {f} differs");
        }
        assert_eq!(iox.leftovers(), Vec::<String>::new());
    }
}

#[test]
fn twenty_kills_in_one_run_are_all_survived_and_no_step_is_lost() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let kills: Vec<String> = (0..20)
        .map(|i| format!("{}@{}", i % 5 + 1, 0.05 + 0.09 * i as f64))
        .collect();
    let p = recall(2.0, &w, &kills, RejoinObserver::Zero);
    let iox = Iox::new("twenty");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let multi = run_multi_process(&p, &dir.path().join("multi"), &mp).unwrap();
    assert_eq!(multi.restarts.len(), 20);
    assert!(multi.restarts.iter().all(|r| r.attempts == 1));
    assert_eq!(
        multi.agents.iter().map(|a| a.restarts).collect::<Vec<_>>(),
        vec![4; 5]
    );
    // Every step of every agent is in the telemetry (one row per 20 ms step).
    assert_eq!(rows_per_agent(&dir.path().join("multi")), vec![100; 5]);
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn an_agent_killed_from_outside_is_restarted_and_the_run_completes() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let p = recall(10.0, &w, &[], RejoinObserver::Neighbours);
    let iox = Iox::new("kill9");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let run_id = mp.ipc.run_id.clone();
    let out = dir.path().join("multi");
    let summary: Summary = std::thread::scope(|sc| {
        let run = sc.spawn(|| run_multi_process(&p, &out, &mp));
        wait_for_steps(&out);
        kill_9(&run_id, 2, None);
        run.join().unwrap()
    })
    .unwrap();
    assert_eq!(summary.restarts.len(), 1, "{:?}", summary.restarts);
    let r = &summary.restarts[0];
    assert_eq!((r.agent, r.reason), (2, Reason::Crashed));
    assert!(r.step < 500 && r.downtime_wall_ms > 0.0, "{r:?}");
    assert_eq!(summary.agents[1].restarts, 1);
    assert_eq!(rows_per_agent(&out), vec![500; 5]);
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn a_restarted_agent_that_dies_again_is_started_again() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let p = recall(10.0, &w, &[], RejoinObserver::Neighbours);
    let iox = Iox::new("again");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let run_id = mp.ipc.run_id.clone();
    let out = dir.path().join("multi");
    let summary = std::thread::scope(|sc| {
        let run = sc.spawn(|| run_multi_process(&p, &out, &mp));
        wait_for_steps(&out);
        let first = kill_9(&run_id, 4, None);
        // Its replacement, as soon as it shows up (while it starts, or just after).
        kill_9(&run_id, 4, Some(first));
        run.join().unwrap()
    })
    .unwrap();
    let spawned: u32 = summary
        .restarts
        .iter()
        .filter(|r| r.agent == 4)
        .map(|r| r.attempts)
        .sum();
    assert_eq!(spawned, 2, "{:?}", summary.restarts);
    assert!(summary.restarts.iter().all(|r| r.reason == Reason::Crashed));
    assert_eq!(rows_per_agent(&out), vec![500; 5]);
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn crashes_beyond_the_budget_stop_the_run_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let mut p = recall(60.0, &w, &[], RejoinObserver::Neighbours);
    p.faults.max_restarts = 1;
    let iox = Iox::new("budget");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let run_id = mp.ipc.run_id.clone();
    let out = dir.path().join("multi");
    let err = std::thread::scope(|sc| {
        let run = sc.spawn(|| run_multi_process(&p, &out, &mp));
        wait_for_steps(&out);
        let first = kill_9(&run_id, 2, None);
        kill_9(&run_id, 2, Some(first));
        run.join().unwrap()
    })
    .unwrap_err();
    assert_eq!(err.exit_code(), 4, "{err}");
    assert!(
        matches!(
            err,
            RunError::Backend(BackendError::RestartBudget {
                agent: 2,
                max: 1,
                ..
            })
        ),
        "{err}"
    );
    let msg = err.to_string();
    assert!(msg.contains("--max-restarts 1"), "{msg}");
    // The telemetry so far is flushed whole; nothing else is written.
    let t = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    assert!(t.lines().count() > 1 && t.ends_with('\n'));
    assert!(!out.join("summary.json").exists());
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn a_learning_run_with_a_kill_saves_the_weights_of_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let p = faulty(
        Mode::Learn,
        1.0,
        &w,
        &["3@0.5".into()],
        RejoinObserver::Neighbours,
    );
    let iox = Iox::new("learnkill");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let multi = run_multi_process(&p, &dir.path().join("multi"), &mp).unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    for out in ["multi", "in"] {
        let wdir = dir.path().join(out).join("weights");
        let mut names: Vec<String> = std::fs::read_dir(&wdir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        // Agent 3's learning died with its process; it ran on the reloaded W̄ after.
        assert_eq!(
            names,
            [
                "agent-1.wbar",
                "agent-2.wbar",
                "agent-4.wbar",
                "agent-5.wbar"
            ],
            "{out}"
        );
        assert!(!dir.path().join(out).join("weights.partial").exists());
    }
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn a_weights_file_that_goes_bad_before_a_restart_stops_the_run_naming_the_agent() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    // Learning: agent 3 reads its W̄ only when it restarts.
    let p = faulty(
        Mode::Learn,
        1.0,
        &w,
        &["3@0.2".into()],
        RejoinObserver::Neighbours,
    );
    // The plan checked the file; it is truncated before the restart reads it again.
    let f = w.join("agent-3.wbar");
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let iox = Iox::new("badw");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let out = dir.path().join("multi");
    let err = run_multi_process(&p, &out, &mp).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("agent 3, step 10") && msg.contains("status 2"),
        "{msg}"
    );
    assert!(!out.join("summary.json").exists());
    assert!(!out.join("weights").exists() && !out.join("weights.partial").exists());
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn thirty_kills_at_random_moments_are_all_survived_and_take_no_bystander_down() {
    // Recall at consensus (the ring's observers agree to ~1e-8 by 30 s) with the
    // neighbours' rejoin: a restart there is invisible in the tracking metrics.
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path(), 1.0);
    let mut p = recall(60.0, &w, &[], RejoinObserver::Neighbours);
    p.faults.max_restarts = 10_000;
    let reference = run_in_process(&p, &dir.path().join("ref")).unwrap();
    let iox = Iox::new("storm");
    let mut mp = iox.mp();
    mp.weights_dir = Some(w.clone());
    let out = dir.path().join("multi");
    let dt = p.scenario.dt_s;
    let (summary, kills) =
        chaos::run_with_storm(&p, &out, &mp, (0x5eed_0030, 30, (2, 40)), (30.0, 58.0));
    let summary = summary.unwrap();
    assert!(
        kills.len() >= 30,
        "only {} kills before the run passed 58 s",
        kills.len()
    );
    // Every kill is a crash restart (or another attempt of one): no agent went down that
    // was not killed.
    assert!(summary.restarts.iter().all(|r| r.reason == Reason::Crashed));
    for id in 1..=5u32 {
        let (killed, attempts) = chaos::kills_and_attempts(&kills, &summary, id);
        assert_eq!(attempts, killed, "agent {id}: {:?}", summary.restarts);
    }
    // Every step of every agent is in the telemetry once.
    let steps = p.scenario.steps();
    for (idx, s) in telemetry_steps(&out, dt, 5).iter().enumerate() {
        let want: Vec<u64> = (0..steps).collect();
        assert!(
            *s == want,
            "agent {}: telemetry steps lost or duplicated",
            idx + 1
        );
    }
    for (a, b) in summary.agents.iter().zip(&reference.agents) {
        assert!(
            (a.tracking_rms_m - b.tracking_rms_m).abs() <= 1e-9
                && (a.tracking_max_m - b.tracking_max_m).abs() <= 1e-9,
            "agent {}: tracking rms {} / max {} against the fault-free {} / {}; restarts {:?}",
            a.id,
            a.tracking_rms_m,
            a.tracking_max_m,
            b.tracking_rms_m,
            b.tracking_max_m,
            summary
                .restarts
                .iter()
                .map(|r| (r.agent, r.step, r.attempts))
                .collect::<Vec<_>>()
        );
    }
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}

#[test]
fn an_event_left_by_a_process_killed_while_it_created_its_listener_is_removed_by_the_run() {
    // A listener's event exists before its node or service records it: a process killed
    // in between (the storm above hits that once in a few hundred kills) leaves
    // `<prefix>w<hash>_<id>.event_mgmt` in /dev/shm, which no stale-resource cleanup finds.
    // Made here as iceoryx2 makes it, then abandoned as a SIGKILL abandons it.
    use iceoryx2::prelude::{FileName, SemanticString};
    use iceoryx2_cal::event::{Event, ListenerBuilder, SemaphoreShmCountingBitSet as Sem};
    use iceoryx2_cal::named_concept::{
        NamedConceptBuilder, NamedConceptConfiguration, NamedConceptMgmt,
    };
    let iox = Iox::new("orphan");
    let wake = iox.opts.wake_config().unwrap();
    let cfg = <Sem as NamedConceptMgmt>::Configuration::default()
        .prefix(&wake.global.prefix)
        .suffix(&wake.global.service.event_connection_suffix)
        .path_hint(wake.global.root_path());
    let name = FileName::new(b"0123456789abcdef0123456789abcdef01234567_7").unwrap();
    let listener = <Sem as Event<_>>::ListenerBuilder::new(&name)
        .config(&cfg)
        .create()
        .unwrap();
    std::mem::forget(listener);
    assert!(
        iox.leftovers().iter().any(|n| n.ends_with(".event_mgmt")),
        "the abandoned event is in /dev/shm: {:?}",
        iox.leftovers()
    );
    let dir = tempfile::tempdir().unwrap();
    let p = paper_ring_plan(Mode::Learn, 0.2, None);
    run_multi_process(&p, &dir.path().join("out"), &iox.mp()).unwrap();
    assert_eq!(iox.leftovers(), Vec::<String>::new());
}
