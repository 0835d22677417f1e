//! Scenario parsing and validation: every bad input gets an error naming file, key, value.

use shoal::config::plan::Plan;
use shoal::config::plan::PlanError;
use shoal::config::scenario::{PAPER_TOML, Scenario, ScenarioError};
use shoal::model::controller::Mode;
use shoal_test_support::{root, topology};

fn with(edit: impl Fn(&str) -> String) -> Result<Scenario, ScenarioError> {
    Scenario::from_toml(&edit(PAPER_TOML), "bad.toml")
}

fn problems(s: Scenario) -> Vec<String> {
    match s.validate("bad.toml") {
        Err(ScenarioError::Invalid { file, problems }) => {
            assert_eq!(file, "bad.toml");
            problems
        }
        other => panic!("expected Invalid, got {other:?}"),
    }
}

#[test]
fn shipped_scenarios_are_valid() {
    for name in ["paper", "paper-zoh", "paper-radians", "paper-unguarded"] {
        let path = root().join("scenarios").join(format!("{name}.toml"));
        let s = Scenario::load(&path).unwrap();
        assert_eq!(s.validate(&path.display().to_string()).unwrap(), vec![]);
        assert_eq!(s.name, name);
    }
    // The compiled-in default is scenarios/paper.toml.
    let file = Scenario::load(&root().join("scenarios/paper.toml")).unwrap();
    assert_eq!(Scenario::paper(), file);
    let p = Scenario::paper();
    assert_eq!(p.vehicles.len(), 5);
    assert!((p.leader.chi0[5] - 80f64.to_radians()).abs() < 1e-15);
    assert_eq!(p.controller.virtual_control_limit, 150.0);
}

#[test]
fn unknown_keys_are_rejected_with_file_and_key() {
    let e = with(|t| t.replace("beta1 = 5.0", "beta1 = 5.0\nbeta3 = 1.0")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("bad.toml: "), "{msg}");
    assert!(msg.contains("beta3"), "{msg}");
    let e = with(|t| t.replacen("mass_kg = 23.0", "mass_kg = 23.0\nmas_kg = 1.0", 1)).unwrap_err();
    assert!(e.to_string().contains("mas_kg"), "{e}");
}

#[test]
fn wrong_sizes_are_rejected() {
    let e = with(|t| t.replace("k1 = [960.0, 800.0, 800.0]", "k1 = [960.0, 800.0]")).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("bad.toml") && msg.contains("k1") && msg.contains("length 3"),
        "{msg}"
    );
    let e = with(|t| {
        t.replace(
            "chi0 = [0.0, 80.0, 0.0, 80.0, 0.0, 1.3962634015954636]",
            "chi0 = [0.0, 80.0]",
        )
    })
    .unwrap_err();
    assert!(e.to_string().contains("chi0"), "{e}");
}

#[test]
fn non_positive_masses_and_gains_and_nan_are_named() {
    let mut s = Scenario::paper();
    s.vehicles[2].mass_kg = -3.0;
    s.vehicles[0].iz_kg_m2 = 0.0;
    s.controller.k2[1] = f64::NAN;
    s.controller.gamma = -1.0;
    s.observer.beta1 = 0.0;
    s.lattice.width = f64::NAN;
    s.vehicles[4].eta0[1] = f64::INFINITY;
    s.dt_s = 0.0007;
    s.start = Some(shoal::config::start::StartSpread {
        position_spread_m: -1.0,
        yaw_rate_spread_rad_s: f64::NAN,
        ..Default::default()
    });
    let p = problems(s);
    let has = |needle: &str| {
        assert!(
            p.iter().any(|m| m.contains(needle)),
            "no {needle:?} in {p:#?}"
        )
    };
    has("vehicles[2].mass_kg must be > 0 and finite (got -3)");
    has("vehicles[0].iz_kg_m2 must be > 0 and finite (got 0)");
    has("controller.k2[1] must be > 0 and finite (got NaN)");
    has("controller.gamma must be > 0 and finite (got -1)");
    has("observer.beta1 must be > 0 and finite (got 0)");
    has("lattice.width must be > 0 and finite (got NaN)");
    has("vehicles[4].eta0[1] must be finite (got inf)");
    has("duration_s must be a whole number of steps");
    has("start.position_spread_m must be >= 0 and finite (got -1)");
    has("start.yaw_rate_spread_rad_s must be >= 0 and finite (got NaN)");
}

