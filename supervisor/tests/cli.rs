//! The `supervisor` binary: exit codes, error messages and outputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn supervisor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .current_dir(root())
        .args(args)
        .output()
        .expect("supervisor runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn a_short_learning_run_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "0.5",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        o.stdout.is_empty() && o.stderr.is_empty(),
        "--quiet prints nothing"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["mode"], "learn");
    assert_eq!(summary["topology"], "topologies/ring.toml");
    assert_eq!(summary["agents"].as_array().unwrap().len(), 5);
    assert_eq!(summary["final_state_sha256"].as_str().unwrap().len(), 64);
    assert!(out.join("telemetry.csv").is_file() && out.join("resolved.toml").is_file());
    for i in 1..=5 {
        assert!(out.join(format!("weights/agent-{i}.wbar")).is_file());
    }
    // The same run in recall mode from those weights.
    let rec = dir.path().join("recall");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "0.5",
        "--mode",
        "recall",
        "--weights",
        out.join("weights").to_str().unwrap(),
        "--out",
        rec.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("tracking_rms_m"));
}

#[test]
fn bad_input_exits_2_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let bad_topo = dir.path().join("split.toml");
    std::fs::write(
        &bad_topo,
        "agents = 5\n[[edges]]\nfrom = 0\nto = 1\n[[edges]]\nfrom = 1\nto = 2\n",
    )
    .unwrap();
    let bad_scenario = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(root().join("scenarios/paper.toml")).unwrap();
    std::fs::write(
        &bad_scenario,
        text.replacen("mass_kg = 20.0", "mass_kg = -3.0", 1),
    )
    .unwrap();
    let out = dir.path().join("never");
    let o_str = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, Vec<String>)> = vec![
        (
            vec![
                "--in-process",
                "--topology",
                bad_topo.to_str().unwrap(),
                "--out",
                o_str,
            ],
            vec![
                "split.toml".into(),
                "agent(s) 3, 4, 5 cannot be reached".into(),
            ],
        ),
        (
            vec![
                "--in-process",
                "--topology",
                "topologies/ring.toml",
                "--scenario",
                bad_scenario.to_str().unwrap(),
                "--out",
                o_str,
            ],
            vec![
                "bad.toml".into(),
                "vehicles[2].mass_kg must be > 0 and finite (got -3)".into(),
            ],
        ),
        (
            vec![
                "--in-process",
                "--topology",
                "topologies/ring.toml",
                "--mode",
                "recall",
                "--weights",
                dir.path().to_str().unwrap(),
                "--out",
                o_str,
            ],
            vec!["agent-1.wbar".into(), "no weights file for agent 1".into()],
        ),
        (
            vec![
                "--in-process",
                "--topology",
                "topologies/nope.toml",
                "--out",
                o_str,
            ],
            vec!["topologies/nope.toml".into(), "cannot read topology".into()],
        ),
        (
            vec![
                "--in-process",
                "--topology",
                "topologies/ring.toml",
                "--duration-s=-1",
                "--out",
                o_str,
            ],
            vec!["duration_s must be > 0".into()],
        ),
    ];
    for (args, needles) in cases {
        let o = supervisor(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        for n in needles {
            assert!(
                stderr(&o).contains(&n),
                "{args:?}: {n:?} not in {}",
                stderr(&o)
            );
        }
        assert!(!out.exists(), "{args:?} wrote {out:?}");
    }
}

#[test]
fn divergence_exits_3_naming_agent_time_and_quantity() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ung");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--scenario",
        "scenarios/paper-unguarded.toml",
        "--duration-s",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("diverged at t = ")
            && e.contains("agent ")
            && e.contains("exceeds divergence_limit"),
        "{e}"
    );
    assert!(out.join("telemetry.csv").is_file());
    assert!(!out.join("summary.json").exists());
}
