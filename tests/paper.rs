//! The paper's experiments in-process: learning (Theorems 2–4), recall with W̄ (Theorem 5),
//! the unguarded scenario (model-decisions §13, §15) and determinism (§17).

use std::path::Path;

use shoal::config::scenario::Scenario;
use shoal::model::agent::AgentError;
use shoal::model::controller::Mode;
use shoal::model::weights::Knowledge;
use shoal::output::metrics::Summary;
use shoal::run::error::RunError;
use shoal_test_support::{plan_on, root, run_in_process, zoh_1ms};

/// RMS of `tracking_error_m` per agent over t in [a, b], from telemetry.csv.
fn telemetry_rms(out: &Path, a: f64, b: f64) -> Vec<f64> {
    let text = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let (ct, ca, ce) = (col("t_s"), col("agent"), col("tracking_error_m"));
    let mut acc = [(0.0f64, 0usize); 5];
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let t: f64 = f[ct].parse().unwrap();
        if t >= a && t <= b {
            let i: usize = f[ca].parse().unwrap();
            let e: f64 = f[ce].parse().unwrap();
            acc[i - 1].0 += e * e;
            acc[i - 1].1 += 1;
        }
    }
    acc.iter().map(|(s, n)| (s / *n as f64).sqrt()).collect()
}

fn learn(duration_s: f64, out: &Path) -> Summary {
    let mut s = Scenario::paper();
    s.duration_s = duration_s;
    run_in_process(&plan_on(s, "ring", Mode::Learn, None), out).unwrap()
}

#[test]
fn learning_then_recall_on_the_ring() {
    let dir = tempfile::tempdir().unwrap();
    let learn_dir = dir.path().join("learn");
    let learned = learn(120.0, &learn_dir);
    assert_eq!(learned.mode, "learn");
    assert_eq!(learned.metrics_window_s, [96.0, 120.0]);
    for f in ["summary.json", "telemetry.csv", "resolved.toml"] {
        assert!(learn_dir.join(f).is_file(), "{f}");
    }
    let on_disk: Summary =
        serde_json::from_str(&std::fs::read_to_string(learn_dir.join("summary.json")).unwrap())
            .unwrap();
    assert_eq!(on_disk, learned);

    // Theorem 2/3: the late tracking error is far below the early one.
    let early = telemetry_rms(&learn_dir, 0.0, 10.0);
    for (a, e) in learned.agents.iter().zip(&early) {
        assert!(a.tracking_rms_m.is_finite() && a.tracking_max_m >= a.tracking_rms_m);
        assert!(
            a.tracking_rms_m < e / 20.0,
            "agent {}: late {} vs early {e}",
            a.id,
            a.tracking_rms_m
        );
        assert!(
            a.tracking_rms_m < 1.0,
            "agent {}: {} m",
            a.id,
            a.tracking_rms_m
        );
        assert!(
            a.heading_rms_rad < 0.05,
            "agent {}: heading {}",
            a.id,
            a.heading_rms_rad
        );
        assert!(
            a.observer_error_final < 1.0,
            "agent {}: observer {}",
            a.id,
            a.observer_error_final
        );
    }
    // Theorem 4: W̄ᵀS matches F along the orbit for every agent and output.
    for a in &learned.agents {
        for (k, r) in a.approx_rel_rms.iter().enumerate() {
            assert!(
                *r < 0.15,
                "agent {} output {}: relative RMS {r}",
                a.id,
                k + 1
            );
        }
    }
    // One knowledge file per agent.
    for i in 1..=5 {
        assert!(learn_dir.join(format!("weights/agent-{i}.wbar")).is_file());
    }

    // Theorem 5: recall with W̄ (eq. 42) tracks within 2x of the learning run.
    let mut s = Scenario::paper();
    s.duration_s = 120.0;
    let recall_dir = dir.path().join("recall");
    let plan = plan_on(s, "ring", Mode::Recall, Some(&learn_dir.join("weights")));
    let recalled = run_in_process(&plan, &recall_dir).unwrap();
    assert_eq!(recalled.mode, "recall");
    assert!(
        !recall_dir.join("weights").exists(),
        "recall writes no weights"
    );
    for (r, l) in recalled.agents.iter().zip(&learned.agents) {
        assert!(
            r.tracking_rms_m <= 2.0 * l.tracking_rms_m,
            "agent {}: recall {} vs learn {}",
            r.id,
            r.tracking_rms_m,
            l.tracking_rms_m
        );
        for (k, x) in r.approx_rel_rms.iter().enumerate() {
            assert!(*x < 0.2, "recall agent {} output {}: {x}", r.id, k + 1);
        }
    }

    // The criterion can fail: recall with W̄ = 0 (no knowledge) misses it badly.
    let zero_dir = dir.path().join("zero");
    std::fs::create_dir_all(&zero_dir).unwrap();
    for i in 1..=5u32 {
        let mut k =
            Knowledge::load(&learn_dir.join("weights"), i, &Scenario::paper().lattice).unwrap();
        k.weights.iter_mut().for_each(|w| *w = 0.0);
        k.save(&zero_dir).unwrap();
    }
    let mut s = Scenario::paper();
    s.duration_s = 120.0;
    let plan = plan_on(s, "ring", Mode::Recall, Some(&zero_dir));
    let ignorant = run_in_process(&plan, &dir.path().join("ignorant")).unwrap();
    let misses = ignorant
        .agents
        .iter()
        .zip(&learned.agents)
        .filter(|(r, l)| r.tracking_rms_m > 2.0 * l.tracking_rms_m)
        .count();
    assert!(
        misses >= 3,
        "W = 0 should track much worse: {:?}",
        ignorant.agents
    );
}

