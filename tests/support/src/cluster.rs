//! What the multi-host tests share (tests/features, with the `hosts` feature): host
//! daemons of a test's own ([`Host`]), hosts files, the runs to compare with, a supervisor
//! read as it runs ([`Running`]). The binaries are the workspace's, built with the feature
//! (`--workspace --all-features`).

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::cli::Args;
use crate::{SIGTERM, bin, free_port, free_udp_port, shm_files, signal, supervisor_command};

/// The step of the paper's scenario, s (the runs' telemetry: a row per agent per step).
pub const DT_S: f64 = 0.02;
/// How long a started daemon may take to listen on its endpoint, s.
pub const LISTEN_TIMEOUT_S: u64 = 20;
/// How long a daemon may take to exit after SIGTERM, s.
pub const STOP_TIMEOUT_S: u64 = 10;
/// How long a run may take to pass a moment of simulated time ([`wait_until_past`]), s.
pub const PROGRESS_TIMEOUT_S: u64 = 120;
/// How long the rest of a finished supervisor's stderr may take to arrive, s.
pub const DRAIN_TIMEOUT_S: u64 = 5;
/// How often a wait for a daemon looks again, ms.
const POLL_MS: u64 = 20;

/// The daemon binary (a workspace build with the `hosts` feature makes it).
pub fn host_bin() -> PathBuf {
    bin("shoal-host")
}

/// A host daemon of a test, stopped (SIGTERM) and checked when dropped.
pub struct Host {
    /// Its name in the hosts file.
    pub name: String,
    /// The zenoh endpoint it listens on (`tcp/127.0.0.1:PORT`, `quic/…`).
    pub endpoint: String,
    /// Its iceoryx2 prefix (of this test and host).
    pub prefix: String,
    /// Its key file.
    pub key: Option<PathBuf>,
    /// The network namespace it runs in (`None`: this one).
    pub netns: Option<String>,
    /// A command the daemon runs under (an emulator: `qemu-x86_64 -cpu Nehalem`); empty: none.
    pub under: Vec<String>,
    /// More arguments of the daemon.
    pub extra: Vec<String>,
    /// The daemon's process while it runs.
    pub child: Option<Child>,
    /// Its iceoryx2 root and work directory.
    pub dir: tempfile::TempDir,
}

