//! Knowledge reuse: W̄ = mean of Ŵ(t) over a window after learning (eq. 34), and the files
//! that carry it to a recall run (eq. 42) or to a restarted agent.
//!
//! [`WindowMean`] averages Ŵ(t_k) over the step boundaries t_k in [t_a, t_b] (the discrete
//! mean; model-decisions §12). [`Knowledge`] is one agent's W̄ with what is needed to check it
//! on load.
//!
//! File format (`agent-<id>.wbar`), little-endian:
//! ```text
//! magic  b"SHOALWB\0"                       8 bytes
//! format_version u32                         4 bytes (currently 1)
//! body   postcard(KnowledgeBody)             agent id, lattice spec, window, samples, W̄
//! sha256 of every byte before it            32 bytes
//! ```
//! Files are written to a temporary name in the same directory, fsynced, renamed over the
//! final name and the directory fsynced, so a reader sees either no file or a whole one.
//! Loading checks, in order: the file exists, its size, the magic, the checksum, the format
//! version, the body, the agent id, the lattice; each failure is its own [`WeightsError`]
//! naming the file.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::model::rbf::{self, LatticeSpec, Weights};

/// The file magic.
pub const MAGIC: [u8; 8] = *b"SHOALWB\0";
/// The current format version.
pub const FORMAT_VERSION: u32 = 1;

/// Errors reading or writing knowledge files.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// No file for this agent.
    #[error(
        "{file}: no weights file for agent {agent} (run a learning run first: --mode learn writes OUT/weights/)"
    )]
    Missing {
        /// The expected file.
        file: PathBuf,
        /// The agent.
        agent: u32,
    },
    /// Reading or writing failed.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not a whole, intact weights file.
    #[error("{file}: corrupt weights file: {reason}")]
    Corrupt {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Written by an incompatible version of shoal.
    #[error(
        "{file}: weights format version {found} is not supported (this shoal reads version {FORMAT_VERSION})"
    )]
    UnsupportedVersion {
        /// The file.
        file: PathBuf,
        /// The version in the file.
        found: u32,
    },
    /// The file belongs to another agent.
    #[error("{file}: holds the weights of agent {found}, expected agent {expected}")]
    WrongAgent {
        /// The file.
        file: PathBuf,
        /// The agent asked for.
        expected: u32,
        /// The agent in the file.
        found: u32,
    },
    /// The file was learned on a different lattice.
    #[error("{file}: learned on lattice {found:?}, but this scenario's lattice is {expected:?}")]
    WrongLattice {
        /// The file.
        file: PathBuf,
        /// This scenario's lattice.
        expected: Box<LatticeSpec>,
        /// The file's lattice.
        found: Box<LatticeSpec>,
    },
}

/// Running sum of Ŵ(t_k) over the steps k in [first, last].
#[derive(Debug, Clone, PartialEq)]
pub struct WindowMean {
    first: u64,
    last: u64,
    sum: Weights,
    count: u64,
}

impl WindowMean {
    /// A window over steps `first..=last` for weight vectors of length `len`.
    pub fn new(first: u64, last: u64, len: usize) -> Self {
        Self {
            first,
            last,
            sum: rbf::zero_weights(len),
            count: 0,
        }
    }

    /// The window [t_a, t_b] in seconds as steps of `dt`: the step boundaries inside it.
    pub fn for_window(window_s: [f64; 2], dt: f64, len: usize) -> Self {
        let (first, last) = crate::check::window_steps(window_s, dt);
        Self::new(first, last, len)
    }

    /// If step `k` is in the window, the sum to add Ŵ(t_k) into (and counts it).
    pub fn slot(&mut self, k: u64) -> Option<&mut [f64]> {
        (self.first..=self.last).contains(&k).then(|| {
            self.count += 1;
            self.sum.as_mut_slice()
        })
    }

    /// Adds Ŵ(t_k) if step `k` is in the window.
    pub fn add(&mut self, k: u64, w: &[f64]) {
        if let Some(sum) = self.slot(k) {
            for (s, v) in sum.iter_mut().zip(w) {
                *s += v;
            }
        }
    }

    /// How many samples were added.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// W̄, or `None` if no step fell in the window.
    pub fn mean(&self) -> Option<Vec<f64>> {
        (self.count > 0).then(|| {
            let inv = 1.0 / self.count as f64;
            self.sum.iter().map(|s| s * inv).collect()
        })
    }
}

