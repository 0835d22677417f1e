//! The replay of every fuzz target's committed corpus and regressions on the stable
//! toolchain (issue 24): each input runs through its target, which panics where a decoder
//! breaks its contract (src/lib.rs); every seed is still accepted.

use std::path::{Path, PathBuf};

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(d) => d.map(|e| e.expect("a directory entry").path()).collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => panic!("{}: {e}", dir.display()),
    };
    files.sort();
    files
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("libfuzzer")
}

#[test]
fn every_corpus_and_regression_replays_through_its_target() {
    let mut report = Vec::new();
    for &(target, run) in shoal_fuzz::TARGETS {
        let corpus = inputs(&root().join("corpus").join(target));
        let regressions = inputs(&root().join("regressions").join(target));
        assert!(
            corpus.len() > 10,
            "the corpus of {target} has {} inputs: was it committed?",
            corpus.len()
        );
        let mut refused = 0;
        for f in corpus.iter().chain(&regressions) {
            let bytes = std::fs::read(f).unwrap();
            let outcome = std::panic::catch_unwind(|| run(&bytes));
            match outcome {
                Ok(Ok(())) => {}
                Ok(Err(_)) => refused += 1,
                Err(_) => panic!("{target} panics on {}", f.display()),
            }
        }
        report.push(format!(
            "{target}: {} inputs ({} regressions), {refused} refused",
            corpus.len() + regressions.len(),
            regressions.len()
        ));
    }
    println!("{}", report.join("\n"));
    if !cfg!(feature = "hosts") {
        eprintln!(
            "the targets wire_host, sealed and hosts_toml need the hosts feature: they replay with --all-features"
        );
    }
}

#[test]
fn every_seed_is_accepted() {
    for (target, name, bytes) in shoal_fuzz::seeds() {
        let run = shoal_fuzz::TARGETS
            .iter()
            .find(|(t, _)| *t == target)
            .unwrap_or_else(|| panic!("no target {target}"))
            .1;
        if let Err(e) = run(&bytes) {
            panic!("{target}'s seed {name} is refused: {e}");
        }
    }
}

#[test]
fn every_corpus_directory_is_a_target() {
    for d in inputs(&root().join("corpus"))
        .iter()
        .chain(&inputs(&root().join("regressions")))
    {
        let name = d.file_name().unwrap().to_str().unwrap();
        assert!(
            shoal_fuzz::ALL_TARGETS.contains(&name),
            "{} is not a fuzz target's directory",
            d.display()
        );
    }
    for t in shoal_fuzz::ALL_TARGETS {
        assert!(
            root().join("fuzz_targets").join(format!("{t}.rs")).exists(),
            "no libFuzzer target for {t}"
        );
    }
}
