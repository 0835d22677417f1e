//! What the multi-host tests share: host daemons of a test's own (`Host`), hosts files, the
//! runs to compare with, a supervisor read as it runs (`Running`).
#![allow(dead_code)]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use shoal_test_support::{
    SIGTERM, bin, command_output, free_port, free_udp_port, root, shm_files, signal, stderr,
};

/// The supervisor, built with the `hosts` feature (`--workspace --all-features`).
pub fn supervisor_bin() -> PathBuf {
    bin("supervisor")
}

/// Runs `supervisor ARGS` in the repository root.
pub fn supervisor(args: &[&str]) -> std::process::Output {
    command_output(&supervisor_bin(), args)
}

/// The daemon binary (a workspace build with the `hosts` feature makes it).
pub fn host_bin() -> PathBuf {
    bin("shoal-host")
}

/// A host daemon of a test, stopped (SIGTERM) and checked when dropped.
pub struct Host {
    pub name: String,
    pub endpoint: String,
    pub prefix: String,
    pub key: Option<PathBuf>,
    /// The network namespace it runs in (`None`: this one).
    pub netns: Option<String>,
    /// More arguments of the daemon.
    pub extra: Vec<String>,
    pub child: Option<Child>,
    pub dir: tempfile::TempDir,
}

impl Host {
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

    pub fn launch(
        test: &str,
        name: &str,
        endpoint: String,
        key: Option<&Path>,
        netns: Option<&str>,
        extra: &[&str],
    ) -> Self {
        let mut h = Self {
            name: name.into(),
            endpoint,
            prefix: format!("shoal_h{}_{test}_{name}_", std::process::id()),
            key: key.map(Path::to_path_buf),
            netns: netns.map(String::from),
            extra: extra.iter().map(|s| s.to_string()).collect(),
            child: None,
            dir: tempfile::tempdir().unwrap(),
        };
        h.restart();
        h
    }

    /// Starts the daemon (again: with the same endpoint, prefix and root).
    pub fn restart(&mut self) {
        assert!(self.child.is_none(), "host {} runs", self.name);
        let mut c = match &self.netns {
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
                t0.elapsed() < Duration::from_secs(20),
                "host {} does not listen on {}",
                self.name,
                self.endpoint
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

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
                t0.elapsed() < Duration::from_secs(10),
                "host {} did not stop on SIGTERM",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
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

/// A key file `name` in `dir` holding `bytes`, only its owner may read.
pub fn key_file(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    p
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

pub fn sha(dir: &Path) -> String {
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    s["final_state_sha256"].as_str().unwrap().to_string()
}

pub fn rows(file: &Path) -> usize {
    std::fs::read_to_string(file).unwrap().lines().count()
}

/// The in-process run of `topology` for `duration` s into `out`.
pub fn in_process(topology: &str, duration: &str, out: &Path) {
    in_process_with(topology, duration, out, &[]);
}

pub fn in_process_with(topology: &str, duration: &str, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "--in-process",
        "--topology",
        topology,
        "--duration-s",
        duration,
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = supervisor(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// The run of `topology` on `hosts` into `out`.
pub fn on_hosts(
    topology: &str,
    duration: &str,
    hosts: &Path,
    out: &Path,
    extra: &[&str],
) -> std::process::Output {
    let mut args = vec![
        "--topology",
        topology,
        "--duration-s",
        duration,
        "--out",
        out.to_str().unwrap(),
        "--hosts",
        hosts.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    supervisor(&args)
}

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

/// W̄ of a 1 s learning run on the ring (in-process), what restarted agents reload.
pub fn learned(dir: &Path) -> PathBuf {
    let out = dir.join("learn");
    in_process("topologies/ring.toml", "1", &out);
    out.join("weights")
}

pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// Every step of every agent is in telemetry.csv once (h = [`DT_S`]).
pub fn assert_every_step_once(out: &Path, steps: u64, agents: usize) {
    let mut seen = vec![Vec::new(); agents];
    let text = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    for line in text.lines().skip(1) {
        let mut f = line.split(',');
        let t: f64 = f.next().unwrap().parse().unwrap();
        let a: usize = f.next().unwrap().parse().unwrap();
        seen[a - 1].push((t / DT_S).round() as u64);
    }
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
pub fn recall_args<'a>(
    duration: &'a str,
    weights: &'a Path,
    file: &'a Path,
    out: &'a Path,
) -> Vec<&'a str> {
    vec![
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        duration,
        "--mode",
        "recall",
        "--weights",
        weights.to_str().unwrap(),
        "--hosts",
        file.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]
}

/// A supervisor running in the background, its stderr read line by line as it comes.
pub struct Running {
    pub child: Child,
    pub lines: std::sync::mpsc::Receiver<(Instant, String)>,
    pub seen: Vec<String>,
}

impl Running {
    pub fn start(args: &[&str]) -> Self {
        let mut child = Command::new(supervisor_bin())
            .current_dir(root())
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
        Self::start(&recall_args(duration, weights, file, out))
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
        while let Ok((_, l)) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.seen.push(l);
        }
        (ok, self.seen.join("\n"))
    }
}

/// Waits until the run writing into `out` has passed `t_s` simulated seconds.
pub fn wait_until_past(out: &Path, agents: usize, t_s: f64, dt_s: f64) {
    let lines = 1 + agents * (t_s / dt_s) as usize;
    shoal_test_support::wait_for_lines(&out.join("telemetry.csv"), lines, 120);
    assert!(
        rows(&out.join("telemetry.csv")) >= lines,
        "the run did not pass {t_s} s"
    );
}

/// The in-process recall run on the ring with `kills`, into `out`.
pub fn recall_in_process(duration: &str, weights: &Path, kills: &[String], out: &Path) {
    let mut args = vec![
        "--in-process",
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        duration,
        "--quiet",
        "--mode",
        "recall",
        "--weights",
        weights.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    for k in kills {
        args.extend(["--kill", k.as_str()]);
    }
    let o = supervisor(&args);
    assert!(o.status.success(), "{}", stderr(&o));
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

pub const DT_S: f64 = 0.02;
