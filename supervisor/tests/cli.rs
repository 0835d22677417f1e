//! The `supervisor` binary: exit codes, error messages and outputs.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use shoal_test_support::cli::{self, Args, assert_agent_built};
use shoal_test_support::{
    SIGINT, SIGTERM, check_mcap, iox_root_leftovers, root, signal, stderr, summary_json,
    supervisor, supervisor_command, wait_for_lines,
};

/// Test group of the iceoryx2 environments of this file's runs.
const GROUP: &str = "cli";

/// A multi-process run of `topology` for `duration_s` into `out`, isolated with its own
/// iceoryx2 prefix and root (under `dir`) and run id `cli-<tag>`.
fn mp_args(topology: &str, duration_s: &str, out: &Path, tag: &str, dir: &Path) -> Args {
    Args::new(topology, out)
        .duration_s(duration_s)
        .iox(GROUP, tag, dir)
}

/// A run of `mp_args(…, tag, dir)` left nothing in /dev/shm and removed its iceoryx2 root.
fn assert_left_nothing(tag: &str, dir: &Path) {
    cli::assert_left_nothing(GROUP, tag);
    assert!(!dir.join("iox").exists(), "the iceoryx2 root is left");
}

/// `args` (`what` in a failure) make the supervisor exit 2 naming each of `needles`, and
/// write nothing into `out`.
fn assert_refused(what: &str, args: &Args, needles: &[&str], out: &Path) {
    let args = args.to_vec();
    let o = supervisor(&args);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{what}: {args:?}: {e}");
    for n in needles {
        assert!(e.contains(n), "{what}: {args:?}: {n:?} not in {e}");
    }
    assert!(!out.exists(), "{what}: {args:?} wrote {out:?}");
}

/// scenarios/paper.toml with the first of each `from` replaced by its `to`, written to
/// `dir/NAME`.
fn paper_with(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(root().join("scenarios/paper.toml")).unwrap();
    for (from, to) in edits {
        assert!(
            text.contains(from),
            "{from:?} is not in scenarios/paper.toml"
        );
        text = text.replacen(from, to, 1);
    }
    let f = dir.join(name);
    std::fs::write(&f, text).unwrap();
    f
}

/// The number of running `agent` processes of run `run_id`.
fn agents_running(run_id: &str) -> usize {
    let o = Command::new("pgrep")
        .args(["-f", &format!("agent --id .*--run-id {run_id}")])
        .output()
        .unwrap();
    String::from_utf8_lossy(&o.stdout).lines().count()
}

#[test]
fn a_short_learning_run_writes_every_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = Args::ring(&out)
        .duration_s("0.5")
        .in_process()
        .quiet()
        .output();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        o.stdout.is_empty() && o.stderr.is_empty(),
        "--quiet prints nothing"
    );
    let summary = summary_json(&out);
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
    let weights = out.join("weights");
    let o = Args::ring(&rec)
        .duration_s("0.5")
        .in_process()
        .with(&["--mode", "recall", "--weights", weights.to_str().unwrap()])
        .output();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("tracking_rms_m"));
}

#[test]
fn bad_topologies_exit_2_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let split = dir.path().join("split.toml");
    std::fs::write(
        &split,
        "agents = 5\n[[edges]]\nfrom = 0\nto = 1\n[[edges]]\nfrom = 1\nto = 2\n",
    )
    .unwrap();
    let huge = paper_with(
        dir.path(),
        "huge.toml",
        &[("points_per_axis = 16", "points_per_axis = 64")],
    );
    let out = dir.path().join("never");
    let cases: [(Args, &[&str]); 4] = [
        (
            Args::new("ring:5000", &out).with(&["--scenario", huge.to_str().unwrap()]),
            &[
                "too large: 5000 agents",
                "58.6 GiB of RBF weights, over shoal's limit of 16 GiB",
            ],
        ),
        (
            Args::new("ring:1000000", &out),
            &["ring:1000000", "1..=10000"],
        ),
        (
            Args::new(split.to_str().unwrap(), &out),
            &["split.toml", "agent(s) 3, 4, 5 cannot be reached"],
        ),
        (
            Args::new("topologies/nope.toml", &out),
            &["topologies/nope.toml", "cannot read topology"],
        ),
    ];
    for (args, needles) in cases {
        assert_refused("topology", &args.in_process(), needles, &out);
    }
}