impl Host {
    /// A daemon of test `test` on a free loopback port, with key file `key`.
    pub fn start(test: &str, name: &str, key: Option<&Path>) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        Self::launch(test, name, endpoint, key, None, &[])
    }

    /// A daemon with key file `key` and more arguments.
    pub fn start_keyed(test: &str, name: &str, key: &Path, extra: &[&str]) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        Self::launch(test, name, endpoint, Some(key), None, extra)
    }

    /// A daemon with more arguments.
    pub fn start_with(test: &str, name: &str, extra: &[&str]) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        Self::launch(test, name, endpoint, None, None, extra)
    }

    /// A daemon listening on a QUIC endpoint (TLS 1.3), with zenoh configuration file `config`.
    pub fn start_quic(test: &str, name: &str, config: &Path) -> Self {
        let endpoint = format!("quic/127.0.0.1:{}", free_udp_port());
        let config = config.to_str().unwrap();
        Self::launch(
            test,
            name,
            endpoint,
            None,
            None,
            &["--zenoh-config", config],
        )
    }

    /// A daemon in network namespace `netns`, listening on `ip`.
    pub fn start_in(test: &str, name: &str, netns: &str, ip: &str) -> Self {
        Self::launch(test, name, format!("tcp/{ip}:7501"), None, Some(netns), &[])
    }

    /// A daemon on a free loopback port that runs under the command `under` (an emulator),
    /// with more arguments.
    pub fn start_under(test: &str, name: &str, under: &[&str], extra: &[&str]) -> Self {
        let endpoint = format!("tcp/127.0.0.1:{}", free_port());
        let mut h = Self::new(test, name, endpoint, None, None, extra);
        h.under = under.iter().map(|s| s.to_string()).collect();
        h.restart();
        h
    }

    /// A daemon of test `test` named `name` on `endpoint`, started.
    pub fn launch(
        test: &str,
        name: &str,
        endpoint: String,
        key: Option<&Path>,
        netns: Option<&str>,
        extra: &[&str],
    ) -> Self {
        let mut h = Self::new(test, name, endpoint, key, netns, extra);
        h.restart();
        h
    }

    /// A daemon not started yet.
    fn new(
        test: &str,
        name: &str,
        endpoint: String,
        key: Option<&Path>,
        netns: Option<&str>,
        extra: &[&str],
    ) -> Self {
        Self {
            name: name.into(),
            endpoint,
            prefix: format!("shoal_h{}_{test}_{name}_", std::process::id()),
            key: key.map(Path::to_path_buf),
            netns: netns.map(String::from),
            under: Vec::new(),
            extra: extra.iter().map(|s| s.to_string()).collect(),
            child: None,
            dir: tempfile::tempdir().unwrap(),
        }
    }

    /// Starts the daemon (again: with the same endpoint, prefix and root).
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "host {} runs", self.name);
        let mut c = match &self.netns {
            None if !self.under.is_empty() => {
                let mut c = Command::new(&self.under[0]);
                c.args(&self.under[1..]).arg(host_bin());
                c
            }
            None => Command::new(host_bin()),
            Some(ns) => {
                // `ip netns exec` execs the daemon: the child is the daemon.
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(host_bin());
                c
            }
        };
        c.args(["--listen", &self.endpoint, "--iox-prefix", &self.prefix])
            .arg("--iox-root")
            .arg(self.dir.path().join("iox"))
            .arg("--work-dir")
            .arg(self.dir.path().join("work"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if let Some(k) = &self.key {
            c.arg("--key-file").arg(k);
        }
        c.args(&self.extra);
        self.child = Some(c.spawn().expect("shoal-host starts"));
        // Listening means set up (it removes what a killed daemon before it left first).
        // A TCP connection tells; a QUIC (UDP) socket is looked up.
        let (proto, addr) = self.endpoint.split_once('/').unwrap();
        let (ip, port) = addr.rsplit_once(':').unwrap();
        let t0 = Instant::now();
        let listening = || match (&self.netns, proto) {
            (None, "tcp") => {
                std::net::TcpStream::connect((ip, port.parse::<u16>().unwrap())).is_ok()
            }
            (ns, _) => {
                let ss = [
                    "ss",
                    if proto == "tcp" { "-Htln" } else { "-Huln" },
                    &format!("sport = :{port}"),
                ];
                let o = match ns {
                    None => Command::new(ss[0]).args(&ss[1..]).output(),
                    Some(ns) => Command::new("ip")
                        .args(["netns", "exec", ns])
                        .args(ss)
                        .output(),
                };
                o.is_ok_and(|o| !o.stdout.is_empty())
            }
        };
        while !listening() {
            assert!(
                t0.elapsed() < Duration::from_secs(LISTEN_TIMEOUT_S),
                "host {} does not listen on {}",
                self.name,
                self.endpoint
            );
            std::thread::sleep(Duration::from_millis(POLL_MS));
        }
    }

    /// The daemon's pid.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("it runs").id()
    }

    /// Sends the daemon `sig`.
    pub fn signal(&self, sig: i32) {
        assert!(signal(self.pid(), sig), "kill {sig}");
    }

    /// SIGKILLs the daemon (its agents go with it) and returns what it printed.
    pub fn kill_9(&mut self) -> String {
        let mut c = self.child.take().expect("it runs");
        c.kill().unwrap();
        c.wait().unwrap();
        let mut err = String::new();
        c.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        err
    }

    /// SIGTERMs the daemon and returns what it printed.
    pub fn stop(&mut self) -> String {
        let Some(mut c) = self.child.take() else {
            return String::new();
        };
        signal(c.id(), SIGTERM);
        let t0 = Instant::now();
        while c.try_wait().unwrap().is_none() {
            assert!(
                t0.elapsed() < Duration::from_secs(STOP_TIMEOUT_S),
                "host {} did not stop on SIGTERM",
                self.name
            );
            std::thread::sleep(Duration::from_millis(POLL_MS));
        }
        let mut err = String::new();
        c.stderr.take().unwrap().read_to_string(&mut err).unwrap();
        err
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// hosts.toml for `hosts`, with each host's agents as given (`None`: partitioned).
pub fn hosts_file(dir: &Path, hosts: &[(&Host, Option<&[u32]>)]) -> PathBuf {
    let mut s = String::new();
    for (h, agents) in hosts {
        s.push_str(&format!(
            "[[hosts]]\nname = \"{}\"\nendpoint = \"{}\"\n",
            h.name, h.endpoint
        ));
        if let Some(a) = agents {
            s.push_str(&format!("agents = {a:?}\n"));
        }
    }
    let p = dir.join("hosts.toml");
    std::fs::write(&p, s).unwrap();
    p
}

/// The lines of `file`, which must be there.
pub fn rows(file: &Path) -> usize {
    std::fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        .lines()
        .count()
}

/// The in-process run of `topology` for `duration` s into `out`.
pub fn in_process(topology: &str, duration: &str, out: &Path) {
    in_process_with(topology, duration, out, &[]);
}

/// The in-process run of `topology` for `duration` s into `out`, with `extra` arguments; it
/// must succeed.
pub fn in_process_with(topology: &str, duration: &str, out: &Path, extra: &[&str]) {
    Args::new(topology, out)
        .duration_s(duration)
        .in_process()
        .with(extra)
        .quiet()
        .succeed();
}

/// The run of `topology` on `hosts` into `out`.
pub fn on_hosts(
    topology: &str,
    duration: &str,
    hosts: &Path,
    out: &Path,
    extra: &[&str],
) -> std::process::Output {
    Args::new(topology, out)
        .duration_s(duration)
        .with(&["--hosts", hosts.to_str().unwrap()])
        .with(extra)
        .output()
}

/// Stops every daemon of `hosts` and checks that none left anything in /dev/shm; returns
/// what each printed.
pub fn assert_clean(hosts: &mut [Host]) -> Vec<String> {
    let logs: Vec<String> = hosts.iter_mut().map(Host::stop).collect();
    for h in hosts.iter() {
        assert!(
            shm_files(&h.prefix).is_empty(),
            "host {} left {:?} in /dev/shm",
            h.name,
            shm_files(&h.prefix)
        );
    }
    logs
}

/// hosts.toml's text with a lease line first.
pub fn with_lease(file: &Path, lease_s: f64) {
    let text = std::fs::read_to_string(file).unwrap();
    std::fs::write(file, format!("lease_s = {lease_s}\n{text}")).unwrap();
}

/// Every step of every agent is in telemetry.csv once, in any order (h = [`DT_S`]).
pub fn assert_every_step_once(out: &Path, steps: u64, agents: usize) {
    let mut seen = crate::telemetry_steps(out, DT_S, agents);
    let want: Vec<u64> = (0..steps).collect();
    for (idx, st) in seen.iter_mut().enumerate() {
        st.sort_unstable();
        assert!(
            *st == want,
            "agent {}: telemetry steps lost or duplicated",
            idx + 1
        );
    }
}

/// The arguments of the recall run on the ring of `duration` s on the hosts of `file`, with
/// W̄ `weights`, into `out`.
pub fn recall_args(duration: &str, weights: &Path, file: &Path, out: &Path) -> Args {
    Args::ring(out).duration_s(duration).with(&[
        "--mode",
        "recall",
        "--weights",
        weights.to_str().unwrap(),
        "--hosts",
        file.to_str().unwrap(),
    ])
}

/// A supervisor running in the background, its stderr read line by line as it comes.
pub struct Running {
    /// The supervisor.
    pub child: Child,
    /// Its stderr's lines as they come, with when they came.
    pub lines: std::sync::mpsc::Receiver<(Instant, String)>,
    /// The lines read so far.
    pub seen: Vec<String>,
}

impl Running {
    /// `supervisor ARGS` in the background.
    pub fn start<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Self {
        let mut child = supervisor_command()
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("supervisor starts");
        let err = child.stderr.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            use std::io::BufRead;
            for l in std::io::BufReader::new(err).lines().map_while(Result::ok) {
                if tx.send((Instant::now(), l)).is_err() {
                    return;
                }
            }
        });
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// The recall run on the ring of `duration` s on the hosts of `file`, with W̄ `weights`.
    pub fn recall_on_hosts(duration: &str, weights: &Path, file: &Path, out: &Path) -> Self {
        Self::start(&recall_args(duration, weights, file, out).to_vec())
    }

    /// When the first line containing `what` came (within `timeout`).
    pub fn wait_for(&mut self, what: &str, timeout: Duration) -> Instant {
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok((at, l)) => {
                    let hit = l.contains(what);
                    self.seen.push(l);
                    if hit {
                        return at;
                    }
                }
                Err(_) => panic!(
                    "no {what:?} within {timeout:?}; the supervisor printed:\n{}",
                    self.seen.join("\n")
                ),
            }
        }
    }

    /// Waits for the end; whether it succeeded, and all it printed.
    pub fn finish(mut self) -> (bool, String) {
        let ok = self.child.wait().unwrap().success();
        while let Ok((_, l)) = self
            .lines
            .recv_timeout(Duration::from_secs(DRAIN_TIMEOUT_S))
        {
            self.seen.push(l);
        }
        (ok, self.seen.join("\n"))
    }
}

