//! The command lines of the `supervisor` tests: runs of a shipped topology (the paper's
//! scenario on the ring unless said otherwise), isolated iceoryx2 environments for the
//! multi-process ones, runs in the background and stopped by a signal.

use std::path::{Path, PathBuf};
use std::process::{Child, Output, Stdio};

/// A `supervisor` run's command line, built up:
/// `--topology T [--duration-s D] EXTRA… --out OUT [--quiet]`.
#[derive(Debug, Clone)]
pub struct Args {
    topology: String,
    duration_s: Option<String>,
    extra: Vec<String>,
    out: PathBuf,
    quiet: bool,
}

impl Args {
    /// `--topology TOPOLOGY --out OUT`: a topology file, a generated one (`ring:20`).
    pub fn new(topology: &str, out: &Path) -> Self {
        Self {
            topology: topology.into(),
            duration_s: None,
            extra: Vec::new(),
            out: out.to_path_buf(),
            quiet: false,
        }
    }

    /// `--topology topologies/ring.toml --out OUT`.
    pub fn ring(out: &Path) -> Self {
        Self::new("topologies/ring.toml", out)
    }

    /// … `--duration-s D`.
    pub fn duration_s(mut self, d: &str) -> Self {
        self.duration_s = Some(d.into());
        self
    }

    /// … `--in-process`.
    pub fn in_process(self) -> Self {
        self.with(&["--in-process"])
    }

    /// … and `extra`, in this order after what came before.
    pub fn with<S: AsRef<str>>(mut self, extra: &[S]) -> Self {
        self.extra
            .extend(extra.iter().map(|s| s.as_ref().to_string()));
        self
    }

    /// … `--iox-prefix`, `--iox-root` and `--run-id` of test group `group`'s run `tag`
    /// ([`iox_args`]).
    pub fn iox(self, group: &str, tag: &str, dir: &Path) -> Self {
        self.with(&iox_args(group, tag, dir))
    }

    /// … `--quiet`.
    pub fn quiet(mut self) -> Self {
        self.quiet = true;
        self
    }

    /// The arguments.
    pub fn to_vec(&self) -> Vec<String> {
        let mut a = vec!["--topology".to_string(), self.topology.clone()];
        if let Some(d) = &self.duration_s {
            a.extend(["--duration-s".into(), d.clone()]);
        }
        a.extend(self.extra.iter().cloned());
        a.extend(["--out".into(), self.out.display().to_string()]);
        if self.quiet {
            a.push("--quiet".into());
        }
        a
    }

    /// The `supervisor` with these arguments, waited for.
    pub fn output(&self) -> Output {
        super::supervisor(&self.to_vec())
    }

    /// The `supervisor` with these arguments, waited for; it must succeed.
    pub fn succeed(&self) -> Output {
        let o = self.output();
        assert!(
            o.status.success(),
            "{:?}: {}",
            self.to_vec(),
            super::stderr(&o)
        );
        o
    }

    /// The `supervisor` with these arguments in the background, its stderr piped.
    pub fn spawn(&self) -> Child {
        spawn(&self.to_vec())
    }
}

/// `--topology topologies/ring.toml --duration-s T EXTRA… --out OUT --quiet`.
pub fn run_args(extra: &[&str], duration_s: &str, out: &Path) -> Vec<String> {
    Args::ring(out)
        .duration_s(duration_s)
        .with(extra)
        .quiet()
        .to_vec()
}

/// The `supervisor` with [`run_args`], waited for.
pub fn run(extra: &[&str], duration_s: &str, out: &Path) -> Output {
    super::supervisor(&run_args(extra, duration_s, out))
}

/// A 300 s run of [`run_args`] in the background (multi-process in test group `group`'s
/// isolated environment with `iox` = (tag, dir), else `extra` says how).
pub fn spawn_300_s(group: &str, extra: &[&str], out: &Path, iox: Option<(&str, &Path)>) -> Child {
    let mut args = run_args(extra, "300", out);
    if let Some((tag, dir)) = iox {
        args.extend(iox_args(group, tag, dir));
    }
    spawn(&args)
}

/// W̄ of an in-process learning run of the `supervisor` on the ring for `duration_s`, into
/// `dir/learn` (a whole run directory): returns `dir/learn/weights`.
pub fn learn_weights(dir: &Path, duration_s: &str) -> PathBuf {
    let out = dir.join("learn");
    Args::ring(&out)
        .duration_s(duration_s)
        .in_process()
        .quiet()
        .succeed();
    out.join("weights")
}

/// Nothing of test group `group`'s run `tag` is left in /dev/shm.
pub fn assert_left_nothing(group: &str, tag: &str) {
    assert_eq!(
        super::shm_files(&iox_prefix(group, tag)),
        Vec::<String>::new(),
        "{group}/{tag}: left in /dev/shm"
    );
}

/// The iceoryx2 prefix of test group `group`'s run `tag` in this process.
pub fn iox_prefix(group: &str, tag: &str) -> String {
    format!("shoal_{group}{}_{tag}_", std::process::id())
}

/// An isolated iceoryx2 prefix, root (under `dir`) and run id (`GROUP-TAG`) for a
/// multi-process run.
pub fn iox_args(group: &str, tag: &str, dir: &Path) -> Vec<String> {
    vec![
        "--iox-prefix".into(),
        iox_prefix(group, tag),
        "--iox-root".into(),
        dir.join("iox").display().to_string(),
        "--run-id".into(),
        format!("{group}-{tag}"),
    ]
}

/// The `agent` binary is beside the supervisor, where the supervisor looks for it (the
/// workspace's build puts it there).
pub fn assert_agent_built() {
    let agent = super::supervisor_bin().with_file_name("agent");
    assert!(
        agent.is_file(),
        "{} is missing: run the workspace's tests (cargo nextest run --workspace)",
        agent.display()
    );
}

/// `supervisor ARGS` in the repository root, in the background, its stderr piped.
pub fn spawn(args: &[String]) -> Child {
    super::supervisor_command()
        .args(args)
        .stderr(Stdio::piped())
        .spawn()
        .expect("the supervisor starts")
}

/// SIGINT to `child`, which must stop with 130 (`what` names it in the failure).
pub fn sigint(child: Child, what: &str) {
    assert!(super::signal(child.id(), super::SIGINT), "{what}: SIGINT");
    let o = child.wait_with_output().expect("the child ends");
    assert_eq!(o.status.code(), Some(130), "{what}: {}", super::stderr(&o));
}
