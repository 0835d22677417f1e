//! Helpers shared by shoal's tests and benchmarks (a dev-dependency only): where the
//! repository and the built binaries are, the shipped topologies and plans on them, runs
//! through the library's entry point, learned W̄ to restart agents with, an isolated
//! iceoryx2 environment, free loopback ports, signals to processes, and the Python checks of
//! `run.mcap`. The `supervisor`'s command lines are [`cli`], sweep files and tables
//! [`sweep`], agents killed from outside [`chaos`], host daemons of a multi-host test
//! [`cluster`].

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use shoal::config::plan::Plan;
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::controller::Mode;
use shoal::model::weights::Knowledge;
use shoal::output::Outputs;
use shoal::output::metrics::Summary;
use shoal::run::error::RunError;
use shoal::run::ipc::{IpcOptions, MultiProcess};
use shoal::run::{Backend, Run};
use shoal::world::topology::Topology;

pub mod chaos;
pub mod cli;
pub mod cluster;
pub mod portable;
pub mod sweep;

/// The step timeout of the tests' multi-process runs ([`Iox::mp`]), s.
pub const STEP_TIMEOUT_S: u64 = 20;
/// How often the helpers that wait for a file or a process look again, ms.
pub const POLL_MS: u64 = 10;

/// The repository root (where the shipped scenarios and topologies are, and where the
/// binaries' tests run their commands).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .expect("tests/support is two levels below the root")
        .to_path_buf()
}

/// A shipped topology, e.g. `"ring"`, and its path as a source.
pub fn topology(name: &str) -> (Topology, String) {
    let path = root().join("topologies").join(format!("{name}.toml"));
    (
        Topology::load(&path).expect("shipped topology is valid"),
        path.display().to_string(),
    )
}

/// A built binary of the workspace (`agent`, `supervisor`, `shoal-host`): beside the test
/// or bench binary's own directory (`target/<profile>/deps/…` → `target/<profile>/NAME`).
/// Panics, naming the command that builds it, if it is not there.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary");
    let dir = exe
        .ancestors()
        .find(|d| d.join(name).is_file())
        .unwrap_or_else(|| {
            panic!(
                "{name} is not built beside {}: cargo build --release --workspace --all-features",
                exe.display()
            )
        });
    dir.join(name)
}

/// Runs `bin ARGS` in the repository root.
pub fn command_output<S: AsRef<OsStr>>(bin: &Path, args: &[S]) -> Output {
    Command::new(bin)
        .current_dir(root())
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{} runs: {e}", bin.display()))
}

/// The built `supervisor` (whatever features the build gave it).
pub fn supervisor_bin() -> PathBuf {
    bin("supervisor")
}

/// The `supervisor` as a command to be given its arguments, in the repository root.
pub fn supervisor_command() -> Command {
    let mut c = Command::new(supervisor_bin());
    c.current_dir(root());
    c
}

/// Runs `supervisor ARGS` in the repository root.
pub fn supervisor<S: AsRef<OsStr>>(args: &[S]) -> Output {
    command_output(&supervisor_bin(), args)
}