/// One agent's learned knowledge W̄.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Knowledge {
    /// The agent it was learned by.
    pub agent: u32,
    /// The lattice it was learned on.
    pub lattice: LatticeSpec,
    /// [t_a, t_b] of the averaging window, seconds.
    pub window_s: [f64; 2],
    /// Number of Ŵ samples averaged.
    pub samples: u64,
    /// W̄, output-major (3 · P³ values).
    pub weights: Vec<f64>,
}

/// A W̄ file of this postcard body: the magic, the format version, the body, and the
/// SHA-256 of all that (the fuzz harness frames arbitrary bodies with it).
pub fn file_bytes(body: &[u8]) -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(body);
    let digest = Sha256::digest(&bytes);
    bytes.extend_from_slice(&digest);
    bytes
}

/// The file name of agent `agent`'s weights.
pub fn file_name(agent: u32) -> String {
    format!("agent-{agent}.wbar")
}

impl Knowledge {
    /// Encodes the file bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        file_bytes(&postcard::to_stdvec(self).expect("knowledge encodes"))
    }

    /// Decodes and checks file bytes; `file` names the file in errors.
    pub fn from_bytes(bytes: &[u8], file: &Path) -> Result<Self, WeightsError> {
        let corrupt = |reason: String| WeightsError::Corrupt {
            file: file.to_path_buf(),
            reason,
        };
        if bytes.len() < MAGIC.len() + 4 + 32 {
            return Err(corrupt(format!("only {} bytes (truncated?)", bytes.len())));
        }
        if bytes[..8] != MAGIC {
            return Err(corrupt("not a shoal weights file (bad magic)".into()));
        }
        let (content, digest) = bytes.split_at(bytes.len() - 32);
        if Sha256::digest(content).as_slice() != digest {
            return Err(corrupt("checksum mismatch (truncated or modified)".into()));
        }
        let version = u32::from_le_bytes(content[8..12].try_into().expect("4 bytes"));
        if version != FORMAT_VERSION {
            return Err(WeightsError::UnsupportedVersion {
                file: file.to_path_buf(),
                found: version,
            });
        }
        let (k, rest): (Knowledge, _) = postcard::take_from_bytes(&content[12..])
            .map_err(|e| corrupt(format!("cannot decode: {e}")))?;
        if !rest.is_empty() {
            return Err(corrupt(format!("{} unexpected trailing bytes", rest.len())));
        }
        let [a, b] = k.window_s;
        if !(a.is_finite() && b.is_finite() && 0.0 <= a && a <= b) || k.samples == 0 {
            return Err(corrupt(format!(
                "learning window [{a}, {b}] s with {} samples is not a window W-bar was averaged over",
                k.samples
            )));
        }
        // The lattice before its size: P from a file may be any u32 (and 3·P³ overflow).
        let mut problems = crate::check::Problems::default();
        k.lattice.check("lattice", &mut problems);
        if !problems.is_empty() {
            return Err(corrupt(format!(
                "not a lattice W-bar is learned on: {}",
                problems.0.join("; ")
            )));
        }
        let p = k.lattice.points_per_axis as usize;
        if k.weights.len() != 3 * p * p * p {
            return Err(corrupt(format!(
                "{} weights for a {p}^3 lattice (expected {})",
                k.weights.len(),
                3 * p * p * p
            )));
        }
        if let Some(i) = k.weights.iter().position(|w| !w.is_finite()) {
            return Err(corrupt(format!(
                "weight {i} is not finite ({})",
                k.weights[i]
            )));
        }
        Ok(k)
    }

    /// Writes `dir/agent-<id>.wbar` atomically (temporary file, fsync, rename, fsync of
    /// the directory). Returns the path.
    pub fn save(&self, dir: &Path) -> Result<PathBuf, WeightsError> {
        let path = dir.join(file_name(self.agent));
        write_atomic(&path, &self.to_bytes()).map_err(|source| WeightsError::Io {
            file: path.clone(),
            source,
        })?;
        Ok(path)
    }

    /// Loads `dir/agent-<id>.wbar` and checks it is agent `agent`'s, on `lattice`.
    pub fn load(dir: &Path, agent: u32, lattice: &LatticeSpec) -> Result<Self, WeightsError> {
        let path = dir.join(file_name(agent));
        let bytes = std::fs::read(&path).map_err(|source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                WeightsError::Missing {
                    file: path.clone(),
                    agent,
                }
            } else {
                WeightsError::Io {
                    file: path.clone(),
                    source,
                }
            }
        })?;
        Self::decode_for(&bytes, &path, agent, lattice)
    }

    /// Decodes and checks bytes that must be agent `agent`'s W̄ on `lattice` (a file's, or
    /// what a host sent); `file` names them in errors.
    pub fn decode_for(
        bytes: &[u8],
        file: &Path,
        agent: u32,
        lattice: &LatticeSpec,
    ) -> Result<Self, WeightsError> {
        let k = Self::from_bytes(bytes, file)?;
        if k.agent != agent {
            return Err(WeightsError::WrongAgent {
                file: file.to_path_buf(),
                expected: agent,
                found: k.agent,
            });
        }
        if k.lattice != *lattice {
            return Err(WeightsError::WrongLattice {
                file: file.to_path_buf(),
                expected: Box::new(*lattice),
                found: Box::new(k.lattice),
            });
        }
        Ok(k)
    }
}