#[test]
fn bad_scenarios_weights_and_options_exit_2_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let bad = paper_with(
        dir.path(),
        "bad.toml",
        &[("mass_kg = 20.0", "mass_kg = -3.0")],
    );
    let out = dir.path().join("never");
    let no_weights = dir.path().to_str().unwrap();
    let cases: [(&[&str], &[&str]); 4] = [
        (
            &["--scenario", bad.to_str().unwrap()],
            &[
                "bad.toml",
                "vehicles[2].mass_kg must be > 0 and finite (got -3)",
            ],
        ),
        (
            &["--mode", "recall", "--weights", no_weights],
            &["agent-1.wbar", "no weights file for agent 1"],
        ),
        (
            &["--duration-s=-1"],
            &["--duration-s", "must be > 0 and finite (got -1)"],
        ),
        (
            &["--agent", "6"],
            &["--agent 6 is not an agent of topologies/ring.toml"],
        ),
    ];
    for (extra, needles) in cases {
        let args = Args::ring(&out).in_process().with(extra);
        assert_refused("option", &args, needles, &out);
    }
}

/// paper.toml with `table_and_keys` (`[table]` then `key = value` lines): the keys go in as
/// the table's first lines, each replacing the key's line of paper.toml if it has one;
/// written to `dir/NAME`.
fn paper_with_keys(dir: &Path, name: &str, table_and_keys: &str) -> PathBuf {
    let paper = std::fs::read_to_string(root().join("scenarios/paper.toml")).unwrap();
    let (table, keys) = table_and_keys.split_once('\n').unwrap();
    let mut text = paper.replacen(&format!("{table}\n"), &format!("{table_and_keys}\n"), 1);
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
    let f = dir.join(name);
    std::fs::write(&f, text).unwrap();
    f
}

/// The in-process run of scenario `s` on topology `t` (agent 1's figures) is refused naming
/// each of `needles`, and writes nothing.
fn assert_scenario_refused(dir: &Path, s: &Path, t: &Path, needles: &[&str]) {
    let out = dir.join("never");
    let args = Args::new(t.to_str().unwrap(), &out).in_process().with(&[
        "--scenario",
        s.to_str().unwrap(),
        "--agent",
        "1",
    ]);
    assert_refused(&format!("{s:?} {t:?}"), &args, needles, &out);
}

#[test]
fn bad_channel_and_environment_values_exit_2_naming_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let ring = root().join("topologies/ring.toml");
    let cases: [(&str, &str, &[&str]); 7] = [
        (
            "delay.toml",
            "[channel]\ndelay_s = -0.5",
            &[
                "delay.toml",
                "channel.delay_s must be >= 0 and finite (got -0.5)",
            ],
        ),
        (
            "loss.toml",
            "[channel]\nloss = 1.5",
            &["loss.toml", "channel.loss must be in [0, 1] (got 1.5)"],
        ),
        (
            "current.toml",
            "[environment]\ncurrent_m_s = [nan, 0.0]",
            &[
                "current.toml",
                "environment.current_m_s[0] must be finite (got NaN)",
            ],
        ),
        (
            "noise.toml",
            "[environment]\nnu_noise_std = [0.1, -0.1, 0.0]",
            &["environment.nu_noise_std[1] must be >= 0 and finite (got -0.1)"],
        ),
        (
            "modem.toml",
            "[channel]\nmodel = \"acoustic\"\nbitrate_bps = 1000\nperiod_s = 1.0",
            &[
                "modem.toml",
                "edges[0] (0 -> 1): period_s = 1 is below the transmission time of one message, 2.688 s",
            ],
        ),
        (
            "nobitrate.toml",
            "[channel]\nmodel = \"acoustic\"",
            &["model = \"acoustic\" needs bitrate_bps"],
        ),
        (
            "period.toml",
            "[channel]\nperiod_s = 0.03",
            &["period_s must be a whole number of steps of dt_s = 0.02 (got 0.03)"],
        ),
    ];
    for (name, keys, needles) in cases {
        let s = paper_with_keys(dir.path(), name, keys);
        assert_scenario_refused(dir.path(), &s, &ring, needles);
    }
}

