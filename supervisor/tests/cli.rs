//! The `supervisor` binary: exit codes, error messages and outputs.

mod common;

use common::{root, shm_files, stderr, supervisor};

use std::path::{Path, PathBuf};
use std::process::Command;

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
    let huge = dir.path().join("huge.toml");
    std::fs::write(
        &huge,
        text.replacen("points_per_axis = 16", "points_per_axis = 64", 1),
    )
    .unwrap();
    let out = dir.path().join("never");
    let o_str = out.to_str().unwrap();
    let cases: Vec<(Vec<&str>, Vec<String>)> = vec![
        (
            vec![
                "--in-process",
                "--topology",
                "ring:5000",
                "--scenario",
                huge.to_str().unwrap(),
                "--out",
                o_str,
            ],
            vec![
                "too large: 5000 agents".into(),
                "58.6 GiB of RBF weights, over shoal's limit of 16 GiB".into(),
            ],
        ),
        (
            vec!["--in-process", "--topology", "ring:1000000", "--out", o_str],
            vec!["ring:1000000".into(), "1..=10000".into()],
        ),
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
            vec![
                "--duration-s".into(),
                "must be > 0 and finite (got -1)".into(),
            ],
        ),
        (
            vec![
                "--in-process",
                "--topology",
                "topologies/ring.toml",
                "--agent",
                "6",
                "--out",
                o_str,
            ],
            vec!["--agent 6 is not an agent of topologies/ring.toml".into()],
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
fn bad_channel_environment_and_epoch_values_exit_2_naming_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let paper = std::fs::read_to_string(root().join("scenarios/paper.toml")).unwrap();
    // paper.toml has both tables: a key goes in as the table's first line, or replaces one.
    let scenario = |name: &str, extra: &str| {
        let f = dir.path().join(name);
        let (table, keys) = extra.split_once('\n').unwrap();
        let mut text = paper.replacen(&format!("{table}\n"), &format!("{extra}\n"), 1);
        for line in keys.lines() {
            let key = line.split(" = ").next().unwrap();
            // Drop the original line of a key given again (it follows the inserted one).
            let first = text.find(&format!("\n{line}\n")).unwrap() + line.len() + 2;
            if let Some(at) = text[first..].find(&format!("\n{key} = ")) {
                let start = first + at + 1;
                let end = start + text[start..].find('\n').unwrap();
                text.replace_range(start..=end, "");
            }
        }
        std::fs::write(&f, text).unwrap();
        f
    };
    let topology = |name: &str, text: &str| {
        let f = dir.path().join(name);
        std::fs::write(&f, text).unwrap();
        f
    };
    let ring = root().join("topologies/ring.toml");
    let cases: Vec<(PathBuf, PathBuf, Vec<&str>)> = vec![
        (
            scenario("delay.toml", "[channel]\ndelay_s = -0.5"),
            ring.clone(),
            vec![
                "delay.toml",
                "channel.delay_s must be >= 0 and finite (got -0.5)",
            ],
        ),
        (
            scenario("loss.toml", "[channel]\nloss = 1.5"),
            ring.clone(),
            vec!["loss.toml", "channel.loss must be in [0, 1] (got 1.5)"],
        ),
        (
            scenario("current.toml", "[environment]\ncurrent_m_s = [nan, 0.0]"),
            ring.clone(),
            vec![
                "current.toml",
                "environment.current_m_s[0] must be finite (got NaN)",
            ],
        ),
        (
            scenario(
                "noise.toml",
                "[environment]\nnu_noise_std = [0.1, -0.1, 0.0]",
            ),
            ring.clone(),
            vec!["environment.nu_noise_std[1] must be >= 0 and finite (got -0.1)"],
        ),
        (
            scenario(
                "modem.toml",
                "[channel]\nmodel = \"acoustic\"\nbitrate_bps = 1000\nperiod_s = 1.0",
            ),
            ring.clone(),
            vec![
                "modem.toml",
                "edges[0] (0 -> 1): period_s = 1 is below the transmission time of one message, 2.688 s",
            ],
        ),
        (
            scenario("nobitrate.toml", "[channel]\nmodel = \"acoustic\""),
            ring.clone(),
            vec!["model = \"acoustic\" needs bitrate_bps"],
        ),
        (
            scenario("period.toml", "[channel]\nperiod_s = 0.03"),
            ring.clone(),
            vec!["period_s must be a whole number of steps of dt_s = 0.02 (got 0.03)"],
        ),
        (
            root().join("scenarios/paper.toml"),
            topology(
                "epochs.toml",
                "agents = 2\n[[epochs]]\nfrom_s = 0.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }]\n\
                 [[epochs]]\nfrom_s = 5.0\nedges = [{ from = 0, to = 1 }]\n",
            ),
            vec![
                "epochs.toml",
                "epochs[1] (from_s = 5): no directed spanning tree rooted at the leader (Assumption 2): agent(s) 2 cannot be reached",
            ],
        ),
        (
            root().join("scenarios/paper.toml"),
            topology(
                "edgeloss.toml",
                "agents = 1\n[[edges]]\nfrom = 0\nto = 1\nloss = -0.1\n",
            ),
            vec![
                "edgeloss.toml",
                "edges[0].loss must be in [0, 1] (got -0.1)",
            ],
        ),
    ];
    for (s, t, needles) in cases {
        let out = dir.path().join("never");
        let o = supervisor(&[
            "--in-process",
            "--topology",
            t.to_str().unwrap(),
            "--scenario",
            s.to_str().unwrap(),
            "--agent",
            "1",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{s:?} {t:?}: {}", stderr(&o));
        for n in needles {
            assert!(stderr(&o).contains(n), "{n:?} not in {}", stderr(&o));
        }
        assert!(!out.exists(), "{s:?} {t:?} wrote {out:?}");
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

/// Arguments of a multi-process run of `topology` for `duration_s` into `out`, isolated
/// with its own iceoryx2 prefix and root (under `root`) and run id `cli-<tag>`.
fn mp_args(topology: &str, duration_s: &str, out: &Path, tag: &str, root: &Path) -> Vec<String> {
    let mut a: Vec<String> = ["--topology", topology, "--duration-s", duration_s, "--out"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    a.push(out.display().to_string());
    a.extend(iox_args(tag, root));
    a
}

/// An isolated iceoryx2 prefix and root for one multi-process CLI run.
fn iox_args(tag: &str, root: &Path) -> Vec<String> {
    vec![
        "--iox-prefix".into(),
        format!("shoal_cli{}_{tag}_", std::process::id()),
        "--iox-root".into(),
        root.join("iox").display().to_string(),
        "--run-id".into(),
        format!("cli-{tag}"),
    ]
}

/// A run of `mp_args(…, tag, dir)` left nothing in /dev/shm and removed its iceoryx2 root.
fn assert_left_nothing(tag: &str, dir: &Path) {
    assert_eq!(
        shm_files(&format!("shoal_cli{}_{tag}_", std::process::id())),
        Vec::<String>::new()
    );
    assert!(!dir.join("iox").exists(), "the iceoryx2 root is left");
}

/// The `agent` binary is found beside the supervisor (the workspace build puts it there).
fn assert_agent_built() {
    let agent = Path::new(env!("CARGO_BIN_EXE_supervisor")).with_file_name("agent");
    assert!(
        agent.is_file(),
        "{} is missing: run the workspace's tests (cargo nextest run --workspace)",
        agent.display()
    );
}

#[test]
fn multi_process_run_writes_the_outputs_and_leaves_nothing_behind() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mp");
    let args = mp_args("topologies/chain.toml", "0.3", &out, "run", dir.path());
    let o = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("multi-process, run id cli-run"),
        "{}",
        stderr(&o)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["agents"].as_array().unwrap().len(), 5);
    assert!(out.join("weights/agent-5.wbar").is_file());
    assert_left_nothing("run", dir.path());
}

#[test]
fn a_missing_agent_binary_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--agent-bin",
        "/nonexistent/agent",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("/nonexistent/agent") && stderr(&o).contains("cargo build --release"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
}

#[test]
fn an_iceoryx2_root_too_long_for_its_sockets_is_refused_naming_it() {
    // A root and prefix of 73 bytes together: iceoryx2 would fail with a bare
    // `ResourceCreationFailed` when it creates the run's first event socket.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let root = std::path::Path::new("/tmp").join("r".repeat(57));
    assert_eq!(
        format!("{}/", root.display()).len() + "shoal_len_".len(),
        73
    );
    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--iox-root",
        root.to_str().unwrap(),
        "--iox-prefix",
        "shoal_len_",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&*root.display().to_string()) && stderr(&o).contains("72 bytes"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists() && !root.exists());
}

#[test]
fn sigint_and_sigterm_stop_every_agent_and_keep_the_outputs() {
    assert_agent_built();
    for (sig, code) in [("INT", 130), ("TERM", 143)] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sig");
        let tag = format!("sig{sig}");
        let args = mp_args("topologies/ring.toml", "300", &out, &tag, dir.path());
        let child = Command::new(env!("CARGO_BIN_EXE_supervisor"))
            .current_dir(root())
            .args(&args)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Wait for the five agents ...
        let run_id = format!("cli-{tag}");
        let agents = || -> usize {
            let o = Command::new("pgrep")
                .args(["-f", &format!("agent --id .*--run-id {run_id}")])
                .output()
                .unwrap();
            String::from_utf8_lossy(&o.stdout).lines().count()
        };
        let t0 = std::time::Instant::now();
        while agents() < 5 && t0.elapsed().as_secs() < 20 {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        // ... and for the first telemetry rows on disk (the recorder writes through a
        // 64 KiB buffer, so these are a few dozen steps in): a signal before step 0 would
        // rightly leave the header alone, and a loaded machine can take seconds to get there.
        common::wait_for_lines(&out.join("telemetry.csv"), 2, 60);
        Command::new("kill")
            .args([&format!("-{sig}"), &child.id().to_string()])
            .status()
            .unwrap();
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(code), "SIG{sig}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("stopped by SIG{sig}")),
            "{}",
            stderr(&o)
        );
        assert_eq!(agents(), 0, "SIG{sig}: agents still running");
        let telemetry = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
        assert!(telemetry.lines().count() > 1, "SIG{sig}: telemetry kept");
        assert!(!out.join("summary.json").exists());
        assert_eq!(
            shm_files(&format!("shoal_cli{}_{tag}_", std::process::id())),
            Vec::<String>::new()
        );
    }
}

#[test]
fn live_telemetry_reaches_an_outside_python_client() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live");
    let tag = "live";
    let mut args = mp_args("topologies/ring.toml", "120", &out, tag, dir.path());
    args.push("--quiet".into());
    let iox = iox_args(tag, dir.path());
    let sup = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .current_dir(root())
        .args(&args)
        .spawn()
        .unwrap();
    // The iceoryx2 Python package (installed by the README's test command) with this run's
    // prefix and root.
    let client = Command::new("python3")
        .current_dir(root())
        .args([
            "examples/live_telemetry.py",
            "cli-live",
            "--agent",
            "3",
            "--prefix",
            &iox[1],
            "--root",
            &iox[3],
        ])
        .output()
        .expect("python3 runs");
    Command::new("kill")
        .args(["-INT", &sup.id().to_string()])
        .status()
        .unwrap();
    let status = sup.wait_with_output().unwrap().status;
    let text = String::from_utf8_lossy(&client.stdout);
    assert!(
        client.status.success(),
        "client: {text}\n{}",
        String::from_utf8_lossy(&client.stderr)
    );
    // Five samples of agent 3, in learning mode, with increasing steps.
    let rows: Vec<&str> = text.lines().filter(|l| l.starts_with('(')).collect();
    assert_eq!(rows.len(), 5, "{text}");
    let steps: Vec<u64> = rows
        .iter()
        .map(|r| r[1..].split(',').next().unwrap().trim().parse().unwrap())
        .collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert!(rows.iter().all(|r| r.contains(", 3, 0, [")), "{text}");
    assert_eq!(status.code(), Some(130));
}

