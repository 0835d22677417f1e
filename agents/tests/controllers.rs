//! The baselines of layer 2 (`[controller] kind`, issue 34) on the paper's scenario: each
//! tracks its layer-1 reference, gives the same bits in-process and with one process per
//! agent (a restart included, which under a baseline needs no W̄), and behaves as its module
//! documents with zero gains; the default `ddl` keeps its bits.

use shoal::config::faults::Faults;
use shoal::config::scenario::Scenario;
use shoal::model::controller::adaptive::{AdaptiveGains, PARAMETERS};
use shoal::model::controller::pid::PidGains;
use shoal::model::controller::{Kind, Mode};
use shoal::output::metrics::AgentSummary;
use shoal::run::in_process::Lockstep;
use shoal_test_support::{Iox, learn_plan, plan_on, run_in_process, run_multi_process};

/// The paper's scenario for `duration_s` under `kind`.
fn paper(kind: Kind, duration_s: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.duration_s = duration_s;
    s.controller.kind = kind;
    s
}

/// The documented bound on each baseline's tracking RMS over the metrics window (the last
/// 20 %) of a paper run of the given length with its default gains (docs/controllers.md); the
/// DDL law's is under 0.01 m. `adaptive` and `mpc` run 20 s (the `mpc` law's QP every 1 ms
/// makes its runs the longest): measured 0.06–0.11 m and 0.014–0.02 m.
const TRACKING_BOUND_M: [(Kind, f64, f64); 4] = [
    (Kind::Pid, 60.0, 1.5),
    (Kind::Smc, 60.0, 1.5),
    (Kind::Adaptive, 20.0, 0.2),
    (Kind::Mpc, 20.0, 0.05),
];

/// The summaries without the solve times, which are wall clock and differ from run to run.
fn without_solve_times(agents: &[AgentSummary]) -> Vec<AgentSummary> {
    agents
        .iter()
        .map(|a| AgentSummary {
            solve_time_median_s: None,
            solve_time_max_s: None,
            ..a.clone()
        })
        .collect()
}

#[test]
fn each_baseline_tracks_the_paper_reference_after_settling() {
    let dir = tempfile::tempdir().unwrap();
    for (kind, duration_s, bound) in TRACKING_BOUND_M {
        let out = dir.path().join(kind.as_str());
        let s = run_in_process(&learn_plan(paper(kind, duration_s), "ring"), &out).unwrap();
        assert_eq!(s.metrics_window_s, [0.8 * duration_s, duration_s]);
        for a in &s.agents {
            assert!(
                a.tracking_rms_m < bound,
                "{kind}: agent {}: {} m",
                a.id,
                a.tracking_rms_m
            );
            // Only the law that solves a QP has a solve time, measured each step.
            match kind {
                Kind::Mpc => {
                    let (m, x) = (a.solve_time_median_s.unwrap(), a.solve_time_max_s.unwrap());
                    assert!(m > 0.0 && m <= x, "agent {}: {m} {x}", a.id);
                }
                _ => assert_eq!(a.solve_time_median_s, None, "{kind}"),
            }
        }
        // It tracks: it does not just start near the reference (30–60 m off at t = 0).
        assert!(s.agents.iter().all(|a| a.tracking_max_m < 10.0), "{kind}");
        // No network, nothing learned: no weights written.
        assert!(!out.join("weights").join("agent-1.wbar").exists(), "{kind}");
    }
}

#[test]
fn the_mpc_law_keeps_within_the_acoustic_scenarios_thrust_limits_at_every_step() {
    let mut s: Scenario =
        Scenario::load(&shoal_test_support::root().join("scenarios/acoustic.toml")).unwrap();
    s.duration_s = 5.0;
    s.controller.kind = Kind::Mpc;
    s.output.telemetry_interval_s = s.dt_s;
    let limits: Vec<[f64; 3]> = s.vehicles.iter().map(|v| v.tau_limit.unwrap()).collect();
    let dir = tempfile::tempdir().unwrap();
    run_in_process(&learn_plan(s, "ring"), dir.path()).unwrap();
    let csv = std::fs::read_to_string(dir.path().join("telemetry.csv")).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (agent, tau) = (
        col("agent"),
        [col("tau_u_n"), col("tau_v_n"), col("tau_r_nm")],
    );
    let (mut rows, mut at_limit) = (0, 0);
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let id: usize = f[agent].parse().unwrap();
        for (k, c) in tau.iter().enumerate() {
            let t: f64 = f[*c].parse().unwrap();
            let l = limits[id - 1][k];
            assert!(t.abs() <= l, "agent {id}, {}: {t} past {l}", head[*c]);
            if t.abs() >= 0.999 * l {
                at_limit += 1;
            }
        }
        rows += 1;
    }
    assert_eq!(rows, 5 * 50, "a row per agent and step");
    // The limits bind (the vehicles start metres from their places): the test could fail.
    assert!(at_limit > 10, "{at_limit} components at a limit");
}