#[test]
fn bad_medium_and_modem_values_exit_2_naming_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let ring = root().join("topologies/ring.toml");
    let shared = "[channel]\nmedium = \"shared\"\nbitrate_bps = 5000\nperiod_s = 2.0\n";
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "capture.toml",
            "[channel]\ncapture_db = 6.0".into(),
            vec![
                "capture.toml",
                "channel.capture_db is a key of the shared medium: it needs channel.medium = \"shared\"",
            ],
        ),
        (
            "frame.toml",
            shared.to_string(),
            vec![
                "frame.toml",
                "channel.mac = \"tdma\": the frame of 6 slots",
                "is 4.4256 s, longer than period_s = 2",
            ],
        ),
        (
            "mac.toml",
            format!("{shared}mac = \"csma\""),
            vec!["mac.toml", "csma", "tdma", "aloha"],
        ),
        (
            "encoding.toml",
            "[channel]\nencoding = \"q8\"".into(),
            vec!["encoding.toml", "q8", "f64", "q16"],
        ),
        (
            "bitrate.toml",
            format!("{shared}bitrate_bps = -5.0").replace("bitrate_bps = 5000\n", ""),
            vec!["bitrate.toml", "channel.bitrate_bps must be > 0"],
        ),
        (
            "silence.toml",
            "[channel]\nmax_silence_s = 4.0".into(),
            vec![
                "silence.toml",
                "channel.max_silence_s = 4 needs channel.event_threshold",
            ],
        ),
        (
            "sharedloss.toml",
            format!("{shared}loss = 0.1"),
            vec![
                "sharedloss.toml",
                "channel.loss does not go with channel.medium = \"shared\"",
            ],
        ),
        (
            "spreading.toml",
            format!("{shared}encoding = \"q16\"\nguard_s = 0.1\nspreading = 3.0"),
            vec!["channel.spreading must be in [1, 2] (got 3)"],
        ),
    ];
    for (name, keys, needles) in &cases {
        let s = paper_with_keys(dir.path(), name, keys);
        assert_scenario_refused(dir.path(), &s, &ring, needles);
    }
    // A modem key on an edge: a vehicle has one modem.
    let t = dir.path().join("edgemodem.toml");
    std::fs::write(
        &t,
        "agents = 1\n[[edges]]\nfrom = 0\nto = 1\nencoding = \"q16\"\n",
    )
    .unwrap();
    assert_scenario_refused(
        dir.path(),
        &root().join("scenarios/paper.toml"),
        &t,
        &[
            "edgemodem.toml",
            "`encoding` is a key of the scenario's [channel] only",
        ],
    );
}

