//! Sweeps of the `supervisor` tests: sweep files written for a test, and `sweep.csv` as
//! what must not depend on the machine.

use std::path::{Path, PathBuf};
use std::process::Output;

/// `sweep.csv` without the wall_s column: what must not depend on the machine's speed.
pub fn rows_without_wall_time(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("sweep.csv"))
        .unwrap_or_else(|e| panic!("{}/sweep.csv: {e}", dir.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let wall = header.iter().position(|c| *c == "wall_s").unwrap();
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != wall)
                .map(|(_, f)| f)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// A sweep file `dir/NAME.toml` holding `text`, in which `@root` stands for the repository
/// root (relative paths in a sweep file start at the file).
pub fn sweep_file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(format!("{name}.toml"));
    let text = text.replace("@root", &super::root().display().to_string());
    std::fs::write(&p, text).unwrap();
    p
}

/// `sweep FILE --out OUT EXTRA…`.
pub fn sweep_args(file: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut a = vec![
        "sweep".to_string(),
        file.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// `supervisor sweep FILE --out OUT EXTRA…` in the repository root, waited for.
pub fn run(file: &Path, out: &Path, extra: &[&str]) -> Output {
    super::supervisor(&sweep_args(file, out, extra))
}
