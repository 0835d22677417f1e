//! The baselines of layer 2 (`[controller] kind`, issue 34) on the paper's scenario: each
//! tracks its layer-1 reference, gives the same bits in-process and with one process per
//! agent (a restart included, which under a baseline needs no W̄), and behaves as its module
//! documents with zero gains; the default `ddl` keeps its bits.

use shoal::config::faults::Faults;
use shoal::config::scenario::Scenario;
use shoal::model::controller::pid::PidGains;
use shoal::model::controller::{Kind, Mode};
use shoal_test_support::{Iox, learn_plan, plan_on, run_in_process, run_multi_process};

/// The paper's scenario for `duration_s` under `kind`.
fn paper(kind: Kind, duration_s: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.duration_s = duration_s;
    s.controller.kind = kind;
    s
}

/// The documented bound on each baseline's tracking RMS over the metrics window (the last
/// 20 %) of a 60 s paper run with its default gains (docs/controllers.md); the DDL law's is
/// under 0.01 m.
const TRACKING_BOUND_M: [(Kind, f64); 2] = [(Kind::Pid, 1.5), (Kind::Smc, 1.5)];

#[test]
fn each_baseline_tracks_the_paper_reference_after_settling() {
    let dir = tempfile::tempdir().unwrap();
    for (kind, bound) in TRACKING_BOUND_M {
        let out = dir.path().join(kind.as_str());
        let s = run_in_process(&learn_plan(paper(kind, 60.0), "ring"), &out).unwrap();
        assert_eq!(s.metrics_window_s, [48.0, 60.0]);
        for a in &s.agents {
            assert!(
                a.tracking_rms_m < bound,
                "{kind}: agent {}: {} m",
                a.id,
                a.tracking_rms_m
            );
        }
        // It tracks: it does not just start near the reference (30–60 m off at t = 0).
        assert!(s.agents.iter().all(|a| a.tracking_max_m < 10.0), "{kind}");
        // No network, nothing learned: no weights written.
        assert!(!out.join("weights").join("agent-1.wbar").exists(), "{kind}");
    }
}

#[test]
fn a_pid_with_zero_gains_drifts_away() {
    let mut s = paper(Kind::Pid, 20.0);
    s.controller.pid = Some(PidGains {
        kp: [0.0; 3],
        ki: [0.0; 3],
        kd: [0.0; 3],
        ..PidGains::default()
    });
    let dir = tempfile::tempdir().unwrap();
    let drift = run_in_process(&learn_plan(s, "ring"), &dir.path().join("zero")).unwrap();
    let tuned = run_in_process(
        &learn_plan(paper(Kind::Pid, 20.0), "ring"),
        &dir.path().join("pid"),
    )
    .unwrap();
    for (z, t) in drift.agents.iter().zip(&tuned.agents) {
        // τ = 0: the vehicle coasts and damps out while the reference circles at 80 m/s.
        assert!(
            z.tracking_rms_m > 20.0,
            "agent {}: {} m",
            z.id,
            z.tracking_rms_m
        );
        assert!(t.tracking_rms_m < z.tracking_rms_m / 10.0, "agent {}", t.id);
    }
}

#[test]
fn each_baseline_gives_the_same_bits_in_process_and_multi_process_with_a_restart() {
    for kind in [Kind::Pid, Kind::Smc] {
        let faults = Faults {
            kills: vec!["3@0.5".parse().unwrap()],
            ..Faults::default()
        };
        // Under a baseline a restart needs no W̄: the law starts again from its initial state.
        let plan = plan_on(paper(kind, 1.0), "ring", Mode::Learn, None)
            .with_faults(faults)
            .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let inproc = run_in_process(&plan, &dir.path().join("in")).unwrap();
        let iox = Iox::new(kind.as_str());
        let multi = run_multi_process(&plan, &dir.path().join("multi"), &iox.mp()).unwrap();
        assert_eq!(
            multi.final_state_sha256, inproc.final_state_sha256,
            "{kind}"
        );
        assert_eq!(multi.agents, inproc.agents, "{kind}: metrics");
        assert_eq!(inproc.agents[2].restarts, 1, "{kind}: agent 3 restarted");
        let a = std::fs::read(dir.path().join("in/telemetry.csv")).unwrap();
        let b = std::fs::read(dir.path().join("multi/telemetry.csv")).unwrap();
        assert!(a == b, "{kind}: telemetry.csv differs");
        assert_eq!(iox.leftovers(), Vec::<String>::new(), "{kind}: left behind");
        // A different law, different bits.
        let ddl = run_in_process(
            &learn_plan(paper(Kind::Ddl, 1.0), "ring"),
            &dir.path().join("ddl"),
        )
        .unwrap();
        assert_ne!(ddl.final_state_sha256, inproc.final_state_sha256, "{kind}");
    }
}

#[test]
fn a_baseline_has_no_recall_and_the_ddl_law_still_needs_its_weights_to_restart() {
    let s = paper(Kind::Pid, 1.0);
    let (t, src) = shoal_test_support::topology("ring");
    let e = shoal::config::plan::Plan::new(
        s,
        "paper",
        t.clone(),
        &src,
        Mode::Recall,
        Some(std::path::Path::new("/nonexistent")),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("controller.kind = \"pid\" learns nothing to recall"),
        "{e}"
    );
    let kill = Faults {
        kills: vec!["3@0.5".parse().unwrap()],
        ..Faults::default()
    };
    let e = plan_on(paper(Kind::Ddl, 1.0), "ring", Mode::Learn, None)
        .with_faults(kill)
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs --weights"), "{e}");
}