/// Learns for 0.5 s in-process and returns the weights directory.
fn learn_weights(dir: &Path) -> PathBuf {
    let out = dir.join("learn");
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
    out.join("weights")
}

#[test]
fn a_planned_kill_restarts_the_agent_and_reports_it() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path());
    let out = dir.path().join("kill");
    let mut args = mp_args("topologies/ring.toml", "0.5", &out, "kill", dir.path());
    args.extend(
        [
            "--mode",
            "recall",
            "--weights",
            w.to_str().unwrap(),
            "--kill",
            "3@0.2",
            "--rejoin-observer",
            "zero",
        ]
        .map(String::from),
    );
    let o = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("restart: agent 3 at t = 0.200 s (scheduled, 1 attempt(s)"),
        "{stdout}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let r = &summary["restarts"][0];
    assert_eq!(r["agent"], 3);
    assert_eq!(r["step"], 10);
    assert_eq!(r["reason"], "scheduled");
    assert_eq!(r["rejoin_observer"], "zero");
    assert!(r["downtime_wall_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(summary["agents"][2]["restarts"], 1);
    assert!(
        summary["agents"][2]["peak_error_after_rejoin_m"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    assert!(summary["agents"][0]["recovery_s"].is_null());
    assert_eq!(summary["recovery_threshold_m"], 0.05);
    // The restart is a message in the log.
    common::check_mcap(
        &out,
        &[
            "--log",
            "agent 3 restarted at t = 0.2 s (scheduled, attempt 1, observer from zero)",
        ],
    );
    // The run's faults are part of what it used.
    let resolved = std::fs::read_to_string(out.join("resolved.toml")).unwrap();
    assert!(resolved.contains("[faults]"), "{resolved}");
    assert_eq!(
        shm_files(&format!("shoal_cli{}_kill_", std::process::id())),
        Vec::<String>::new()
    );
}

#[test]
fn kills_with_unusable_weights_are_refused_before_the_run_starts() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path());
    let f = w.join("agent-3.wbar");
    let good = std::fs::read(&f).unwrap();
    let mut corrupt = good.clone();
    let mid = corrupt.len() / 2;
    corrupt[mid] ^= 0x55;
    // Agent 3's knowledge from an 8-point lattice.
    let mut k = shoal::model::weights::Knowledge::load(
        &w,
        3,
        &shoal::config::scenario::Scenario::paper().lattice,
    )
    .unwrap();
    k.lattice.points_per_axis = 8;
    k.weights.truncate(3 * 512);
    let other = k.to_bytes();
    let out = dir.path().join("never");
    let cases: [(&str, Vec<u8>, &str); 3] = [
        ("corrupt", corrupt, "checksum mismatch"),
        (
            "truncated",
            good[..good.len() / 3].to_vec(),
            "checksum mismatch",
        ),
        ("wrong lattice", other, "learned on lattice"),
    ];
    for (what, bytes, needle) in cases {
        std::fs::write(&f, &bytes).unwrap();
        for mode in ["learn", "recall"] {
            let mut args = mp_args("topologies/ring.toml", "0.5", &out, "badw", dir.path());
            args.extend(
                [
                    "--mode",
                    mode,
                    "--weights",
                    w.to_str().unwrap(),
                    "--kill",
                    "3@0.2",
                ]
                .map(String::from),
            );
            let o = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
            assert_eq!(o.status.code(), Some(2), "{what}, {mode}: {}", stderr(&o));
            assert!(
                stderr(&o).contains("agent-3.wbar") && stderr(&o).contains(needle),
                "{what}, {mode}: {}",
                stderr(&o)
            );
            assert!(!out.exists(), "{what}, {mode}: wrote {out:?}");
        }
    }
    // A kill needs weights at all, and must fit the run.
    for (kill, needle) in [
        ("3@0.2", "needs --weights"),
        ("9@0.2", "agents are 1..=5"),
        ("3@0.5", "not before the end of the run"),
        ("3", "expected AGENT@SECONDS"),
    ] {
        let o = supervisor(&[
            "--in-process",
            "--topology",
            "topologies/ring.toml",
            "--duration-s",
            "0.5",
            "--kill",
            kill,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{kill}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{kill}: {}", stderr(&o));
        assert!(!out.exists());
    }
    assert_eq!(
        shm_files(&format!("shoal_cli{}_badw_", std::process::id())),
        Vec::<String>::new()
    );
}

#[test]
fn a_learning_run_stopped_by_sigint_leaves_no_weights_or_all_of_them() {
    assert_agent_built();
    // SIGINT at different moments of a short learning run, the end included.
    for delay_ms in [150u64, 300, 450, 600, 750, 900] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("int");
        let tag = format!("int{delay_ms}");
        let args = mp_args("topologies/ring.toml", "0.3", &out, &tag, dir.path());
        let child = Command::new(env!("CARGO_BIN_EXE_supervisor"))
            .current_dir(root())
            .args(&args)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status()
            .unwrap();
        let o = child.wait_with_output().unwrap();
        let wdir = out.join("weights");
        assert!(
            !out.join("weights.partial").exists(),
            "{delay_ms} ms: staging left"
        );
        if o.status.success() {
            assert!(out.join("summary.json").is_file());
        } else {
            assert_eq!(o.status.code(), Some(130), "{delay_ms} ms: {}", stderr(&o));
        }
        if wdir.exists() {
            let spec = shoal::config::scenario::Scenario::paper().lattice;
            for i in 1..=5 {
                shoal::model::weights::Knowledge::load(&wdir, i, &spec)
                    .unwrap_or_else(|e| panic!("{delay_ms} ms: {e}"));
            }
        }
        assert_eq!(
            shm_files(&format!("shoal_cli{}_{tag}_", std::process::id())),
            Vec::<String>::new()
        );
    }
}

/// The figure files of a run directory: (name, bytes), sorted.
fn figure_files(out: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(out.join("figures"))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn every_run_writes_the_figures_and_a_report_and_plot_redraws_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "2",
        "--agent",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--progress-interval-s",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Not a terminal: plain progress lines, and one last line with the real-time factor.
    let err = stderr(&o);
    assert!(
        err.contains("supervisor: t = ") && err.contains("x real time, ETA"),
        "{err}"
    );
    assert!(err.contains("x real time)"), "{err}");
    let files = figure_files(&out);
    let names: Vec<&str> = files.iter().map(|(n, _)| n.as_str()).collect();
    for stem in [
        "estimator",
        "tracking",
        "formation",
        "weights_norm",
        "weights_agent3",
        "approximation_agent3",
        "tracking_error",
    ] {
        for ext in ["png", "svg"] {
            assert!(
                names.contains(&format!("{stem}.{ext}").as_str()),
                "{stem}.{ext} in {names:?}"
            );
        }
    }
    assert_eq!(files.len(), 15, "{names:?}");
    for (name, bytes) in &files {
        assert!(bytes.len() > 20_000, "{name}: only {} bytes", bytes.len());
        if name.ends_with(".gif") {
            // The animation (its frames are checked in shoal::output::figures::animation): a GIF of
            // 640 × 640 pixels.
            assert_eq!(name, "formation.gif");
            assert_eq!(&bytes[..6], b"GIF89a", "{name}");
            let size = |i: usize| u16::from_le_bytes([bytes[i], bytes[i + 1]]);
            assert_eq!((size(6), size(8)), (640, 640), "{name}");
        } else if name.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{name}");
            let width = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
            assert!(width >= 1000, "{name}: {width} px wide");
        } else {
            let text = String::from_utf8_lossy(bytes);
            assert!(text.starts_with("<svg") && text.contains("<text"), "{name}");
            assert!(
                text.contains("t (s)") || text.contains("x (m)"),
                "{name}: axis labels"
            );
        }
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "| mode | learn |",
        "## Metrics",
        "![estimator](figures/estimator.png)",
        "![formation (animation)](figures/formation.gif)",
        "Model decisions that apply",
        "degrees",
    ] {
        assert!(report.contains(needle), "{needle:?} not in report.md");
    }
    // `plot` draws the same files again, byte for byte.
    std::fs::remove_dir_all(out.join("figures")).unwrap();
    let o = supervisor(&["plot", out.to_str().unwrap(), "--agent", "3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        figure_files(&out) == files,
        "plot differs from the run's figures"
    );
}

#[test]
fn plot_and_compare_refuse_what_is_not_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let o = supervisor(&["plot", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("not a shoal run directory (it has no resolved.toml)"),
        "{}",
        stderr(&o)
    );
    let o = supervisor(&["plot", "/nonexistent/run"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no such directory"), "{}", stderr(&o));
    // A run directory whose telemetry is damaged: named with the line.
    let out = dir.path().join("run");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "0.2",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = supervisor(&["plot", out.to_str().unwrap(), "--agent", "7"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("--agent 7 is not an agent"),
        "{}",
        stderr(&o)
    );
    let t = out.join("telemetry.csv");
    let text = std::fs::read_to_string(&t).unwrap();
    std::fs::write(&t, text.replacen("\n0.02,", "\n0.02x,", 1)).unwrap();
    let o = supervisor(&["plot", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("telemetry.csv: line") && stderr(&o).contains("not a number"),
        "{}",
        stderr(&o)
    );
    let o = supervisor(&[
        "compare",
        out.to_str().unwrap(),
        dir.path().to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn compare_overlays_a_learning_and_a_recall_run() {
    let dir = tempfile::tempdir().unwrap();
    let w = learn_weights(dir.path());
    let learn = dir.path().join("learn");
    let recall = dir.path().join("recall");
    let o = supervisor(&[
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "0.5",
        "--mode",
        "recall",
        "--weights",
        w.to_str().unwrap(),
        "--out",
        recall.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = supervisor(&["compare", learn.to_str().unwrap(), recall.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("tracking_rms_m L / R"), "{stdout}");
    assert_eq!(
        stdout
            .lines()
            .filter(|l| l.trim_start().starts_with(char::is_numeric))
            .count(),
        5,
        "{stdout}"
    );
    assert!(
        stdout.contains("(learn)") && stdout.contains("(recall)"),
        "{stdout}"
    );
    for ext in ["png", "svg"] {
        let f = recall.join(format!("figures/compare_tracking_error.{ext}"));
        assert!(std::fs::metadata(&f).unwrap().len() > 20_000, "{f:?}");
    }
}

#[test]
fn a_malformed_number_for_any_option_names_the_option_and_the_rule() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let o_str = out.to_str().unwrap();
    let cases: &[(&str, &str, &str)] = &[
        ("--duration-s", "-5", "must be > 0"),
        ("--duration-s", "abc", "must be a number > 0"),
        ("--duration-s", "inf", "must be > 0 and finite"),
        ("--step-timeout-s", "0", "must be > 0"),
        ("--step-timeout-s", "-1", "must be > 0"),
        ("--restart-window-s", "-60", "must be > 0"),
        ("--progress-interval-s", "-1", "must be >= 0"),
        ("--max-restarts", "-1", "must be a whole number >= 0"),
        ("--max-restarts", "2.5", "must be a whole number >= 0"),
        ("--agent", "0", "must be an agent id"),
        ("--agent", "-3", "must be an agent id"),
        ("--kill", "3@-1", "must be >= 0"),
        ("--kill", "x@1", "is not a whole number"),
    ];
    for &(opt, value, rule) in cases {
        // Both spellings: `--opt value` (a negative value is a value, not an option) and
        // `--opt=value`.
        for args in [
            vec![
                "--topology",
                "topologies/ring.toml",
                "--out",
                o_str,
                opt,
                value,
            ],
            vec![
                "--topology",
                "topologies/ring.toml",
                "--out",
                o_str,
                &format!("{opt}={value}"),
            ],
        ] {
            let o = supervisor(&args);
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
            assert!(
                e.contains(opt.trim_start_matches('-')) && e.contains(rule) && e.contains(value),
                "{args:?}: {e}"
            );
            assert!(!out.exists(), "{args:?} wrote {out:?}");
        }
    }
}

#[test]
fn a_killed_supervisor_takes_its_agents_with_it_and_the_next_run_starts_cleanly() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let tag = "sup9";
    let run_id = format!("cli-{tag}");
    let agents = || -> usize {
        let o = Command::new("pgrep")
            .args(["-f", &format!("agent --id .*--run-id {run_id}")])
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout).lines().count()
    };
    let out = dir.path().join("first");
    let mut child = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .current_dir(root())
        .args(mp_args(
            "topologies/ring.toml",
            "300",
            &out,
            tag,
            dir.path(),
        ))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !(agents() == 5
        && std::fs::metadata(out.join("telemetry.csv")).is_ok_and(|m| m.len() > 70_000))
    {
        assert!(t0.elapsed().as_secs() < 30, "the run never got going");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    let killed = std::time::Instant::now();
    child.wait().unwrap();
    while agents() > 0 && killed.elapsed() < std::time::Duration::from_secs(5) {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let gone = killed.elapsed();
    assert_eq!(agents(), 0, "agents outlived their supervisor by 5 s");
    assert!(
        gone <= std::time::Duration::from_secs(1),
        "the agents took {gone:?} to follow their supervisor"
    );
    // The next run with the same prefix, root and run id starts cleanly and, done, leaves
    // nothing behind.
    let again = dir.path().join("second");
    let o = supervisor(
        &mp_args("topologies/ring.toml", "0.3", &again, tag, dir.path())
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(again.join("summary.json").is_file());
    assert_left_nothing(tag, dir.path());
}

#[test]
fn a_run_over_an_imperfect_channel_draws_the_links_figure_and_reports_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let paper = std::fs::read_to_string(root().join("scenarios/paper.toml")).unwrap();
    let s = dir.path().join("world.toml");
    let text = paper
        .replacen("[channel]\n", "[channel]\ndelay_s = 0.1\nloss = 0.3\n", 1)
        .replacen("current_m_s = [0.0, 0.0]", "current_m_s = [0.2, 0.1]", 1);
    std::fs::write(&s, text).unwrap();
    let out = dir.path().join("out");
    let o = supervisor(&[
        "--in-process",
        "--quiet",
        "--topology",
        "topologies/switching.toml",
        "--scenario",
        s.to_str().unwrap(),
        "--duration-s",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    for f in ["links.csv", "figures/links.png", "figures/links.svg"] {
        assert!(out.join(f).is_file(), "no {f}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "| channel (every edge) | delay 0.1 s, loss 0.3 |",
        "| switching graph | 3 epochs from t = 0, 10, 12 s; jointly connected over 4 s |",
        "current [0.2, 0.1] m/s",
        "B13:",
        "B14:",
        "![links](figures/links.png)",
    ] {
        assert!(report.contains(needle), "{needle:?} not in\n{report}");
    }
    // The ideal channel writes neither.
    let ideal = dir.path().join("ideal");
    let o = supervisor(&[
        "--in-process",
        "--quiet",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        "0.5",
        "--out",
        ideal.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!ideal.join("links.csv").exists() && !ideal.join("figures/links.png").exists());
    let report = std::fs::read_to_string(ideal.join("report.md")).unwrap();
    assert!(
        report.contains("ideal (no delay, every step, no loss)"),
        "{report}"
    );
    assert!(!report.contains("B13:"), "{report}");
}

/// An option of a feature this build lacks is refused with exit 2, naming the feature and
/// the command that builds it, before anything is written; in a build with the feature the
/// option is taken (and its own bad input refused as such).
#[test]
fn options_of_features_this_build_lacks_are_refused_naming_the_build_command() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let hosts = dir.path().join("no-such-hosts.toml");
    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--hosts",
        hosts.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let refusal = "--hosts needs the 'hosts' feature, which this build does not have: cargo build --release --features hosts";
    if cfg!(feature = "hosts") {
        assert!(
            !err.contains(refusal) && err.contains("no-such-hosts.toml"),
            "{err}"
        );
    } else {
        assert!(err.contains(refusal), "{err}");
    }
    assert!(!out.exists(), "the output directory was made");

    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--in-process",
        "--duration-s",
        "0.1",
        "--foxglove",
        "192.0.2.1:8765",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    let err = stderr(&o);
    let refusal = "--foxglove needs the 'live' feature, which this build does not have: cargo build --release --features live";
    if cfg!(feature = "live") {
        // 192.0.2.1 (TEST-NET-1) is no address of this machine: refused as a bad address.
        assert!(
            !err.contains(refusal) && err.contains("--foxglove 192.0.2.1:8765"),
            "{err}"
        );
    } else {
        assert!(err.contains(refusal), "{err}");
    }
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!out.exists(), "the output directory was made");

    // `--ros2` with no zenoh router at the endpoint (port 1 of loopback: nothing listens).
    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--in-process",
        "--duration-s",
        "0.1",
        "--ros2",
        "--ros2-router",
        "tcp/127.0.0.1:1",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    let err = stderr(&o);
    let refusal = "--ros2 needs the 'ros2' feature, which this build does not have: cargo build --release --features ros2";
    if cfg!(feature = "ros2") {
        assert!(
            !err.contains(refusal)
                && err.contains("--ros2: no zenoh router reachable at tcp/127.0.0.1:1"),
            "{err}"
        );
    } else {
        assert!(err.contains(refusal), "{err}");
    }
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!out.exists(), "the output directory was made");
}
