//! What a new user gives the `supervisor` besides a scenario file: `--seed`, `--set`, the
//! options of features the build lacks, an iceoryx2 root of their own.

use shoal_test_support::cli::{self, iox_prefix, run_args};
use shoal_test_support::{root, shm_files, stderr, summary_json, supervisor_command};

#[test]
fn seed_and_set_change_the_run_as_the_scenario_keys_do() {
    let dir = tempfile::tempdir().unwrap();
    let acoustic = ["--in-process", "--scenario", "scenarios/acoustic.toml"];
    let run = |extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let all: Vec<&str> = acoustic.iter().chain(extra).copied().collect();
        let o = cli::run(&all, "2", &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        summary_json(&out)
    };
    let given = run(&["--seed", "3", "--set", "channel.loss=0.3"], "given");
    // The same keys written into the scenario file.
    let text = std::fs::read_to_string(root().join("scenarios/acoustic.toml")).unwrap();
    let mut doc: toml::Table = toml::from_str(&text).unwrap();
    doc.insert("seed".into(), toml::Value::Integer(3));
    doc["channel"]
        .as_table_mut()
        .unwrap()
        .insert("loss".into(), toml::Value::Float(0.3));
    let file = dir.path().join("acoustic-3.toml");
    std::fs::write(&file, toml::to_string(&doc).unwrap()).unwrap();
    let out = dir.path().join("file");
    let o = cli::run(
        &["--in-process", "--scenario", file.to_str().unwrap()],
        "2",
        &out,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let written = summary_json(&out);
    assert_eq!(given["seed"], 3);
    assert_eq!(given["final_state_sha256"], written["final_state_sha256"]);
    // And they change the run.
    let plain = run(&[], "plain");
    assert_ne!(plain["final_state_sha256"], given["final_state_sha256"]);
    let lost = |s: &serde_json::Value| -> u64 {
        s["links"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| l["lost"].as_u64().unwrap())
            .sum()
    };
    assert!(lost(&given) > lost(&plain), "loss 0.3 loses more messages");
}

#[test]
fn a_bad_set_or_seed_is_refused_naming_key_and_value() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    for (extra, want) in [
        (
            &["--set", "channel.loss=abc"][..],
            "set channel.loss = abc: not a valid scenario key or value",
        ),
        (&["--set", "chanel.loss=0.3"], "unknown field `chanel`"),
        (&["--set", "channel.loss=2.0"], "channel.loss"),
        (
            &["--set", "vehicles[9].mass_kg=20"],
            "`vehicles` has 5 entries, no [9]",
        ),
        (&["--set", "channel.loss"], "is not KEY=VALUE"),
        (&["--seed", "-1"], "must be a whole number"),
    ] {
        let mut all = vec!["--in-process"];
        all.extend(extra);
        let o = cli::run(&all, "1", &out);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(want), "{extra:?}: {}", stderr(&o));
        assert!(!out.exists(), "{extra:?}: nothing written");
    }
}

#[test]
fn an_option_of_a_missing_feature_names_the_feature_whatever_else_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let cases: &[(&[&str], &str, bool)] = &[
        (&["--key-file", "k"], "hosts", shoal::features::HOSTS),
        (&["--encrypt"], "hosts", shoal::features::HOSTS),
        (&["--no-link-auth"], "hosts", shoal::features::HOSTS),
        (&["--kill-host", "a@1"], "hosts", shoal::features::HOSTS),
        (
            &["--zenoh-config", "z.json5"],
            "hosts",
            shoal::features::HOSTS,
        ),
        (&["--foxglove"], "live", shoal::features::LIVE),
        (&["--ros2"], "ros2", shoal::features::ROS2),
    ];
    let mut checked = 0;
    for (extra, feature, built) in cases {
        if *built {
            continue;
        }
        let o = cli::run(extra, "1", &out);
        let want = format!("{} needs the '{feature}' feature", extra[0]);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(&want), "{extra:?}: {}", stderr(&o));
        assert!(!out.exists());
        checked += 1;
    }
    if checked == 0 {
        // The build of every feature (`--all-features`) has none to refuse; the default
        // build's run of this test checks them all.
        eprintln!(
            "NOT CHECKED: this build has every feature, so no option is refused for one; the default build's test run checks the refusals"
        );
    }
}

#[test]
fn a_run_leaves_an_iceoryx2_root_that_was_there_before_it() {
    let dir = tempfile::tempdir().unwrap();
    for (tag, keep) in [("empty", None), ("full", Some("notes.txt"))] {
        let root = dir.path().join(format!("iox-{tag}"));
        std::fs::create_dir(&root).unwrap();
        if let Some(f) = keep {
            std::fs::write(root.join(f), "mine").unwrap();
        }
        let prefix = iox_prefix("inputs", tag);
        let out = dir.path().join(tag);
        let extra = [
            "--iox-prefix",
            &prefix,
            "--iox-root",
            root.to_str().unwrap(),
            "--run-id",
            tag,
        ];
        let o = cli::run(&extra, "0.2", &out);
        assert!(o.status.success(), "{tag}: {}", stderr(&o));
        assert!(
            root.is_dir(),
            "{tag}: the run removed a root it did not make"
        );
        let left: Vec<String> = std::fs::read_dir(&root)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(left, keep.map(String::from).into_iter().collect::<Vec<_>>());
        assert_eq!(shm_files(&prefix), Vec::<String>::new(), "{tag}: /dev/shm");
    }
    // A root that was not there is made and removed again.
    let fresh = dir.path().join("iox-fresh");
    let prefix = iox_prefix("inputs", "fresh");
    let out = dir.path().join("fresh");
    let extra = [
        "--iox-prefix",
        &prefix,
        "--iox-root",
        fresh.to_str().unwrap(),
        "--run-id",
        "fresh",
    ];
    let o = cli::run(&extra, "0.2", &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!fresh.exists(), "the root the run made is gone");
}

#[test]
fn the_iceoryx2_prefix_and_root_come_from_the_environment_when_not_given() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let a = run_args(&["--run-id", "env"], "0.2", &out);
    let with_env = |prefix: &str, root: &std::path::Path| {
        supervisor_command()
            .args(&a)
            .env("SHOAL_IOX_PREFIX", prefix)
            .env("SHOAL_IOX_ROOT", root)
            .output()
            .unwrap()
    };
    // A root too long for iceoryx2's sockets is refused, naming it: the variable is read.
    let long = dir.path().join("r".repeat(80));
    let o = with_env("shoal_inputs_long_", &long);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&long.display().to_string()),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
    // A usable one isolates the run: made, used and removed again.
    let root = dir.path().join("iox-env");
    let prefix = iox_prefix("inputs", "env");
    let o = with_env(&prefix, &root);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("summary.json").is_file());
    assert!(!root.exists(), "the run made the root and removed it");
    assert_eq!(shm_files(&prefix), Vec::<String>::new());
}