#[test]
fn bad_epoch_and_edge_values_exit_2_naming_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let paper = root().join("scenarios/paper.toml");
    let cases: [(&str, &str, &[&str]); 2] = [
        (
            "epochs.toml",
            "agents = 2\n[[epochs]]\nfrom_s = 0.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }]\n\
             [[epochs]]\nfrom_s = 5.0\nedges = [{ from = 0, to = 1 }]\n",
            &[
                "epochs.toml",
                "epochs[1] (from_s = 5): no directed spanning tree rooted at the leader (Assumption 2): agent(s) 2 cannot be reached",
            ],
        ),
        (
            "edgeloss.toml",
            "agents = 1\n[[edges]]\nfrom = 0\nto = 1\nloss = -0.1\n",
            &[
                "edgeloss.toml",
                "edges[0].loss must be in [0, 1] (got -0.1)",
            ],
        ),
    ];
    for (name, text, needles) in cases {
        let t = dir.path().join(name);
        std::fs::write(&t, text).unwrap();
        assert_scenario_refused(dir.path(), &paper, &t, needles);
    }
}

#[test]
fn divergence_exits_3_naming_agent_time_and_quantity() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ung");
    let o = Args::ring(&out)
        .duration_s("2")
        .in_process()
        .with(&["--scenario", "scenarios/paper-unguarded.toml"])
        .output();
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

#[test]
fn multi_process_run_writes_the_outputs_and_leaves_nothing_behind() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mp");
    let o = mp_args("topologies/chain.toml", "0.3", &out, "run", dir.path()).output();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("multi-process, run id cli-run"),
        "{}",
        stderr(&o)
    );
    let summary = summary_json(&out);
    assert_eq!(summary["agents"].as_array().unwrap().len(), 5);
    assert!(out.join("weights/agent-5.wbar").is_file());
    assert_left_nothing("run", dir.path());
}

#[test]
fn a_missing_agent_binary_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let args = Args::ring(&out).with(&["--agent-bin", "/nonexistent/agent"]);
    assert_refused(
        "agent",
        &args,
        &["/nonexistent/agent", "cargo build --release"],
        &out,
    );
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
    let root_str = root.to_str().unwrap();
    let args = Args::ring(&out).with(&["--iox-root", root_str, "--iox-prefix", "shoal_len_"]);
    assert_refused("root", &args, &[root_str, "72 bytes"], &out);
    assert!(!root.exists());
}

#[test]
fn sigint_and_sigterm_stop_every_agent_and_keep_the_outputs() {
    assert_agent_built();
    for (sig, name, code) in [(SIGINT, "INT", 130), (SIGTERM, "TERM", 143)] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sig");
        let tag = format!("sig{name}");
        let child = mp_args("topologies/ring.toml", "300", &out, &tag, dir.path()).spawn();
        // Wait for the five agents ...
        let run_id = format!("cli-{tag}");
        let t0 = Instant::now();
        while agents_running(&run_id) < 5 && t0.elapsed().as_secs() < 20 {
            std::thread::sleep(Duration::from_millis(50));
        }
        // ... and for the first telemetry rows on disk (the recorder writes through a
        // 64 KiB buffer, so these are a few dozen steps in): a signal before step 0 would
        // rightly leave the header alone, and a loaded machine can take seconds to get there.
        wait_for_lines(&out.join("telemetry.csv"), 2, 60);
        assert!(signal(child.id(), sig), "SIG{name}");
        let o = child.wait_with_output().unwrap();
        assert_eq!(o.status.code(), Some(code), "SIG{name}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(&format!("stopped by SIG{name}")),
            "{}",
            stderr(&o)
        );
        assert_eq!(
            agents_running(&run_id),
            0,
            "SIG{name}: agents still running"
        );
        let telemetry = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
        assert!(telemetry.lines().count() > 1, "SIG{name}: telemetry kept");
        assert!(!out.join("summary.json").exists());
        cli::assert_left_nothing(GROUP, &tag);
    }
}

#[test]
fn live_telemetry_reaches_an_outside_python_client() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live");
    let tag = "live";
    let sup = mp_args("topologies/ring.toml", "120", &out, tag, dir.path())
        .quiet()
        .spawn();
    // The iceoryx2 Python package (installed by the README's test command) with this run's
    // prefix and root.
    let iox = cli::iox_args(GROUP, tag, dir.path());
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
    assert!(signal(sup.id(), SIGINT), "SIGINT");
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

