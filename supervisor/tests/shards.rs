//! Sweeps in parts (issue 25): shards and run lists of one sweep in one directory at once,
//! `--collect`, `--list`, the refusals, and docs/cluster.md's Slurm files run as written
//! under a stand-in `sbatch`.

use shoal_test_support::sweep::{rows_without_wall_time as rows, sweep_args, sweep_file};
use shoal_test_support::{root, stderr, supervisor, supervisor_bin, supervisor_command};

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Six runs of `duration_s` (two points, three seeds) on the five-agent ring.
fn six(duration_s: f64) -> String {
    format!(
        "name = \"six\"\ntopology = \"ring:5\"\nseeds = 3\n[set]\nduration_s = {duration_s:?}\n\
         channel.loss = 0.2\n[axes]\n\"controller.gamma\" = [5.0, 10.0]\n"
    )
}

/// Runs long enough (20 s of simulated time, about a second each) to be killed in the middle
/// of one.
const LONG_S: f64 = 20.0;
/// Runs as short as the sharding tests need: which runs a part makes, not what is in them.
const SHORT_S: f64 = 2.0;

/// `supervisor sweep FILE --out OUT EXTRA…`, none of the shard index variables set.
fn sweep_cmd(file: &Path, out: &Path, extra: &[&str]) -> Command {
    let mut c = supervisor_command();
    c.args(sweep_args(file, out, extra))
        .env_remove("SHOAL_SHARD")
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

fn run_sweep(file: &Path, out: &Path, extra: &[&str]) -> Output {
    sweep_cmd(file, out, extra).output().unwrap()
}

fn wait(child: Child) -> Output {
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

/// The entries of `DIR/runs`.
fn run_entries(out: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(out.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The unsharded sweep's directory (one per test binary run).
fn reference(dir: &Path, file: &Path) -> PathBuf {
    let whole = dir.join("whole");
    let o = run_sweep(file, &whole, &["-j", "2", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    whole
}

#[test]
fn three_shards_at_once_then_collect_give_the_unsharded_rows() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "six", &six(SHORT_S));
    let whole = reference(dir.path(), &file);
    let parts = dir.path().join("parts");
    let children: Vec<Child> = (0..3)
        .map(|i| {
            sweep_cmd(&file, &parts, &["--shard", &format!("{i}/3"), "-j", "1"])
                .spawn()
                .unwrap()
        })
        .collect();
    for (i, c) in children.into_iter().enumerate() {
        let o = wait(c);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.contains(&format!("shard {i}/3: 2 runs: 2 completed")) && out.contains("--collect"),
            "{out}"
        );
    }
    // The parts write no shared file but the sweep's copy.
    assert!(!parts.join("sweep.csv").exists() && !parts.join("report.md").exists());
    assert_eq!(
        run_entries(&parts),
        ["0000", "0001", "0002", "0003", "0004", "0005"]
    );
    let o = run_sweep(&file, &parts, &["--collect"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("collected 6 of 6 runs: 6 completed"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert_eq!(rows(&parts), rows(&whole));
    assert!(parts.join("report.md").is_file());
    assert!(parts.join("figures/controller_gamma.png").is_file());
    // A shard run again finds its runs complete and runs nothing.
    let o = run_sweep(&file, &parts, &["--shard", "1/3"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("2 were complete already"),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn a_shard_killed_mid_run_and_started_again_redoes_that_run_and_nothing_twice() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "six", &six(LONG_S));
    let whole = reference(dir.path(), &file);
    let parts = dir.path().join("parts");
    let other = sweep_cmd(&file, &parts, &["--shard", "0/2", "-j", "1"])
        .spawn()
        .unwrap();
    let mut victim = sweep_cmd(&file, &parts, &["--shard", "1/2", "-j", "1"])
        .spawn()
        .unwrap();
    // Shard 1's second run (index 3) in the making: its first (index 1) is complete.
    let deadline = Instant::now() + Duration::from_secs(120);
    let partial = loop {
        let found = std::fs::read_dir(parts.join("runs")).ok().and_then(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .find(|n| n.starts_with(".0003.partial-"))
        });
        if let Some(p) = found {
            break p;
        }
        assert!(Instant::now() < deadline, "run 3 never started");
        std::thread::sleep(Duration::from_millis(20));
    };
    victim.kill().unwrap();
    victim.wait().unwrap();
    wait(other);
    assert!(
        parts.join("runs").join(&partial).is_dir(),
        "the killed run's directory in the making is left"
    );
    assert!(
        !parts.join("runs/0003").exists(),
        "a killed run is not published"
    );
    assert!(parts.join("runs/0001/result.json").is_file());
    // Collecting now names what is missing, with its own exit status.
    let o = run_sweep(&file, &parts, &["--collect"]);
    assert_eq!(o.status.code(), Some(5), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("2 of 6 runs have no result yet") && stderr(&o).contains("3,5"),
        "{}",
        stderr(&o)
    );
    assert!(
        std::fs::read_to_string(parts.join("report.md"))
            .unwrap()
            .contains("## Runs still missing")
    );
    let o = run_sweep(&file, &parts, &["--shard", "1/2", "-j", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("1 were complete already"), "{out}");
    assert_eq!(
        run_entries(&parts),
        ["0000", "0001", "0002", "0003", "0004", "0005"]
    );
    let o = run_sweep(&file, &parts, &["--collect", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let got = rows(&parts);
    assert_eq!(got.len(), 7, "a header and six rows, none twice");
    assert_eq!(got, rows(&whole));
}

#[test]
fn env_shards_take_their_index_from_each_documented_variable() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "six", &six(SHORT_S));
    let whole = reference(dir.path(), &file);
    let parts = dir.path().join("parts");
    for (i, var) in ["SHOAL_SHARD", "SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"]
        .iter()
        .enumerate()
    {
        let o = sweep_cmd(&file, &parts, &["--shard", "env:3", "--quiet"])
            .env(var, i.to_string())
            .output()
            .unwrap();
        assert!(o.status.success(), "{var}: {}", stderr(&o));
        let mine: Vec<String> = run_entries(&parts)
            .into_iter()
            .filter(|e| e.parse::<usize>().is_ok_and(|r| r % 3 == i))
            .collect();
        assert_eq!(mine.len(), 2, "{var}={i} ran its two runs");
    }
    // SHOAL_SHARD wins over the batch systems' variables.
    let o = sweep_cmd(
        &file,
        &dir.path().join("x"),
        &["--shard", "env:3", "--quiet"],
    )
    .env("SLURM_ARRAY_TASK_ID", "7")
    .env("SHOAL_SHARD", "2")
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_sweep(&file, &parts, &["--collect", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(rows(&parts), rows(&whole));
}

#[test]
fn bad_shard_specs_and_run_lists_exit_2_naming_the_option_and_value_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "six", &six(SHORT_S));
    let out = dir.path().join("out");
    // The arguments, the environment, what the error says.
    type Case<'a> = (&'a [&'a str], &'a [(&'a str, &'a str)], &'a str);
    let cases: [Case<'_>; 9] = [
        (&["--shard", "3/3"], &[], "below N = 3"),
        (&["--shard", "x"], &[], "'x'"),
        (&["--shard", "1/0"], &[], "at least 1"),
        (&["--shard", "env:0"], &[], "at least 1"),
        (
            &["--shard", "env:3"],
            &[],
            "none of SHOAL_SHARD, SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX is set",
        ),
        (
            &["--shard", "env:3"],
            &[("SLURM_ARRAY_TASK_ID", "3")],
            "SLURM_ARRAY_TASK_ID=3 is not a shard of 3",
        ),
        (
            &["--shard", "env:3"],
            &[("JOB_COMPLETION_INDEX", "one")],
            "JOB_COMPLETION_INDEX=\"one\"",
        ),
        (&["--runs", "5-3"], &[], "runs backwards"),
        (
            &["--runs", "2,6"],
            &[],
            "--runs 2,6: 6 is not a run of this sweep (runs 0..=5)",
        ),
    ];
    for (args, env, says) in cases {
        let mut c = sweep_cmd(&file, &out, args);
        for (k, v) in env {
            c.env(k, v);
        }
        let o = c.output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(says),
            "{args:?} {env:?}: {}",
            stderr(&o)
        );
        let option = args[0];
        assert!(
            stderr(&o).contains(option) || stderr(&o).contains(&option.replace("--", "")),
            "{args:?}: the error names {option}: {}",
            stderr(&o)
        );
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // --fresh would remove the other parts' runs.
    let o = run_sweep(&file, &out, &["--shard", "0/2", "--fresh"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    // --collect where no sweep ran.
    let o = run_sweep(&file, &out, &["--collect"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("holds no sweep"), "{}", stderr(&o));
}

#[test]
fn parts_of_two_different_sweeps_in_one_directory_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let a = sweep_file(dir.path(), "a", &six(0.5));
    let b = sweep_file(dir.path(), "b", &six(0.6));
    let out = dir.path().join("out");
    let o = run_sweep(&a, &out, &["--shard", "0/2", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for args in [&["--shard", "1/2"][..], &["--runs", "1"], &["--collect"]] {
        let o = run_sweep(&b, &out, args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("was started with another sweep file"),
            "{args:?}: {}",
            stderr(&o)
        );
    }
    assert_eq!(run_entries(&out), ["0000", "0002", "0004"]);
}

#[test]
fn list_prints_the_planned_runs_and_runs_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "six", &six(SHORT_S));
    let o = supervisor(&["sweep", file.to_str().unwrap(), "--list"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "index,controller.gamma,seed");
    assert_eq!(
        lines[1..],
        [
            "0,5.0,0", "1,5.0,1", "2,5.0,2", "3,10.0,0", "4,10.0,1", "5,10.0,2"
        ]
    );
    let o = supervisor(&[
        "sweep",
        file.to_str().unwrap(),
        "--list",
        "--format",
        "json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 6);
    assert_eq!(v[4]["index"], 4);
    assert_eq!(v[4]["params"]["controller.gamma"], 10.0);
    assert_eq!(v[4]["seed"], 1);
    assert!(!root().join("runs/sweep-six").exists());
    // The same checks as a sweep: a run that cannot be planned is refused.
    let bad = sweep_file(
        dir.path(),
        "bad",
        &six(SHORT_S).replace("[5.0, 10.0]", "[5.0, -1.0]"),
    );
    let o = supervisor(&["sweep", bad.to_str().unwrap(), "--list"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(o.stdout.is_empty());
    let o = supervisor(&["sweep", file.to_str().unwrap(), "--list", "--format", "xml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("xml"), "{}", stderr(&o));
}

/// The fenced block of docs/cluster.md that follows the line naming `file`.
fn doc_block(doc: &str, file: &str) -> String {
    let at = doc
        .find(&format!("`{file}`"))
        .unwrap_or_else(|| panic!("docs/cluster.md names no {file}"));
    let rest = &doc[at..];
    // A `sh` block, whatever its tags (`sh no-run: …`, docs/README.md).
    let fence = rest.find("```sh").expect("a sh block");
    let start = fence + rest[fence..].find('\n').expect("a fence line") + 1;
    let end = rest[start..].find("```").expect("the end of the block");
    rest[start..start + end].to_string()
}

/// A stand-in for Slurm's `sbatch`: runs an array job's tasks one after another with
/// SLURM_ARRAY_TASK_ID set (and the other variables a task sees), honours
/// `--dependency=afterok:ID` (runs the job only if every task of ID succeeded) and prints the
/// job id (`--parsable`) or "Submitted batch job ID".
const SBATCH: &str = r#"#!/bin/bash
set -u
state=${SBATCH_STATE:?}
mkdir -p "$state"
parsable=0; array=""; dep=""
while [ $# -gt 1 ]; do
    case "$1" in
        --parsable) parsable=1 ;;
        --array=*) array=${1#--array=} ;;
        --dependency=*) dep=${1#--dependency=} ;;
        --*) ;;
        *) break ;;
    esac
    shift
done
script=$1
id=$(( $(ls "$state" | wc -l) + 1000 ))
ok=1
if [ -n "$dep" ]; then
    after=${dep#afterok:}
    [ "$(cat "$state/$after")" = ok ] || ok=0
fi
if [ $ok = 1 ]; then
    if [ -n "$array" ]; then
        range=${array%%%*}
        for i in $(seq "${range%-*}" "${range#*-}"); do
            SLURM_JOB_ID=$id SLURM_ARRAY_JOB_ID=$id SLURM_ARRAY_TASK_ID=$i bash "$script" >>"$state.log" 2>&1 || ok=0
        done
    else
        SLURM_JOB_ID=$id bash "$script" >>"$state.log" 2>&1 || ok=0
    fi
fi
[ $ok = 1 ] && echo ok >"$state/$id" || echo failed >"$state/$id"
if [ $parsable = 1 ]; then echo "$id"; else echo "Submitted batch job $id"; fi
"#;

#[test]
fn the_slurm_files_of_the_docs_run_as_written_under_a_stand_in_sbatch() {
    let dir = tempfile::tempdir().unwrap();
    let doc = std::fs::read_to_string(root().join("docs/cluster.md")).unwrap();
    let work = dir.path().join("job");
    std::fs::create_dir_all(&work).unwrap();
    for f in ["shard.sbatch", "collect.sbatch", "submit.sh"] {
        std::fs::write(work.join(f), doc_block(&doc, f)).unwrap();
    }
    let bin = dir.path().join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::write(bin.join("sbatch"), SBATCH).unwrap();
    std::os::unix::fs::symlink(supervisor_bin(), bin.join("supervisor")).unwrap();
    Command::new("chmod")
        .arg("+x")
        .arg(bin.join("sbatch"))
        .status()
        .unwrap();
    // The docs' sweep is the 400-run study; this one has six runs, so 394 of the 400 array
    // tasks find an empty shard.
    let file = sweep_file(dir.path(), "six", &six(SHORT_S));
    let out = dir.path().join("study");
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
    let o = Command::new("bash")
        .arg("submit.sh")
        .current_dir(&work)
        .env("PATH", path)
        .env("SBATCH_STATE", dir.path().join("slurm"))
        .env("SWEEP", &file)
        .env("OUT", &out)
        .env_remove("SHOAL_SHARD")
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX")
        .output()
        .unwrap();
    let log = std::fs::read_to_string(dir.path().join("slurm.log")).unwrap_or_default();
    assert!(o.status.success(), "{}\n{log}", stderr(&o));
    let jobs: Vec<String> = ["1000", "1001"]
        .iter()
        .map(|j| std::fs::read_to_string(dir.path().join("slurm").join(j)).unwrap())
        .collect();
    assert_eq!(jobs, ["ok\n", "ok\n"], "{log}");
    let whole = reference(dir.path(), &file);
    assert_eq!(rows(&out), rows(&whole), "{log}");
    assert!(out.join("report.md").is_file());
}

#[test]
fn the_kubernetes_manifest_of_the_docs_is_an_indexed_job_of_the_400_shards() {
    let doc = std::fs::read_to_string(root().join("docs/cluster.md")).unwrap();
    let at = doc.find("```yaml\n").expect("a manifest");
    let end = doc[at + 8..].find("```").unwrap();
    let yaml = &doc[at + 8..at + 8 + end];
    for needle in [
        "kind: Job",
        "completionMode: Indexed",
        "completions: 400",
        "\"--shard\", \"env:400\"",
        "ReadWriteMany",
    ] {
        assert!(yaml.contains(needle), "the manifest has no {needle:?}");
    }
}