/// Writes `bytes` to `path` so that readers see the old file, or no file, or the whole new
/// one: temporary file in the same directory, fsync, rename, fsync of the directory.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        if let Ok(d) = File::open(dir) {
            d.sync_all()?;
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// The directory inside a run's `OUT/` that a learning run's W̄ files are written into
/// before the run completes. Only a run that completes turns it into `OUT/weights/`
/// ([`publish_staged`]), so an interrupted run leaves either no new weights or all of them.
pub const STAGING_DIR: &str = "weights.partial";

/// Makes `OUT/weights.partial/` the run's `OUT/weights/`: one rename of the directory if
/// `weights/` is absent or empty, else file by file (each rename atomic), then fsync.
pub fn publish_staged(out: &Path) -> std::io::Result<()> {
    let staged = out.join(STAGING_DIR);
    let dst = out.join("weights");
    if dst.is_dir() && std::fs::remove_dir(&dst).is_err() {
        // weights/ holds other files: move ours in one by one.
        for e in std::fs::read_dir(&staged)? {
            let p = e?.path();
            if let Some(name) = p.file_name() {
                std::fs::rename(&p, dst.join(name))?;
            }
        }
        std::fs::remove_dir(&staged)?;
        File::open(&dst)?.sync_all()?;
    } else {
        std::fs::rename(&staged, &dst)?;
    }
    File::open(out)?.sync_all()
}