/// What a command printed on stderr.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The files in /dev/shm whose names start with `prefix`.
pub fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// How many lines `file` has (none if it cannot be read).
pub fn line_count(file: &Path) -> usize {
    std::fs::read_to_string(file)
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

/// Waits until `file` has at least `lines` lines (a run's CSV as it is written), for at most
/// `timeout_s`.
pub fn wait_for_lines(file: &Path, lines: usize, timeout_s: u64) {
    let t0 = std::time::Instant::now();
    while line_count(file) < lines && t0.elapsed().as_secs() < timeout_s {
        std::thread::sleep(Duration::from_millis(POLL_MS));
    }
}

/// `summary.json` of the run directory `dir`.
pub fn summary_json(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json"))
        .unwrap_or_else(|e| panic!("{}/summary.json: {e}", dir.display()));
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The final state's SHA-256 in the run directory `dir`'s summary.json.
pub fn final_sha(dir: &Path) -> String {
    summary_json(dir)["final_state_sha256"]
        .as_str()
        .expect("final_state_sha256")
        .to_string()
}

/// The steps of each agent's rows in `OUT/telemetry.csv` (index i − 1; rows every step of
/// `dt_s`), in file order: `0..steps` for every agent when no row was lost or duplicated.
pub fn telemetry_steps(out: &Path, dt_s: f64, agents: usize) -> Vec<Vec<u64>> {
    let text = std::fs::read_to_string(out.join("telemetry.csv")).expect("telemetry.csv");
    let mut steps = vec![Vec::new(); agents];
    for line in text.lines().skip(1) {
        let mut f = line.split(',');
        let t: f64 = f.next().unwrap().parse().unwrap();
        let agent: usize = f.next().unwrap().parse().unwrap();
        steps[agent - 1].push((t / dt_s).round() as u64);
    }
    steps
}

/// Runs supervisor/tests/check_mcap.py on a run directory with `args` (`--status S`,
/// `--log TEXT`); panics with what it printed unless it passes, and returns its report line.
pub fn check_mcap(run: &Path, args: &[&str]) -> String {
    python_check("check_mcap.py", run, args, "the mcap packages")
}

/// Runs supervisor/tests/check_rerun.py on a completed run's directory: what Rerun's own
/// MCAP importer makes of run.mcap; panics with what it printed unless it passes, and
/// returns its report.
pub fn check_rerun(run: &Path) -> String {
    python_check("check_rerun.py", run, &[], "rerun-sdk")
}

fn python_check(script: &str, run: &Path, args: &[&str], packages: &str) -> String {
    let o = Command::new("python3")
        .arg(root().join("supervisor/tests").join(script))
        .arg(run)
        .args(args)
        .output()
        .expect("python3 runs");
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{script} {} {args:?}: {out}{}\n({packages} come with the README's test command)",
        run.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// A learning plan for `s` on the shipped topology `topo`.
pub fn learn_plan(s: Scenario, topo: &str) -> Plan {
    plan_on(s, topo, Mode::Learn, None)
}

/// A plan for `scenario` on the shipped topology `topo` (`"ring"`), in `mode` with W̄ from
/// `weights`.
pub fn plan_on(scenario: Scenario, topo: &str, mode: Mode, weights: Option<&Path>) -> Plan {
    let (t, tsrc) = topology(topo);
    Plan::new(scenario, PAPER_SOURCE, t, &tsrc, mode, weights).expect("valid plan")
}

/// The paper's scenario for `duration_s` on the shipped ring, in `mode` with W̄ from
/// `weights`.
pub fn paper_ring_plan(mode: Mode, duration_s: f64, weights: Option<&Path>) -> Plan {
    let mut s = Scenario::paper();
    s.duration_s = duration_s;
    plan_on(s, "ring", mode, weights)
}

/// The outputs the tests' runs write into `out`: every file, but not the figures.
pub fn outputs(out: &Path) -> Outputs {
    Outputs::files(out)
}

/// Runs `plan` on `backend` through the entry point into `out` (every file but the figures),
/// calling `progress(k)` after every step k.
pub fn run_on(
    plan: &Plan,
    backend: Backend,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    Run::new(plan.clone(), backend, outputs(out))?
        .execute(progress)
        .map(|o| o.summary)
}

/// Runs `plan` in-process into `out`.
pub fn run_in_process(plan: &Plan, out: &Path) -> Result<Summary, RunError> {
    run_on(plan, Backend::InProcess, out, &mut |_| {})
}

/// [`run_in_process`], calling `progress(k)` after every step k.
pub fn run_in_process_with(
    plan: &Plan,
    out: &Path,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    run_on(plan, Backend::InProcess, out, progress)
}

/// Runs `plan` with one process per agent into `out`.
pub fn run_multi_process(plan: &Plan, out: &Path, mp: &MultiProcess) -> Result<Summary, RunError> {
    run_on(plan, Backend::MultiProcess(mp.clone()), out, &mut |_| {})
}

/// [`run_multi_process`], calling `progress(k)` after every step k.
pub fn run_multi_process_with(
    plan: &Plan,
    out: &Path,
    mp: &MultiProcess,
    progress: &mut dyn FnMut(u64),
) -> Result<Summary, RunError> {
    run_on(plan, Backend::MultiProcess(mp.clone()), out, progress)
}

/// An isolated iceoryx2 environment: a unique prefix and root, checked empty and removed
/// at the end.
pub struct Iox {
    /// The run's id, prefix and root.
    pub opts: IpcOptions,
    _root: tempfile::TempDir,
}

impl Iox {
    /// The environment of the test `tag` (unique within the test binary).
    pub fn new(tag: &str) -> Self {
        let root = tempfile::tempdir().expect("a temporary directory");
        let opts = IpcOptions {
            run_id: format!("test-{tag}"),
            prefix: Some(format!("shoal_t{}_{tag}_", std::process::id())),
            root: Some(root.path().join("iox")),
        };
        Self { opts, _root: root }
    }

    /// Multi-process options in this environment, the built `agent` binary, a step timeout of
    /// [`STEP_TIMEOUT_S`].
    pub fn mp(&self) -> MultiProcess {
        let mut mp = MultiProcess::new(bin("agent"), self.opts.clone());
        mp.step_timeout = Duration::from_secs(STEP_TIMEOUT_S);
        mp
    }

    /// Shared-memory files of this prefix other than iceoryx2's per-prefix management
    /// segment, and what is left under the root.
    pub fn leftovers(&self) -> Vec<String> {
        let prefix = self.opts.prefix.clone().expect("a prefix");
        let mut left: Vec<String> = shm_files(&prefix)
            .into_iter()
            .filter(|n| !n.ends_with("global_mgmt"))
            .collect();
        left.extend(iox_root_leftovers(&self.opts.root.clone().expect("a root")));
        left.sort();
        left
    }
}

/// What is left in the `services/` and `nodes/` folders of the iceoryx2 root `root`
/// (`services/NAME`, …), sorted.
pub fn iox_root_leftovers(root: &Path) -> Vec<String> {
    let mut left = Vec::new();
    for sub in ["services", "nodes"] {
        if let Ok(rd) = std::fs::read_dir(root.join(sub)) {
            left.extend(rd.filter_map(|e| {
                e.ok()
                    .map(|e| format!("{sub}/{}", e.file_name().to_string_lossy()))
            }));
        }
    }
    left.sort();
    left
}

impl Drop for Iox {
    fn drop(&mut self) {
        // A failed test may leave its run's segments: remove them (the run is over).
        let _ = self
            .opts
            .remove_isolated_leftovers(shoal::run::ipc::service::Existing::NOTHING);
    }
}

/// W̄ of an in-process learning run of the paper's scenario on the ring for `duration_s`,
/// written to `dir/learn/`: returns `dir/learn/weights`, what restarted agents and recall
/// runs reload.
pub fn learn_weights(dir: &Path, duration_s: f64) -> PathBuf {
    let out = dir.join("learn");
    let mut outputs = Outputs::summary_only(&out);
    outputs.weights = true;
    Run::new(
        paper_ring_plan(Mode::Learn, duration_s, None),
        Backend::InProcess,
        outputs,
    )
    .and_then(|r| r.execute(&mut |_| {}))
    .expect("a learning run");
    out.join("weights")
}

/// `s` with §16's lockstep as first decided (`scenarios/paper-zoh.toml`): one 1 ms step of
/// one substep, zero-order hold, outputs every 10 ms. For tests of the lockstep's own
/// mechanics at h = 1 ms.
pub fn zoh_1ms(mut s: Scenario) -> Scenario {
    s.dt_s = 0.001;
    s.substeps = 1;
    s.neighbour_hold = shoal::model::observer::NeighbourHold::Zoh;
    s.output.telemetry_interval_s = 0.01;
    s.metrics.approx_sample_interval_s = 0.01;
    s
}

/// W̄ = 0 for agent 1 on `s`'s lattice: the constant-weight law with no network, for tests
/// that start an agent with `Agent::rejoin` at a chosen observer state.
pub fn zero_knowledge(s: &Scenario) -> Knowledge {
    let n = 3 * (s.lattice.points_per_axis as usize).pow(3);
    Knowledge {
        agent: 1,
        lattice: s.lattice,
        window_s: [0.0, 1.0],
        samples: 1,
        weights: vec![0.0; n],
    }
}

/// A key file `name` in `dir` holding `bytes`, with permissions `mode` (`0o600`: only its
/// owner may read it, as shoal asks of a key file).
pub fn key_file(dir: &Path, name: &str, bytes: &[u8], mode: u32) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
    p
}

/// A TCP port on 127.0.0.1 that nobody listened on a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a loopback port")
        .port()
}

/// A UDP port on 127.0.0.1 that nobody used a moment ago (a QUIC endpoint's).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a loopback port")
        .port()
}

/// Sends signal `sig` (`libc::SIGKILL`, …) to process `pid`; whether it was delivered.
pub fn signal(pid: u32, sig: i32) -> bool {
    // SAFETY: kill(2) takes a pid and a signal number and touches no memory of ours.
    unsafe { libc::kill(pid as i32, sig) == 0 }
}

pub use libc::{SIGCONT, SIGINT, SIGKILL, SIGSTOP, SIGTERM};