#[test]
fn a_planned_kill_restarts_the_agent_and_reports_it() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(dir.path(), "0.5");
    let out = dir.path().join("kill");
    let o = mp_args("topologies/ring.toml", "0.5", &out, "kill", dir.path())
        .with(&[
            "--mode",
            "recall",
            "--weights",
            w.to_str().unwrap(),
            "--kill",
            "3@0.2",
            "--rejoin-observer",
            "zero",
        ])
        .output();
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("restart: agent 3 at t = 0.200 s (scheduled, 1 attempt(s)"),
        "{stdout}"
    );
    let summary = summary_json(&out);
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
    check_mcap(
        &out,
        &[
            "--log",
            "agent 3 restarted at t = 0.2 s (scheduled, attempt 1, observer from zero)",
        ],
    );
    // The run's faults are part of what it used.
    let resolved = std::fs::read_to_string(out.join("resolved.toml")).unwrap();
    assert!(resolved.contains("[faults]"), "{resolved}");
    cli::assert_left_nothing(GROUP, "kill");
}

#[test]
fn kills_with_unusable_weights_are_refused_before_the_run_starts() {
    let dir = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(dir.path(), "0.5");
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
            let args = mp_args("topologies/ring.toml", "0.5", &out, "badw", dir.path()).with(&[
                "--mode",
                mode,
                "--weights",
                w.to_str().unwrap(),
                "--kill",
                "3@0.2",
            ]);
            assert_refused(
                &format!("{what}, {mode}"),
                &args,
                &["agent-3.wbar", needle],
                &out,
            );
        }
    }
    // A kill needs weights at all, and must fit the run.
    for (kill, needle) in [
        ("3@0.2", "needs --weights"),
        ("9@0.2", "agents are 1..=5"),
        ("3@0.5", "not before the end of the run"),
        ("3", "expected AGENT@SECONDS"),
    ] {
        let args = Args::ring(&out)
            .duration_s("0.5")
            .in_process()
            .with(&["--kill", kill]);
        assert_refused(kill, &args, &[needle], &out);
    }
    cli::assert_left_nothing(GROUP, "badw");
}

#[test]
fn a_learning_run_stopped_by_sigint_leaves_no_weights_or_all_of_them() {
    assert_agent_built();
    // SIGINT at different moments of a short learning run, the end included.
    for delay_ms in [150u64, 300, 450, 600, 750, 900] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("int");
        let tag = format!("int{delay_ms}");
        let child = supervisor_command()
            .args(mp_args("topologies/ring.toml", "0.3", &out, &tag, dir.path()).to_vec())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(delay_ms));
        // The run may be over already: whatever the signal finds.
        signal(child.id(), SIGINT);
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
        cli::assert_left_nothing(GROUP, &tag);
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
    let o = Args::ring(&out)
        .duration_s("2")
        .in_process()
        .with(&["--agent", "3", "--progress-interval-s", "0"])
        .output();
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
    Args::ring(&out)
        .duration_s("0.2")
        .in_process()
        .quiet()
        .succeed();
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
    let w = cli::learn_weights(dir.path(), "0.5");
    let learn = dir.path().join("learn");
    let recall = dir.path().join("recall");
    Args::ring(&recall)
        .duration_s("0.5")
        .in_process()
        .with(&["--mode", "recall", "--weights", w.to_str().unwrap()])
        .quiet()
        .succeed();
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
            Args::ring(&out).with(&[opt, value]),
            Args::ring(&out).with(&[format!("{opt}={value}")]),
        ] {
            let needles = [opt.trim_start_matches('-'), rule, value];
            assert_refused(opt, &args, &needles, &out);
        }
    }
}

