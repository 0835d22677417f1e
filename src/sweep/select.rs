//! Which runs of a sweep one process runs (issue 25): all of them, a shard `I/N` (the runs
//! whose index ≡ I mod N, so every shard gets a share of every axis and the shards of a
//! study finish together), or a list of indices `3,5-9`.
//!
//! `--shard env:N` takes I from the environment, from the first of these that is set:
//! [`SHARD_VARIABLES`] (`SHOAL_SHARD`, set by hand or by GNU parallel; Slurm's
//! `SLURM_ARRAY_TASK_ID`; Kubernetes Indexed Jobs' `JOB_COMPLETION_INDEX`). Every spec is
//! checked before anything runs; an error names the option (or variable) and the value.

use std::fmt;
use std::str::FromStr;

/// The variables `--shard env:N` reads I from, in this order: the first that is set wins.
pub const SHARD_VARIABLES: [&str; 3] =
    ["SHOAL_SHARD", "SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"];

/// A shard as given: `I/N`, or `env:N` (I from [`SHARD_VARIABLES`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShardSpec {
    /// Shard `index` of `count`.
    Fixed {
        /// I, below `count`.
        index: usize,
        /// N ≥ 1.
        count: usize,
    },
    /// Shard I of `count`, I from the environment.
    Env {
        /// N ≥ 1.
        count: usize,
    },
}

fn count_of(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(0) => Err("the count of shards N must be at least 1 (got 0)".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!(
            "the count of shards N must be a whole number (got {s:?})"
        )),
    }
}

impl FromStr for ShardSpec {
    type Err = String;
    /// `I/N` (0 ≤ I < N) or `env:N`.
    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(n) = s.strip_prefix("env:") {
            return Ok(ShardSpec::Env {
                count: count_of(n)?,
            });
        }
        let Some((i, n)) = s.split_once('/') else {
            return Err(format!(
                "{s:?} is not a shard: I/N (e.g. 0/4, the runs whose index ≡ I mod N) or env:N (I from {})",
                SHARD_VARIABLES.join(", ")
            ));
        };
        let count = count_of(n)?;
        let index = i
            .trim()
            .parse::<usize>()
            .map_err(|_| format!("the shard I must be a whole number (got {i:?})"))?;
        if index >= count {
            return Err(format!(
                "the shard I must be below N = {count}: shards are 0..={} (got {index})",
                count - 1
            ));
        }
        Ok(ShardSpec::Fixed { index, count })
    }
}

impl fmt::Display for ShardSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ShardSpec::Fixed { index, count } => write!(f, "{index}/{count}"),
            ShardSpec::Env { count } => write!(f, "env:{count}"),
        }
    }
}

impl ShardSpec {
    /// The shard, I read through `var` for `env:N`: (I, N).
    pub fn resolve(&self, var: impl Fn(&str) -> Option<String>) -> Result<(usize, usize), String> {
        match *self {
            ShardSpec::Fixed { index, count } => Ok((index, count)),
            ShardSpec::Env { count } => {
                let Some((name, value)) =
                    SHARD_VARIABLES.iter().find_map(|&n| var(n).map(|v| (n, v)))
                else {
                    return Err(format!(
                        "--shard env:{count}: none of {} is set (the shard's index I, 0..={})",
                        SHARD_VARIABLES.join(", "),
                        count - 1
                    ));
                };
                let index: usize = value.trim().parse().map_err(|_| {
                    format!("--shard env:{count}: {name}={value:?} is not a whole number")
                })?;
                if index >= count {
                    return Err(format!(
                        "--shard env:{count}: {name}={index} is not a shard of {count} (0..={}; a Slurm array is --array=0-{})",
                        count - 1,
                        count - 1
                    ));
                }
                Ok((index, count))
            }
        }
    }
}

/// A list of run indices as given: `3,5-9` (single indices and inclusive ranges).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunList(pub Vec<usize>);

impl FromStr for RunList {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let mut runs = Vec::new();
        for part in s.split(',').map(str::trim) {
            let index = |t: &str| {
                t.trim()
                    .parse::<usize>()
                    .map_err(|_| format!("{t:?} in {s:?} is not a run index (e.g. 3,5-9)"))
            };
            if part.is_empty() {
                return Err(format!("{s:?} has an empty entry (e.g. 3,5-9)"));
            }
            match part.split_once('-') {
                Some((a, b)) => {
                    let (a, b) = (index(a)?, index(b)?);
                    if a > b {
                        return Err(format!("the range {part} in {s:?} runs backwards"));
                    }
                    runs.extend(a..=b);
                }
                None => runs.push(index(part)?),
            }
        }
        runs.sort_unstable();
        runs.dedup();
        Ok(RunList(runs))
    }
}

/// `3,5-9`: indices (sorted) written as `--runs` takes them.
pub fn ranges(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < indices.len() {
        let start = indices[i];
        let mut end = start;
        while i + 1 < indices.len() && indices[i + 1] == end + 1 {
            i += 1;
            end = indices[i];
        }
        parts.push(if end == start {
            start.to_string()
        } else {
            format!("{start}-{end}")
        });
        i += 1;
    }
    parts.join(",")
}