#[test]
fn unguarded_scenario_is_reported_as_divergence_not_nan() {
    let path = root().join("scenarios/paper-unguarded.toml");
    let mut s = Scenario::load(&path).unwrap();
    s.duration_s = 5.0;
    let dir = tempfile::tempdir().unwrap();
    let err = run_in_process(&plan_on(s, "ring", Mode::Learn, None), dir.path()).unwrap_err();
    let RunError::Diverged {
        source:
            AgentError::Diverged {
                agent,
                t_s,
                quantity,
                value,
                ..
            },
        ..
    } = &err
    else {
        panic!("expected divergence, got {err}");
    };
    assert!(
        [3, 4].contains(agent),
        "agent {agent} (the paper's cubic-uncertainty AUVs are 3 and 4)"
    );
    assert!(*t_s > 0.0 && *t_s < 2.0, "t = {t_s}");
    assert!(
        !quantity.is_empty() && !value.is_nan() || quantity.contains('['),
        "{quantity} = {value}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("agent {agent}"))
            && msg.contains("t = ")
            && msg.contains(quantity.as_str()),
        "{msg}"
    );
    assert_eq!(err.exit_code(), 3);
    // Telemetry up to that point is kept and holds no NaN; no summary of a run that did not end.
    let telemetry = std::fs::read_to_string(dir.path().join("telemetry.csv")).unwrap();
    assert!(telemetry.lines().count() >= 1);
    assert!(!telemetry.to_lowercase().contains("nan"));
    assert!(!dir.path().join("summary.json").exists());
    assert!(!dir.path().join("weights").exists());
}

#[test]
fn same_scenario_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    for (topo, substeps) in [("ring", 1), ("chain", 1), ("star", 4)] {
        let mut s = zoh_1ms(Scenario::paper());
        s.duration_s = 2.0;
        s.substeps = substeps;
        s.dt_s = 0.001 * f64::from(substeps);
        s.output.telemetry_interval_s = s.dt_s;
        s.metrics.approx_sample_interval_s = s.dt_s;
        let a = run_in_process(
            &plan_on(s.clone(), topo, Mode::Learn, None),
            &dir.path().join("a"),
        )
        .unwrap();
        let b =
            run_in_process(&plan_on(s, topo, Mode::Learn, None), &dir.path().join("b")).unwrap();
        assert_eq!(a.final_state_sha256.len(), 64);
        assert_eq!(a.final_state_sha256, b.final_state_sha256, "{topo}");
        assert_eq!(a.agents, b.agents, "{topo}");
    }
    // And the hash sees the state: a different duration gives a different digest.
    let mut s = Scenario::paper();
    s.duration_s = 2.0;
    let a = run_in_process(
        &plan_on(s.clone(), "ring", Mode::Learn, None),
        &dir.path().join("c"),
    )
    .unwrap();
    s.duration_s = 2.02;
    let b = run_in_process(
        &plan_on(s, "ring", Mode::Learn, None),
        &dir.path().join("d"),
    )
    .unwrap();
    assert_ne!(a.final_state_sha256, b.final_state_sha256);
}

#[test]
fn rerunning_into_a_directory_replaces_the_previous_run() {
    let dir = tempfile::tempdir().unwrap();
    learn(1.0, dir.path());
    assert!(dir.path().join("weights/agent-3.wbar").is_file());
    // A diverging run into the same directory leaves no stale summary or weights behind.
    let mut s = Scenario::load(&root().join("scenarios/paper-unguarded.toml")).unwrap();
    s.duration_s = 1.0;
    run_in_process(&plan_on(s, "ring", Mode::Learn, None), dir.path()).unwrap_err();
    assert!(!dir.path().join("summary.json").exists());
    assert!(!dir.path().join("weights/agent-3.wbar").exists());
    assert!(dir.path().join("resolved.toml").is_file());
}