#[test]
fn mass_matrix_lattice_windows_and_ids_are_checked() {
    let mut s = Scenario::paper();
    s.vehicles[1].y_vdot = 30.0; // m22 = 25 - 30 < 0
    s.lattice.points_per_axis = 1;
    s.lattice.lower[2] = 200.0;
    s.learning.window_s = Some([250.0, 400.0]);
    s.vehicles[3].id = 1;
    s.controller.virtual_control_limit = f64::NAN;
    let p = problems(s);
    let has = |needle: &str| {
        assert!(
            p.iter().any(|m| m.contains(needle)),
            "no {needle:?} in {p:#?}"
        )
    };
    has("vehicles[1]: the mass matrix must be positive definite");
    has("lattice.points_per_axis must be in 2..=64 (got 1)");
    has("lattice.lower[2] must be < lattice.upper[2] (got 200 and 100)");
    has("learning.window_s must satisfy 0 <= a < b <= duration_s = 300 (got [250, 400])");
    has("vehicles[3].id = 1 is already used by vehicles[0]");
    has("controller.virtual_control_limit must be > 0");
    // The guard may be removed with inf.
    let mut s = Scenario::paper();
    s.controller.virtual_control_limit = f64::INFINITY;
    assert!(s.validate("x").is_ok());
}

#[test]
fn the_log_interval_is_a_whole_number_of_telemetry_intervals() {
    for (v, ok) in [
        (0.1, true),
        (0.02, true),
        (0.05, false),
        (0.0, false),
        (f64::NAN, false),
    ] {
        let mut s = Scenario::paper();
        s.output.log_interval_s = v;
        match s.validate("bad.toml") {
            Ok(_) => assert!(ok, "{v} accepted"),
            Err(_) => {
                assert!(!ok, "{v} refused");
                let p = problems(s);
                assert!(
                    p.iter().any(|m| m.contains(&format!(
                        "output.log_interval_s must be a positive whole number of output.telemetry_interval_s = 0.02 (got {v})"
                    ))),
                    "{p:#?}"
                );
            }
        }
    }
}

#[test]
fn a_leader_violating_assumption_1_warns_but_runs() {
    let mut s = Scenario::paper();
    s.leader.a0[0][0] = -0.2;
    let w = s.validate("bad.toml").unwrap();
    assert_eq!(w.len(), 1);
    assert!(
        w[0].0.contains("bad.toml: leader.a0") && w[0].0.contains("Assumption 1"),
        "{w:?}"
    );
}

#[test]
fn scenario_must_cover_exactly_the_topologys_agents() {
    let (t, tsrc) = topology("ring");
    let mut s = Scenario::paper();
    s.vehicles.remove(3); // agent 4
    s.vehicles[0].id = 9;
    let e = Plan::new(s, "bad.toml", t, &tsrc, Mode::Learn, None).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, PlanError::Mismatch { .. }), "{msg}");
    assert!(
        msg.contains("bad.toml") && msg.contains("ring.toml"),
        "{msg}"
    );
    assert!(
        msg.contains(
            "agent(s) 1, 4 of the topology have no entry in vehicles (the scenario lists 4;"
        ) && msg.contains("[fleet]"),
        "{msg}"
    );
    assert!(
        msg.contains("vehicles[0].id = 9 is not an agent of the topology"),
        "{msg}"
    );
    assert_eq!(e.exit_code(), 2);
}

#[test]
fn recall_needs_weights_and_learning_checks_them() {
    let (t, tsrc) = topology("ring");
    let e = Plan::new(Scenario::paper(), "p", t.clone(), &tsrc, Mode::Recall, None).unwrap_err();
    assert!(e.to_string().contains("--weights"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    // A learning run's --weights is what restarted agents reload: checked up front too.
    let e = Plan::new(
        Scenario::paper(),
        "p",
        t.clone(),
        &tsrc,
        Mode::Learn,
        Some(dir.path()),
    )
    .unwrap_err();
    assert!(e.to_string().contains("agent-1.wbar"), "{e}");
    // A kill needs weights to restart with.
    let e = Plan::new(Scenario::paper(), "p", t.clone(), &tsrc, Mode::Learn, None)
        .unwrap()
        .with_faults(shoal::config::faults::Faults {
            kills: vec!["2@1".parse().unwrap()],
            ..Default::default()
        })
        .unwrap_err();
    assert!(e.to_string().contains("--kill 2@1 needs --weights"), "{e}");
    assert_eq!(e.exit_code(), 2);
    // An empty weights directory: agent 1's file is missing, named.
    let e = Plan::new(
        Scenario::paper(),
        "p",
        t,
        &tsrc,
        Mode::Recall,
        Some(dir.path()),
    )
    .unwrap_err();
    assert!(e.to_string().contains("agent-1.wbar"), "{e}");
    assert_eq!(e.exit_code(), 2);
}