#[test]
fn the_adaptive_laws_estimates_stay_in_their_projection_box() {
    // A box the estimates reach: the paper's vehicles have masses of 20–37 and damping up
    // to 36, so with bounds of 2 some coordinates run into it.
    let mut s = paper(Kind::Adaptive, 2.0);
    let g = AdaptiveGains {
        mass_bound: 2.0,
        damping_bound: 2.0,
        ..AdaptiveGains::default()
    };
    s.controller.adaptive = Some(g);
    let bounds = g.bounds();
    let plan = learn_plan(s, "ring");
    let mut run = Lockstep::new(&plan);
    let mut touched = [false; PARAMETERS];
    for _ in 0..100 {
        run.step(|_, _| {}).unwrap();
        for a in run.agents() {
            let theta = a.law_state().unwrap();
            assert_eq!(theta.len(), PARAMETERS);
            for (j, (t, (lo, hi))) in theta.iter().zip(&bounds).enumerate() {
                assert!(lo <= t && t <= hi, "agent {}: θ̂[{j}] = {t}", a.id());
                touched[j] |= *t == *lo || *t == *hi;
            }
        }
    }
    assert!(touched.iter().any(|t| *t), "no estimate reached the box");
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
    for kind in [Kind::Pid, Kind::Smc, Kind::Adaptive, Kind::Mpc] {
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
        assert_eq!(
            without_solve_times(&multi.agents),
            without_solve_times(&inproc.agents),
            "{kind}: metrics"
        );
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

/// Why `s` on the ring cannot be planned in recall mode (with a W̄ directory that is not there).
fn refused_in_recall(s: Scenario) -> String {
    let (t, src) = shoal_test_support::topology("ring");
    shoal::config::plan::Plan::new(
        s,
        "paper",
        t,
        &src,
        Mode::Recall,
        Some(std::path::Path::new("/nonexistent")),
    )
    .unwrap_err()
    .to_string()
}

#[test]
fn a_baseline_has_no_recall_and_the_ddl_law_still_needs_its_weights_to_restart() {
    let s = paper(Kind::Pid, 1.0);
    let e = refused_in_recall(s);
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

/// A policy file of a small network with fixed pseudo-random parameters, as `residual` or not.
fn policy_file(dir: &std::path::Path, residual: bool) -> std::path::PathBuf {
    use shoal::model::controller::policy::{FORMAT, Mlp, PolicyFile};
    let hidden = vec![8];
    let n = Mlp::parameters_of(&hidden);
    // A fixed spread of small weights in ±0.05 (no generator needed).
    let params = (0..n)
        .map(|i| 0.05 * (((i * 37 + 11) % 101) as f64 / 50.0 - 1.0))
        .collect();
    let f = PolicyFile {
        format: "shoal-policy".into(),
        version: FORMAT,
        network: Mlp {
            hidden,
            input_scale: [10.0, 10.0, 1.0, 2.0, 2.0, 0.5],
            action_scale: [150.0, 100.0, 40.0],
            params,
            residual,
        },
        training: serde_json::Map::new(),
    };
    let path = dir.join(if residual {
        "residual.json"
    } else {
        "replace.json"
    });
    std::fs::write(&path, f.to_text()).unwrap();
    path
}

#[test]
fn a_trained_policy_gives_the_same_bits_in_process_and_multi_process_replacing_or_on_the_ddl_law() {
    // The acoustic world: the policy sees η and ν through its sensors' noise, its reference
    // through the lossy channel, and its τ goes through the thrusters' limits.
    let dir = tempfile::tempdir().unwrap();
    let acoustic =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/acoustic.toml");
    let mut hashes = Vec::new();
    for residual in [false, true] {
        let mut s = Scenario::load(&acoustic).unwrap();
        s.duration_s = 3.0;
        s.controller.kind = Kind::Policy;
        s.controller.policy = Some(shoal::model::controller::policy::PolicyConfig {
            file: Some(policy_file(dir.path(), residual).display().to_string()),
            network: None,
        });
        // Replacing layer 2 the policy needs no W̄ to restart; on the DDL law it does, so
        // that run has no kill.
        let faults = Faults {
            kills: if residual {
                vec![]
            } else {
                vec!["3@1.5".parse().unwrap()]
            },
            ..Faults::default()
        };
        let plan = plan_on(s, "ring", Mode::Learn, None)
            .with_faults(faults)
            .unwrap();
        assert_eq!(plan.learns(), residual);
        let tag = if residual { "residual" } else { "replace" };
        let inproc = run_in_process(&plan, &dir.path().join(format!("in-{tag}"))).unwrap();
        let iox = Iox::new(&format!("policy_{tag}"));
        let multi =
            run_multi_process(&plan, &dir.path().join(format!("multi-{tag}")), &iox.mp()).unwrap();
        assert_eq!(multi.final_state_sha256, inproc.final_state_sha256, "{tag}");
        assert_eq!(multi.agents, inproc.agents, "{tag}: metrics");
        assert_eq!(iox.leftovers(), Vec::<String>::new(), "{tag}: left behind");
        hashes.push(inproc.final_state_sha256);
    }
    assert_ne!(hashes[0], hashes[1], "a residual is not a replacement");
}

#[test]
fn a_policy_without_a_network_or_with_a_bad_file_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = paper(Kind::Policy, 1.0);
    let (t, src) = shoal_test_support::topology("ring");
    let plan = |s: Scenario| {
        shoal::config::plan::Plan::new(s, "paper", t.clone(), &src, Mode::Learn, None)
            .unwrap_err()
            .to_string()
    };
    let e = plan(s.clone());
    assert!(
        e.contains("controller.kind = \"policy\" needs controller.policy.file"),
        "{e}"
    );
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"format\": \"shoal-policy\", \"version\": 1}").unwrap();
    s.controller.policy = Some(shoal::model::controller::policy::PolicyConfig {
        file: Some(bad.display().to_string()),
        network: None,
    });
    let e = plan(s.clone());
    assert!(
        e.contains("bad.json") && e.contains("missing field `network`"),
        "{e}"
    );
    // Recall under a policy that replaces the DDL law: nothing to recall.
    s.controller.policy.as_mut().unwrap().file =
        Some(policy_file(dir.path(), false).display().to_string());
    let e = refused_in_recall(s);
    assert!(
        e.contains("a policy that replaces the DDL law learns nothing to recall"),
        "{e}"
    );
}
