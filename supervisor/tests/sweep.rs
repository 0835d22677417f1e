//! `supervisor sweep`: the table, resuming, failures as results, refusals, agent processes.

use shoal_test_support::cli::Args;
use shoal_test_support::sweep::{self, rows_without_wall_time, sweep_file};
use shoal_test_support::{
    SIGINT, check_mcap, cli, final_sha, line_count, shm_files, signal, stderr, summary_json,
    supervisor, supervisor_command, wait_for_lines,
};

use std::path::Path;
use std::process::Stdio;
use std::time::Duration;

#[test]
fn the_smoke_sweep_writes_its_table_figures_and_report_and_a_second_time_the_same_rows() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let o = sweep::run(Path::new("sweeps/smoke.toml"), &a, &["-j", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("8 runs: 8 completed, 0 diverged, 0 failed")
    );
    // Not a terminal: one line per finished run.
    assert_eq!(
        stderr(&o).matches("sweep: run ").count(),
        8,
        "{}",
        stderr(&o)
    );
    let rows = rows_without_wall_time(&a);
    assert_eq!(rows.len(), 9);
    assert!(rows[0].starts_with(
        "index,controller.gamma,channel.loss,seed,status,reason,agents,tracking_rms_m_mean,"
    ));
    assert!(rows[0].ends_with(",tau_peak_r_nm,iae_m_s_mean,itae_m_s2_mean,effort_n2_s_mean,settled_rms_m_max,solve_time_median_s_max,solve_time_max_s,messages_sent,bits_sent,messages_received,messages_lost,lost_collision,lost_half_duplex,medium_utilisation,final_state_sha256"));
    // Crossed: gamma slowest, then loss, then the seed.
    let fields: Vec<Vec<&str>> = rows[1..].iter().map(|r| r.split(',').collect()).collect();
    let params: Vec<(&str, &str, &str)> = fields.iter().map(|f| (f[1], f[2], f[3])).collect();
    assert_eq!(
        params,
        [
            ("5.0", "0.0", "0"),
            ("5.0", "0.0", "1"),
            ("5.0", "0.3", "0"),
            ("5.0", "0.3", "1"),
            ("10.0", "0.0", "0"),
            ("10.0", "0.0", "1"),
            ("10.0", "0.3", "0"),
            ("10.0", "0.3", "1")
        ]
    );
    for f in &fields {
        assert_eq!((f[4], f[5], f[6]), ("ok", "", "5"));
        assert!(f[7].parse::<f64>().unwrap() > 0.0);
    }
    // The seed only matters where something is drawn: the lossy points' seeds differ.
    assert_eq!(fields[0][18], fields[1][18]);
    assert_ne!(fields[2][18], fields[3][18]);
    // Each run: its parameters and summary, nothing else unless kept.
    let mut files: Vec<String> = std::fs::read_dir(a.join("runs/0003"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(files, ["resolved.toml", "result.json", "summary.json"]);
    let report = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(
        report.contains("| `controller.gamma` | 5.0, 10.0 |") && report.contains("8 (8 completed"),
        "{report}"
    );
    for f in ["controller_gamma", "channel_loss"] {
        assert!(
            a.join(format!("figures/{f}.png")).is_file()
                && a.join(format!("figures/{f}.svg")).is_file()
        );
        assert!(report.contains(&format!("![{f}.png](figures/{f}.png)")));
    }
    // Once more, one at a time, elsewhere: the same rows.
    let o = sweep::run(Path::new("sweeps/smoke.toml"), &b, &["-j", "1", "--quiet"]);
    assert!(
        o.status.success() && o.stderr.is_empty() && o.stdout.is_empty(),
        "{}",
        stderr(&o)
    );
    assert_eq!(rows_without_wall_time(&b), rows);
    // The directory holds a sweep: refused without --resume; --resume has nothing to do.
    let o = sweep::run(Path::new("sweeps/smoke.toml"), &a, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("holds a sweep already: --resume to finish it, --fresh to replace it"),
        "{}",
        stderr(&o)
    );
    let before = std::fs::read(a.join("sweep.csv")).unwrap();
    let o = sweep::run(Path::new("sweeps/smoke.toml"), &a, &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("8 of 8 runs are complete already"),
        "{}",
        stderr(&o)
    );
    assert_eq!(
        std::fs::read(a.join("sweep.csv")).unwrap(),
        before,
        "nothing ran again"
    );
}

const SLOW: &str = "name = \"slow\"\ntopology = \"@root/topologies/chain.toml\"\nseeds = 3\n\
    [set]\nduration_s = 4.0\nchannel.loss = 0.2\n[axes]\n\"observer.beta1\" = [4.0, 5.0]\n";

#[test]
fn resume_after_sigint_finishes_with_the_rows_of_an_uninterrupted_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(dir.path(), "slow", SLOW);
    let (whole, cut) = (dir.path().join("whole"), dir.path().join("cut"));
    let o = sweep::run(&file, &whole, &["-j", "1", "--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let child = supervisor_command()
        .args(sweep::sweep_args(&file, &cut, &["-j", "1"]))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Two of six runs finished, the third under way.
    wait_for_lines(&cut.join("sweep.csv"), 3, 60);
    std::thread::sleep(Duration::from_millis(100));
    assert!(signal(child.id(), SIGINT), "SIGINT");
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("stopped by SIGINT: ")
            && e.contains("of 6 runs finished")
            && e.contains("--resume"),
        "{e}"
    );
    let done = line_count(&cut.join("sweep.csv")) - 1;
    assert!(
        (2..6).contains(&done),
        "{done} runs finished before the signal"
    );
    // What is there is complete: every row's run has its result and summary.
    let partial = rows_without_wall_time(&cut);
    assert_eq!(partial[..], rows_without_wall_time(&whole)[..partial.len()]);
    let o = sweep::run(&file, &cut, &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("{done} of 6 runs are complete already")),
        "{}",
        stderr(&o)
    );
    assert_eq!(rows_without_wall_time(&cut), rows_without_wall_time(&whole));
    // Resuming with another sweep file is refused.
    let other = sweep_file(
        dir.path(),
        "slow",
        &SLOW.replace("[4.0, 5.0]", "[4.0, 6.0]"),
    );
    let o = sweep::run(&other, &cut, &["--resume"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("was started with another sweep file"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_diverging_point_is_a_result_and_the_sweep_finishes() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(
        dir.path(),
        "div",
        "[set]\nduration_s = 0.5\n[axes]\ndivergence_limit = [1e6, 10.0]\n\"lattice.points_per_axis\" = [4, 6]\n",
    );
    let out = dir.path().join("out");
    let o = sweep::run(&file, &out, &["--keep", "figures,weights,mcap"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("4 runs: 2 completed, 2 diverged, 0 failed")
    );
    let text = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    for r in &rows[3..] {
        assert!(
            r.contains(",diverged,") && r.contains("exceeds divergence_limit"),
            "{r}"
        );
    }
    // --keep figures,weights,mcap: the completed runs have their figures, report, W-bar and
    // log; the diverged ones keep their telemetry and log up to the divergence.
    assert!(
        out.join("runs/0002/telemetry.csv").is_file()
            && !out.join("runs/0002/summary.json").exists()
    );
    check_mcap(&out.join("runs/0000"), &[]);
    check_mcap(
        &out.join("runs/0002"),
        &["--status", "diverged", "--log", "exceeds divergence_limit"],
    );
    for f in [
        "telemetry.csv",
        "report.md",
        "figures/tracking.png",
        "weights/agent-5.wbar",
    ] {
        assert!(out.join("runs/0000").join(f).is_file(), "{f}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("## Runs that did not complete") && report.contains("| 2 | – | diverged |"),
        "{report}"
    );
    // A recall sweep on that W-bar.
    let weights = out.join("runs/0000/weights");
    let file = sweep_file(
        dir.path(),
        "recall",
        &format!(
            "mode = \"recall\"\nweights = \"{}\"\n[set]\nduration_s = 0.5\nlattice.points_per_axis = 4\n[axes]\n\"controller.gamma\" = [5.0, 10.0]\n",
            weights.display()
        ),
    );
    let rec = dir.path().join("rec");
    let o = sweep::run(&file, &rec, &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary = summary_json(&rec.join("runs/0001"));
    assert_eq!(summary["mode"], "recall");
    // In recall the gain of the learning law changes nothing.
    let rows = rows_without_wall_time(&rec);
    let sha = |r: &str| r.rsplit(',').next().unwrap().to_string();
    assert_eq!(sha(&rows[1]), sha(&rows[2]));
}

#[test]
fn bad_sweeps_are_refused_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    for (text, want) in [
        (
            "[axes]\n\"controller.gama\" = [1.0]\n",
            "axes `controller.gama` = 1.0: not a valid scenario key or value: unknown field `gama`",
        ),
        (
            "[axes]\n\"lattice.points_per_axis\" = [\"x\"]\n",
            "axes `lattice.points_per_axis` = x: not a valid scenario key or value",
        ),
        (
            "[axes]\n\"controller.gamma\" = [10.0, -1.0]\n",
            "run 1 (controller.gamma = -1.0): <built-in paper scenario>: invalid scenario:\n  - controller.gamma must be > 0 and finite (got -1)",
        ),
        (
            "[axes]\ntopology = [\"ring:5\", \"random:5:0:4\"]\n",
            "random:5:0:4: invalid topology:\n  - no directed spanning tree rooted at the leader (Assumption 2): agent(s) 2, 3, 4, 5 cannot be reached",
        ),
        (
            "topology = \"ring:6\"\n",
            "agent(s) 6 of the topology have no entry in vehicles",
        ),
        ("seeds = 0\n", "seeds must be >= 1 (got 0)"),
        // Runs refused for one reason are named together, once.
        (
            "seeds = 3\nmode = \"recall\"\nweights = \"nowhere\"\n[axes]\n\"controller.gamma\" = [5.0, 10.0]\n",
            "runs 0-5 (6 runs; the first: controller.gamma = 5.0, seed = 0): ",
        ),
        ("[axes]\nduration = [1.0]\n", "unknown field `duration`"),
        ("axes = 3\n", "invalid type"),
    ] {
        let file = sweep_file(dir.path(), "bad", text);
        let o = sweep::run(&file, &out, &[]);
        assert_eq!(o.status.code(), Some(2), "{text}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(want) && stderr(&o).contains("bad.toml"),
            "{text}: {}",
            stderr(&o)
        );
        assert!(!out.exists(), "{text}: nothing is written");
    }
    let o = supervisor(&["sweep", "sweeps/smoke.toml", "--keep", "plots"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("\"plots\" is not an output a run can keep"),
        "{}",
        stderr(&o)
    );
    let o = supervisor(&["sweep", "sweeps/smoke.toml", "-j", "0"]);
    assert_eq!(o.status.code(), Some(2));
    let o = supervisor(&["sweep", "/nonexistent/s.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("/nonexistent/s.toml: cannot read the sweep"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn generated_swarms_run_in_a_sweep_and_are_written_out_like_files() {
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(
        dir.path(),
        "swarm",
        "seeds = [1, 2]\n[set]\nduration_s = 0.4\nlattice.points_per_axis = 4\nfleet = { formation = \"wedge\", uncertainty = 0.2 }\n\
         [axes]\nagents = [3, 7]\ntopology = [\"ring:N\", \"random:N:0.6:*\"]\n",
    );
    let out = dir.path().join("out");
    let o = sweep::run(&file, &out, &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(out.join("sweep.csv")).unwrap();
    assert_eq!(text.lines().count(), 1 + 8);
    // Run 7: 7 agents on random:7:0.6:2, each with a vehicle of its own.
    let resolved = std::fs::read_to_string(out.join("runs/0007/resolved.toml")).unwrap();
    assert!(
        resolved.contains("topology_source = \"random:7:0.6:2\""),
        "{resolved}"
    );
    let r: toml::Table = toml::from_str(&resolved).unwrap();
    assert_eq!(r["scenario"]["vehicles"].as_array().unwrap().len(), 7);
    assert_eq!(r["topology"]["agents"].as_integer(), Some(7));
    assert_eq!(r["fleet"]["formation"].as_str(), Some("wedge"));
    let summary = summary_json(&out.join("runs/0007"));
    assert_eq!(summary["agents"].as_array().unwrap().len(), 7);
    // The other seed drew another graph.
    let other = std::fs::read_to_string(out.join("runs/0006/resolved.toml")).unwrap();
    assert!(other.contains("topology_source = \"random:7:0.6:1\""));
    // And the generated ring of five is the shipped file, bit for bit.
    let (a, b) = (dir.path().join("file"), dir.path().join("gen"));
    for (topology, d) in [("topologies/ring.toml", &a), ("ring:5", &b)] {
        Args::new(topology, d)
            .duration_s("1")
            .in_process()
            .quiet()
            .succeed();
    }
    assert_eq!(final_sha(&a), final_sha(&b));
}

#[test]
fn a_multi_process_sweep_gives_the_rows_of_the_in_process_one_and_leaves_nothing() {
    cli::assert_agent_built();
    let dir = tempfile::tempdir().unwrap();
    let file = sweep_file(
        dir.path(),
        "mp",
        "seeds = 2\n[set]\nduration_s = 1.0\nchannel.loss = 0.3\n[axes]\n\"observer.beta1\" = [4.0, 5.0]\n",
    );
    let (inp, mp) = (dir.path().join("in"), dir.path().join("mp"));
    let o = sweep::run(&file, &inp, &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let prefix = format!("shoal_sweep{}_", std::process::id());
    let iox_root = dir.path().join("iox");
    let o = sweep::run(
        &file,
        &mp,
        &[
            "--multi-process",
            "-j",
            "2",
            "--iox-prefix",
            &prefix,
            "--iox-root",
            iox_root.to_str().unwrap(),
            "--quiet",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(rows_without_wall_time(&mp), rows_without_wall_time(&inp));
    assert_eq!(shm_files(&prefix), Vec::<String>::new());
    assert!(!iox_root.exists(), "the iceoryx2 root is left");
}

#[test]
fn a_benchmark_sweep_writes_its_tables_with_confidence_intervals_and_a_figure_per_table() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("intro.md"),
        "# My yardstick\n\nHow it was made.\n",
    )
    .unwrap();
    let file = sweep_file(
        dir.path(),
        "bench",
        "name = \"bench\"\nseeds = [1, 2, 3]\ntopology = \"@root/topologies/ring.toml\"\n\
         [set]\nduration_s = 2.0\nstart.position_spread_m = 2.0\n\
         [[zip]]\nlabel = [\"paper\", \"disturbed\"]\n\
         scenario = [\"paper\", \"@root/scenarios/disturbed.toml\"]\n\
         [[zip]]\n\"controller.kind\" = [\"ddl\", \"pid\"]\n\
         [benchmark]\ntables = \"label\"\nrows = [\"controller.kind\"]\nintro = \"intro.md\"\n\
         file = \"docs/bench.md\"\ntuned = true\n",
    );
    let out = dir.path().join("out");
    let o = sweep::run(&file, &out, &["-j", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = std::fs::read_to_string(dir.path().join("docs/bench.md")).unwrap();
    // The same document, its figures beside each copy.
    assert_eq!(
        doc,
        std::fs::read_to_string(out.join("benchmark.md"))
            .unwrap()
            .replace("](./benchmark/", "](./bench/")
    );
    assert!(
        doc.starts_with("# My yardstick\n\nHow it was made.\n"),
        "{doc}"
    );
    for table in ["## paper", "## disturbed"] {
        assert!(doc.contains(table), "{doc}");
    }
    // Each row: 3 of 3 seeds, and the IAE cell is the mean ± Student's half-width of the
    // three runs' own IAE (sweep.csv's column, computed again here).
    let rows = rows_without_wall_time(&out);
    let header: Vec<&str> = rows[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (iae, kind, label) = (col("iae_m_s_mean"), col("controller.kind"), col("label"));
    for (l, k) in [("paper", "ddl"), ("paper", "pid"), ("disturbed", "pid")] {
        let v: Vec<f64> = rows[1..]
            .iter()
            .map(|r| r.split(',').collect::<Vec<_>>())
            .filter(|f| f[label] == l && f[kind] == k)
            .map(|f| f[iae].parse().unwrap())
            .collect();
        assert_eq!(v.len(), 3);
        let (mean, hw) = shoal::sweep::benchmark::mean_ci(&v);
        let s = (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / 2.0).sqrt();
        assert!((hw - 4.303 * s / 3f64.sqrt()).abs() <= 1e-9 * hw.max(1.0));
        let section = &doc[doc.find(&format!("## {l}")).unwrap()..];
        let row = section
            .lines()
            .find(|line| line.starts_with(&format!("| `{k}` | 3/3 |")))
            .unwrap_or_else(|| panic!("no row {k} in {section}"));
        assert!(row.contains(" ± "), "{row}");
    }
    assert_eq!(doc.matches("**Tuned**: `").count(), 2, "{doc}");
    for png in [
        "docs/bench/paper.png",
        "docs/bench/disturbed.png",
        "out/benchmark/paper.png",
    ] {
        assert!(dir.path().join(png).is_file(), "{png}");
    }
    assert!(doc.contains("](./bench/paper.png)"), "{doc}");
    // A benchmark that names no axis of the sweep is refused before anything runs.
    let bad = sweep_file(
        dir.path(),
        "bad",
        "seeds = 1\n[axes]\n\"controller.kind\" = [\"ddl\"]\n[benchmark]\ntables = \"label\"\nrows = [\"controller.kind\"]\n",
    );
    let o = sweep::run(&bad, &dir.path().join("bad-out"), &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("benchmark.tables = \"label\" is not an axis of the sweep"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.path().join("bad-out").exists());
}

/// `[benchmark.least]` (issue 35): per row the smallest value of an axis from which on
/// every run meets the bounds, computed again here from sweep.csv; bad keys refused.
#[test]
fn a_least_sweep_names_per_row_the_value_from_which_on_every_run_meets_its_bounds() {
    let dir = tempfile::tempdir().unwrap();
    // Layer 1 starts 80 away from the leader: after 3 s more gain has come nearer.
    let bound = 50.0;
    let file = sweep_file(
        dir.path(),
        "least",
        &format!(
            "name = \"least\"\nseeds = [1, 2]\ntopology = \"@root/topologies/ring.toml\"\n\
             [set]\nduration_s = 3.0\n\
             [axes]\n\"observer.beta2\" = [1.0, 4.0]\n\
             [[zip]]\n\"observer.beta1\" = [0.05, 0.5, 2.0, 8.0]\nlabel = [\"a\", \"a\", \"a\", \"a\"]\n\
             [benchmark]\nrows = [\"observer.beta2\"]\n\
             [benchmark.least]\naxis = \"observer.beta1\"\nshow = [\"messages_sent\"]\n\
             [benchmark.least.below]\nobserver_error_final_max = {bound}\n"
        ),
    );
    let out = dir.path().join("out");
    let o = sweep::run(&file, &out, &["-j", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let doc = std::fs::read_to_string(out.join("benchmark.md")).unwrap();
    assert!(out.join("benchmark/least.png").is_file());
    let rows = rows_without_wall_time(&out);
    let header: Vec<&str> = rows[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (b1, b2, err) = (
        col("observer.beta1"),
        col("observer.beta2"),
        col("observer_error_final_max"),
    );
    let runs: Vec<Vec<&str>> = rows[1..].iter().map(|r| r.split(',').collect()).collect();
    let mut found = 0;
    for beta2 in ["1.0", "4.0"] {
        let meets = |x: f64| {
            runs.iter()
                .filter(|f| f[b2] == beta2 && f[b1].parse::<f64>().unwrap() >= x)
                .all(|f| f[err].parse::<f64>().is_ok_and(|e| e <= bound))
        };
        let want = [0.05, 0.5, 2.0, 8.0].into_iter().find(|&x| meets(x));
        let row = doc
            .lines()
            .find(|l| l.starts_with(&format!("| `{beta2}` |")))
            .unwrap_or_else(|| panic!("no row {beta2} in {doc}"));
        match want {
            Some(0.05) => assert!(row.contains("| ≤ 0.05 |"), "{row}"),
            Some(x) => {
                found += 1;
                assert!(row.contains(&format!("| {x:?} |")), "{x}: {row}")
            }
            None => assert!(row.contains("over the grid (> 8.0)"), "{row}"),
        }
    }
    // The grid is made to cross the bound: the observer needs a gain.
    assert_eq!(
        found, 2,
        "a row does not cross the bound between its values: {doc}"
    );
    for (least, want) in [
        (
            "axis = \"label\"\n[benchmark.least.below]\nobserver_error_final_max = 0.1\n",
            "benchmark.least.axis = \"label\" is not numeric",
        ),
        (
            "axis = \"observer.beta1\"\n[benchmark.least.below]\nrms = 0.1\n",
            "benchmark.least.below.rms: not a KPI column",
        ),
        (
            "axis = \"observer.beta1\"\n[benchmark.least.below]\nobserver_error_final_max = nan\n",
            "benchmark.least.below.observer_error_final_max = NaN: a bound must be finite",
        ),
        (
            "axis = \"observer.beta2\"\n[benchmark.least.below]\nobserver_error_final_max = 0.1\n",
            "is also benchmark.tables or one of benchmark.rows",
        ),
        (
            "axis = \"observer.beta1\"\nbelow = {}\n",
            "benchmark.least.below names no KPI",
        ),
    ] {
        let text = std::fs::read_to_string(&file).unwrap();
        let text = &text[..text.find("[benchmark.least]").unwrap()];
        let bad = sweep_file(
            dir.path(),
            "bad",
            &format!("{text}[benchmark.least]\n{least}"),
        );
        let o = sweep::run(&bad, &dir.path().join("bad-out"), &[]);
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains(want), "want {want:?}: {}", stderr(&o));
        assert!(!dir.path().join("bad-out").exists());
    }
}