/// Waits until the run writing into `out` has passed `t_s` simulated seconds.
pub fn wait_until_past(out: &Path, agents: usize, t_s: f64, dt_s: f64) {
    let lines = 1 + agents * (t_s / dt_s) as usize;
    crate::wait_for_lines(&out.join("telemetry.csv"), lines, PROGRESS_TIMEOUT_S);
    assert!(
        rows(&out.join("telemetry.csv")) >= lines,
        "the run did not pass {t_s} s"
    );
}

/// The in-process recall run on the ring with `kills`, into `out`.
pub fn recall_in_process(duration: &str, weights: &Path, kills: &[String], out: &Path) {
    let kills: Vec<&str> = kills.iter().flat_map(|k| ["--kill", k.as_str()]).collect();
    Args::ring(out)
        .duration_s(duration)
        .in_process()
        .quiet()
        .with(&["--mode", "recall", "--weights", weights.to_str().unwrap()])
        .with(&kills)
        .succeed();
}

/// The restarts of summary.json as `--kill AGENT@T` arguments.
pub fn restarts_as_kills(s: &serde_json::Value, dt_s: f64) -> Vec<String> {
    s["restarts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let step = r["step"].as_u64().unwrap();
            format!("{}@{}", r["agent"], step as f64 * dt_s)
        })
        .collect()
}