/// Removes `OUT/weights.partial/` (a run that did not complete), if present.
pub fn discard_staged(out: &Path) {
    let _ = std::fs::remove_dir_all(out.join(STAGING_DIR));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(agent: u32) -> Knowledge {
        let lattice = LatticeSpec {
            points_per_axis: 4,
            lower: [-1.0; 3],
            upper: [1.0; 3],
            width: 0.5,
        };
        Knowledge {
            agent,
            lattice,
            window_s: [8.0, 10.0],
            samples: 2001,
            weights: (0..3 * 64).map(|i| libm::sin(i as f64)).collect(),
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = tempfile::tempdir().unwrap();
        let k = sample(3);
        let path = k.save(dir.path()).unwrap();
        assert_eq!(path, dir.path().join("agent-3.wbar"));
        let back = Knowledge::load(dir.path(), 3, &k.lattice).unwrap();
        assert_eq!(back, k);
        // No temporary file is left behind.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    /// Found by the fuzzer (issue 24): a file with a well-formed checksum over a lattice of
    /// NaN bounds, or of P = 0, decoded; P near u32::MAX overflowed 3·P³.
    #[test]
    fn a_file_with_a_lattice_no_run_has_is_corrupt() {
        let file = Path::new("odd.wbar");
        for (points, upper) in [(0, 1.0), (u32::MAX, 1.0), (16, f64::NAN)] {
            let mut k = sample(1);
            k.lattice.points_per_axis = points;
            k.lattice.upper[0] = upper;
            let body = postcard::to_stdvec(&k).unwrap();
            let e = Knowledge::from_bytes(&file_bytes(&body), file).unwrap_err();
            assert!(
                matches!(&e, WeightsError::Corrupt { reason, .. } if reason.contains("not a lattice")),
                "{e}"
            );
            assert!(e.to_string().contains("odd.wbar"), "{e}");
        }
    }

    #[test]
    fn each_load_error_is_distinct_and_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let k = sample(2);
        let path = k.save(dir.path()).unwrap();
        let named = |e: WeightsError| {
            assert!(e.to_string().contains("agent-"), "{e}");
            e
        };
        // Missing.
        assert!(matches!(
            named(Knowledge::load(dir.path(), 4, &k.lattice).unwrap_err()),
            WeightsError::Missing { agent: 4, .. }
        ));
        // Wrong lattice.
        let mut other = k.lattice;
        other.width = 0.6;
        assert!(matches!(
            named(Knowledge::load(dir.path(), 2, &other).unwrap_err()),
            WeightsError::WrongLattice { .. }
        ));
        // Wrong agent: agent 2's file renamed to agent 5's.
        std::fs::copy(&path, dir.path().join("agent-5.wbar")).unwrap();
        assert!(matches!(
            named(Knowledge::load(dir.path(), 5, &k.lattice).unwrap_err()),
            WeightsError::WrongAgent {
                expected: 5,
                found: 2,
                ..
            }
        ));
        // Corrupt: one flipped bit.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[40] ^= 0x10;
        std::fs::write(&path, &bytes).unwrap();
        let e = named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err());
        assert!(
            matches!(&e, WeightsError::Corrupt { reason, .. } if reason.contains("checksum")),
            "{e}"
        );
        // Truncated.
        let good = k.to_bytes();
        std::fs::write(&path, &good[..good.len() / 2]).unwrap();
        assert!(matches!(
            named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err()),
            WeightsError::Corrupt { .. }
        ));
        std::fs::write(&path, &good[..10]).unwrap();
        assert!(matches!(
            named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err()),
            WeightsError::Corrupt { .. }
        ));
        // Not ours at all.
        std::fs::write(
            &path,
            b"hello, this is not a weights file at all, not at all",
        )
        .unwrap();
        assert!(
            matches!(named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err()), WeightsError::Corrupt { reason, .. } if reason.contains("magic"))
        );
        // A future format version (with a valid checksum).
        let mut future = good[..good.len() - 32].to_vec();
        future[8..12].copy_from_slice(&2u32.to_le_bytes());
        let digest = Sha256::digest(&future);
        future.extend_from_slice(&digest);
        std::fs::write(&path, &future).unwrap();
        assert!(matches!(
            named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err()),
            WeightsError::UnsupportedVersion { found: 2, .. }
        ));
        // An intact file whose learning window holds no sample, or is no window.
        for (window_s, samples) in [([8.0, 10.0], 0), ([10.0, 8.0], 5), ([f64::NAN, 1.0], 5)] {
            let bad = Knowledge {
                window_s,
                samples,
                ..k.clone()
            };
            std::fs::write(&path, bad.to_bytes()).unwrap();
            let e = named(Knowledge::load(dir.path(), 2, &k.lattice).unwrap_err());
            assert!(
                matches!(&e, WeightsError::Corrupt { reason, .. } if reason.contains("learning window")),
                "{e}"
            );
        }
    }

    #[test]
    fn staged_weights_become_the_weights_directory_whole() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path();
        let staging = out.join(STAGING_DIR);
        std::fs::create_dir_all(&staging).unwrap();
        for a in 1..=3 {
            sample(a).save(&staging).unwrap();
        }
        // An empty weights/ (a previous run's files cleared) is replaced in one rename.
        std::fs::create_dir_all(out.join("weights")).unwrap();
        publish_staged(out).unwrap();
        assert!(!staging.exists());
        for a in 1..=3 {
            assert_eq!(
                Knowledge::load(&out.join("weights"), a, &sample(a).lattice).unwrap(),
                sample(a)
            );
        }
        // A weights/ holding other files: ours are moved in beside them.
        std::fs::write(out.join("weights/notes.txt"), "mine").unwrap();
        std::fs::create_dir_all(&staging).unwrap();
        sample(4).save(&staging).unwrap();
        publish_staged(out).unwrap();
        assert!(
            out.join("weights/notes.txt").is_file() && out.join("weights/agent-4.wbar").is_file()
        );
        // An interrupted run's staging is discarded.
        std::fs::create_dir_all(&staging).unwrap();
        discard_staged(out);
        assert!(!staging.exists());
    }

    #[test]
    fn window_mean_counts_boundaries_inside_the_window() {
        let mut m = WindowMean::for_window([0.5, 1.0], 0.1, 1);
        for k in 0..=10u64 {
            m.add(k, &[k as f64]);
        }
        // Steps 5..=10 are in [0.5, 1.0].
        assert_eq!(m.count(), 6);
        assert_eq!(m.mean().unwrap(), vec![7.5]);
        assert_eq!(WindowMean::new(3, 4, 1).mean(), None);
    }
}
