//! `run.mcap` read back by the `mcap` Python packages (tests/check_mcap.py) and by Rerun's
//! importer (tests/check_rerun.py) against the run's own files. (The live view's tests are
//! the `live` feature's, in tests/features/tests/live.rs.)

use shoal_test_support::cli::{self, Args, sigint};
use shoal_test_support::{check_mcap, check_rerun, stderr, wait_for_lines};

/// Test group of the iceoryx2 environments of this file's runs.
const GROUP: &str = "viewer";

#[test]
fn the_log_of_either_runner_reads_back_as_the_runs_files_and_is_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("in");
    let o = cli::run(&["--in-process"], "2", &inp);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = check_mcap(&inp, &[]);
    assert!(said.contains("5 agents, 21 poses each"), "{said}");
    // Rerun's own importer reads the same poses, frames, telemetry, logs and metadata.
    let said = check_rerun(&inp);
    assert!(said.contains("5 agents, 21 poses each"), "{said}");

    let mp = dir.path().join("mp");
    Args::ring(&mp)
        .duration_s("2")
        .quiet()
        .iox(GROUP, "same", dir.path())
        .succeed();
    check_mcap(&mp, &[]);
    // The same reports make the same messages: byte for byte the same file.
    assert!(
        std::fs::read(inp.join("run.mcap")).unwrap() == std::fs::read(mp.join("run.mcap")).unwrap(),
        "run.mcap differs between the in-process and the multi-process run"
    );
    cli::assert_left_nothing(GROUP, "same");
}

/// The acoustic scenario: links logged as `shoal.Links`, and `age_s` can be infinite.
#[test]
fn a_lossy_channel_logs_its_links_and_the_file_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ac");
    let o = cli::run(
        &["--in-process", "--scenario", "scenarios/acoustic.toml"],
        "20",
        &out,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    check_mcap(&out, &[]);
    let mcap = std::fs::read(out.join("run.mcap")).unwrap();
    for needle in ["/auv_5/links", "shoal.Links", "shoal.Telemetry"] {
        assert!(
            mcap.windows(needle.len()).any(|w| w == needle.as_bytes()),
            "{needle} not in run.mcap"
        );
    }

    // The default scenario's file against its telemetry.csv (the 300 s run's figure is in
    // BENCHMARKS.md; the ratio hardly depends on the length).
    let out = dir.path().join("paper");
    let o = cli::run(&["--in-process"], "10", &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let size = |f: &str| std::fs::metadata(out.join(f)).unwrap().len() as f64;
    let ratio = size("run.mcap") / size("telemetry.csv");
    assert!(ratio <= 0.25, "run.mcap is {ratio:.3} of telemetry.csv");
}

/// The shared medium (issue 35): `/medium` holds every transmission and fate that
/// summary.json counts, `/medium/scene` draws each (tests/check_mcap.py), and either runner
/// writes the same file.
#[test]
fn the_shared_medium_logs_and_draws_every_transmission_and_fate_in_either_runner() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "--scenario",
        "scenarios/acoustic-shared.toml",
        "--set",
        "channel.mac=aloha",
    ];
    let inp = dir.path().join("in");
    let o = cli::run(&[&args[..], &["--in-process"]].concat(), "20", &inp);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = check_mcap(&inp, &[]);
    let counted = said
        .split("medium: ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse::<u32>().ok())
        .unwrap_or_else(|| panic!("no medium counts in {said}"));
    assert!(counted > 0, "{said}");
    let mp = dir.path().join("mp");
    Args::ring(&mp)
        .duration_s("20")
        .with(&args)
        .quiet()
        .iox(GROUP, "medium", dir.path())
        .succeed();
    assert_eq!(check_mcap(&mp, &[]), said);
    assert!(
        std::fs::read(inp.join("run.mcap")).unwrap() == std::fs::read(mp.join("run.mcap")).unwrap(),
        "run.mcap differs between the in-process and the multi-process run"
    );
    cli::assert_left_nothing(GROUP, "medium");
}

#[test]
fn a_run_stopped_by_sigint_leaves_a_finished_log_up_to_its_last_row() {
    for (tag, extra) in [("in", vec!["--in-process"]), ("mp", vec![])] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("int");
        let iox = (tag == "mp").then_some(("int", dir.path()));
        let child = cli::spawn_300_s(GROUP, &extra, &out, iox);
        // Once rows are on disk (64 KiB of telemetry.csv: some 20 logged steps).
        wait_for_lines(&out.join("telemetry.csv"), 2, 60);
        sigint(child, tag);
        let said = check_mcap(&out, &["--status", "interrupted"]);
        assert!(said.contains("result interrupted"), "{tag}: {said}");
        assert!(
            said.contains("last log: stopped by SIGINT"),
            "{tag}: {said}"
        );
    }
    cli::assert_left_nothing(GROUP, "int");
}