/// Which runs one process runs.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Selection {
    /// Every run: the sweep also writes sweep.csv, its figures and report.md.
    #[default]
    All,
    /// The runs whose index ≡ `index` mod `count`.
    Shard {
        /// I.
        index: usize,
        /// N.
        count: usize,
    },
    /// These runs (sorted, no repeats).
    Runs(Vec<usize>),
}

impl Selection {
    /// Whether run `i` is selected.
    pub fn has(&self, i: usize) -> bool {
        match self {
            Selection::All => true,
            Selection::Shard { index, count } => i % count == *index,
            Selection::Runs(r) => r.binary_search(&i).is_ok(),
        }
    }

    /// A part of the sweep: it writes only its runs' directories, never a shared file.
    pub fn is_part(&self) -> bool {
        !matches!(self, Selection::All)
    }

    /// Checks the selection against a sweep of `runs` runs: an index of `--runs` beyond it
    /// is refused, naming the option and the value.
    pub fn check(&self, runs: usize) -> Result<(), String> {
        if let Selection::Runs(r) = self
            && let Some(&bad) = r.iter().find(|&&i| i >= runs)
        {
            return Err(format!(
                "--runs {}: {bad} is not a run of this sweep (runs 0..={})",
                ranges(r),
                runs.saturating_sub(1)
            ));
        }
        Ok(())
    }
}

impl fmt::Display for Selection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Selection::All => write!(f, "every run"),
            Selection::Shard { index, count } => write!(f, "shard {index}/{count}"),
            Selection::Runs(r) => write!(f, "runs {}", ranges(r)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_refuse_what_is_not_one() {
        assert_eq!(
            "2/4".parse::<ShardSpec>(),
            Ok(ShardSpec::Fixed { index: 2, count: 4 })
        );
        assert_eq!(
            "env:400".parse::<ShardSpec>(),
            Ok(ShardSpec::Env { count: 400 })
        );
        for (bad, says) in [
            ("4/4", "below N = 4"),
            ("1/0", "at least 1"),
            ("a/2", "\"a\""),
            ("3", "is not a shard"),
            ("env:", "whole number"),
            ("env:x", "\"x\""),
            ("-1/2", "\"-1\""),
        ] {
            let e = bad.parse::<ShardSpec>().unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn env_shards_read_the_first_variable_set_and_check_it() {
        let env = |pairs: &'static [(&'static str, &'static str)]| {
            move |n: &str| {
                pairs
                    .iter()
                    .find(|(k, _)| *k == n)
                    .map(|(_, v)| v.to_string())
            }
        };
        let spec = ShardSpec::Env { count: 4 };
        assert_eq!(
            spec.resolve(env(&[("SLURM_ARRAY_TASK_ID", "3")])),
            Ok((3, 4))
        );
        assert_eq!(
            spec.resolve(env(&[("JOB_COMPLETION_INDEX", "0")])),
            Ok((0, 4))
        );
        assert_eq!(
            spec.resolve(env(&[("JOB_COMPLETION_INDEX", "1"), ("SHOAL_SHARD", "2")])),
            Ok((2, 4))
        );
        let e = spec
            .resolve(env(&[("SLURM_ARRAY_TASK_ID", "4")]))
            .unwrap_err();
        assert!(
            e.contains("SLURM_ARRAY_TASK_ID=4") && e.contains("--array=0-3"),
            "{e}"
        );
        let e = spec.resolve(env(&[("SHOAL_SHARD", "x")])).unwrap_err();
        assert!(e.contains("SHOAL_SHARD=\"x\""), "{e}");
        let e = spec.resolve(env(&[])).unwrap_err();
        assert!(
            e.contains("none of SHOAL_SHARD, SLURM_ARRAY_TASK_ID, JOB_COMPLETION_INDEX"),
            "{e}"
        );
    }

    #[test]
    fn run_lists_parse_and_write_back_as_ranges() {
        let r: RunList = "9, 3,5-8,5".parse().unwrap();
        assert_eq!(r.0, vec![3, 5, 6, 7, 8, 9]);
        assert_eq!(ranges(&r.0), "3,5-9");
        assert_eq!(ranges(&[]), "");
        assert_eq!(ranges(&[0, 2, 4, 5]), "0,2,4-5");
        for bad in ["", "3,", "5-3", "x", "1-x"] {
            assert!(bad.parse::<RunList>().is_err(), "{bad}");
        }
        let s = Selection::Runs(vec![1, 12]);
        assert!(
            s.check(12)
                .unwrap_err()
                .contains("12 is not a run of this sweep (runs 0..=11)")
        );
        assert!(s.check(13).is_ok());
    }

    #[test]
    fn the_shards_of_a_sweep_cover_every_run_once() {
        for count in 1..6 {
            for i in 0..23 {
                let owners = (0..count)
                    .filter(|&index| Selection::Shard { index, count }.has(i))
                    .count();
                assert_eq!(owners, 1, "run {i} of {count} shards");
            }
        }
    }
}