#[test]
fn a_killed_supervisor_takes_its_agents_with_it_and_the_next_run_starts_cleanly() {
    assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let tag = "sup9";
    let run_id = format!("cli-{tag}");
    let agents = || agents_running(&run_id);
    let out = dir.path().join("first");
    let mut child = supervisor_command()
        .args(mp_args("topologies/ring.toml", "300", &out, tag, dir.path()).to_vec())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while !(agents() == 5
        && std::fs::metadata(out.join("telemetry.csv")).is_ok_and(|m| m.len() > 70_000))
    {
        assert!(t0.elapsed().as_secs() < 30, "the run never got going");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    let killed = Instant::now();
    child.wait().unwrap();
    while agents() > 0 && killed.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let gone = killed.elapsed();
    assert_eq!(agents(), 0, "agents outlived their supervisor by 5 s");
    assert!(
        gone <= Duration::from_secs(1),
        "the agents took {gone:?} to follow their supervisor"
    );
    // The next run with the same prefix, root and run id starts cleanly and, done, leaves
    // nothing behind: nothing in /dev/shm, nothing of the killed run's in the iceoryx2 root
    // (the root itself was there before the run, which keeps it).
    let again = dir.path().join("second");
    mp_args("topologies/ring.toml", "0.3", &again, tag, dir.path()).succeed();
    assert!(again.join("summary.json").is_file());
    cli::assert_left_nothing(GROUP, tag);
    assert_eq!(
        iox_root_leftovers(&dir.path().join("iox")),
        Vec::<String>::new()
    );
}

#[test]
fn a_run_over_an_imperfect_channel_draws_the_links_figure_and_reports_the_world() {
    let dir = tempfile::tempdir().unwrap();
    let s = paper_with(
        dir.path(),
        "world.toml",
        &[
            ("[channel]\n", "[channel]\ndelay_s = 0.1\nloss = 0.3\n"),
            ("current_m_s = [0.0, 0.0]", "current_m_s = [0.2, 0.1]"),
        ],
    );
    let out = dir.path().join("out");
    let o = Args::new("topologies/switching.toml", &out)
        .duration_s("2")
        .in_process()
        .quiet()
        .with(&["--scenario", s.to_str().unwrap()])
        .output();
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
    let o = Args::ring(&ideal)
        .duration_s("0.5")
        .in_process()
        .quiet()
        .output();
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
    // (option, its arguments, the feature, built with it, what a build with it says).
    let cases: [(&str, Args, &str, bool, &str); 3] = [
        (
            "--hosts",
            Args::ring(&out).with(&["--hosts", hosts.to_str().unwrap()]),
            "hosts",
            cfg!(feature = "hosts"),
            "no-such-hosts.toml",
        ),
        // 192.0.2.1 (TEST-NET-1) is no address of this machine: refused as a bad address.
        (
            "--foxglove",
            Args::ring(&out)
                .in_process()
                .duration_s("0.1")
                .with(&["--foxglove", "192.0.2.1:8765"]),
            "live",
            cfg!(feature = "live"),
            "--foxglove 192.0.2.1:8765",
        ),
        // `--ros2` with no zenoh router at the endpoint (port 1 of loopback: nothing listens).
        (
            "--ros2",
            Args::ring(&out).in_process().duration_s("0.1").with(&[
                "--ros2",
                "--ros2-router",
                "tcp/127.0.0.1:1",
            ]),
            "ros2",
            cfg!(feature = "ros2"),
            "--ros2: no zenoh router reachable at tcp/127.0.0.1:1",
        ),
    ];
    for (option, args, feature, built, taken) in cases {
        let o = args.quiet().output();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{option}: {err}");
        let refusal = format!(
            "{option} needs the '{feature}' feature, which this build does not have: cargo build --release --features {feature}"
        );
        if built {
            assert!(!err.contains(&refusal) && err.contains(taken), "{err}");
        } else {
            assert!(err.contains(&refusal), "{err}");
        }
        assert!(!out.exists(), "{option}: the output directory was made");
    }
}
