//! Layer 2 as a choice on the command line (issue 34): `--controller KIND` is the scenario's
//! `controller.kind`, a baseline's run writes what a law without a network has, and bad
//! gain tables are refused naming key and value, with exit 2 and nothing written.

use shoal_test_support::cli;
use shoal_test_support::{final_sha, stderr};

#[test]
fn the_controller_option_is_the_scenario_key_and_changes_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut all = vec!["--in-process"];
        all.extend(extra);
        let o = cli::run(&all, "2", &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        out
    };
    let option = run(&["--controller", "pid"], "option");
    let key = run(&["--set", "controller.kind=pid"], "key");
    let file = dir.path().join("pid.toml");
    let paper = std::fs::read_to_string(shoal_test_support::root().join("scenarios/paper.toml"))
        .unwrap()
        .replace("[controller]\n", "[controller]\nkind = \"pid\"\n");
    std::fs::write(&file, paper).unwrap();
    let scenario = run(&["--scenario", file.to_str().unwrap()], "file");
    assert_eq!(final_sha(&option), final_sha(&key));
    assert_eq!(final_sha(&option), final_sha(&scenario));
    let resolved = std::fs::read_to_string(option.join("resolved.toml")).unwrap();
    assert!(resolved.contains("kind = \"pid\""), "{resolved}");
    // The option wins over the key, as --seed over `seed`.
    let smc = run(
        &["--set", "controller.kind=pid", "--controller", "smc"],
        "smc",
    );
    let ddl = run(&[], "ddl");
    assert_ne!(final_sha(&smc), final_sha(&option));
    assert_ne!(final_sha(&ddl), final_sha(&option));
    // A law without a network: no weights, no weight samples, no network figures.
    assert!(!option.join("weights").exists() && !option.join("weights_sample.csv").exists());
    assert!(ddl.join("weights/agent-1.wbar").is_file());
    for f in ["tracking.png", "estimator.png", "tracking_error.png"] {
        assert!(option.join("figures").join(f).is_file(), "{f}");
    }
    for f in [
        "weights_norm.png",
        "weights_agent1.png",
        "approximation_agent1.png",
    ] {
        assert!(!option.join("figures").join(f).exists(), "{f}");
        assert!(ddl.join("figures").join(f).is_file(), "{f}");
    }
}

#[test]
fn bad_controller_inputs_exit_2_naming_key_and_value_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    for (extra, want) in [
        (
            &["--controller", "lqr"][..],
            "unknown controller kind \"lqr\" (one of ddl, pid, smc, adaptive, mpc, policy)",
        ),
        (&["--set", "controller.kind=lqr"], "unknown variant `lqr`"),
        (
            &["--set", "controller.pid.kp=[-1.0, 0.0, 0.0]"],
            "controller.pid.kp[0] must be >= 0 and finite (got -1)",
        ),
        (
            &["--set", "controller.smc.boundary_layer=[0.0, 1.0, 1.0]"],
            "controller.smc.boundary_layer[0] must be > 0 and finite (got 0)",
        ),
        // A key of one kind under another.
        (
            &["--set", "controller.pid.lambda=1.0"],
            "unknown field `lambda`",
        ),
        (&["--set", "controller.smc.ki=1.0"], "unknown field `ki`"),
        (
            &["--set", "controller.mpc.horizon=0"],
            "controller.mpc.horizon must be >= 1 (got 0)",
        ),
        (
            &["--set", "controller.mpc.r=[1e-6, 0.0, 1e-6]"],
            "controller.mpc.r[1] must be > 0 and finite (got 0)",
        ),
        (
            &["--set", "controller.adaptive.gamma_mass=-1.0"],
            "controller.adaptive.gamma_mass must be >= 0 and finite (got -1)",
        ),
        (
            &["--set", "controller.adaptive.horizon=10"],
            "unknown field `horizon`",
        ),
        (
            &["--set", "controller.mpc.k_switch=1.0"],
            "unknown field `k_switch`",
        ),
        (
            &["--controller", "mpc", "--mode", "recall", "--weights", "."],
            "controller.kind = \"mpc\" learns nothing to recall",
        ),
        (
            &["--controller", "pid", "--mode", "recall", "--weights", "."],
            "controller.kind = \"pid\" learns nothing to recall",
        ),
    ] {
        let mut all = vec!["--in-process"];
        all.extend(extra);
        let o = cli::run(&all, "1", &out);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{extra:?}: {}", stderr(&o));
        assert!(!out.exists(), "{extra:?}: nothing written");
    }
}
