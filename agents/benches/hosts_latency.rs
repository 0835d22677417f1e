//! The multi-host lockstep (`--hosts`, zenoh between `shoal-host` daemons on this machine),
//! each figure against its reference measured in the same run:
//!
//! * per step, N trivial agents (protocol only) on a directed ring, `--steps` steps after a
//!   warm-up, h = 20 ms: one host (every agent on one daemon) against two hosts (the ring
//!   cut in two halves: two crossing edges), alternating for `--rounds` rounds, p50/p99/mean
//!   of the wall time between consecutive steps handed to the outputs, and the CPU time per
//!   agent-step of the supervisor (this process) and of the hosts (daemons and agents);
//! * the same with the hosts in two network namespaces joined by a veth pair with `tc
//!   netem` delay `--netem` (root only; the supervisor runs in host a's namespace, so only
//!   the crossing edges and host b's records and control see the delay);
//! * `--failover R`: R runs of the paper's five agents (recall) on two hosts with host b
//!   (agents 3–5) SIGKILLed mid-run: the time until the supervisor names it gone, and until
//!   its agents are running again on host a;
//! * `--sealing R`: R rounds of three two-host runs (the ring cut in two) alternating:
//!   without a key, with a key file (every message sealed), and with `--encrypt`; the p50
//!   and p99 per step each adds (median over rounds of the pairwise differences);
//! * a model of wall time per simulated second for 1 000 and 10 000 agents on 10 and 100
//!   hosts from the measured costs, and the largest run this machine takes against it.
//!
//! Needs the release `shoal-host` and `agent` binaries side by side:
//! `cargo build --release --workspace && cargo bench -p shoal-agent --bench hosts_latency`

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use shoal::config::plan::Plan;
use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::output::Outputs;
use shoal::run::hosts::{HostsFile, MultiHost};
use shoal::run::{Backend, Run};
use shoal::world::topology::Topology;
use shoal_test_support::cluster::recall_args;
use shoal_test_support::{bin, cli, free_port, summary_json, supervisor_command};

#[derive(Debug, Parser)]
struct Args {
    /// Agents of the per-step table (0: none).
    #[arg(long, value_delimiter = ',', default_value = "100")]
    agents: Vec<u32>,
    /// Steps per measurement (after the warm-up).
    #[arg(long, default_value_t = 3000)]
    steps: u64,
    /// One-host/two-host rounds.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// netem delay of the network-namespace rows ("" or "0": none).
    #[arg(long, default_value = "1ms")]
    netem: String,
    /// Rounds of the sealing rows (no key, key, key + encrypt; 0: none).
    #[arg(long, default_value_t = 3)]
    sealing: u32,
    /// Failover runs (0: none).
    #[arg(long, default_value_t = 3)]
    failover: u32,
    /// Agents of the largest-run check (0: none), on `--largest-hosts` daemons.
    #[arg(long, default_value_t = 0)]
    largest: u32,
    /// Daemons of the largest-run check.
    #[arg(long, default_value_t = 4)]
    largest_hosts: u32,
    /// Internal: measure one multi-host run of this hosts file and print its figures.
    #[arg(long, hide = true)]
    measure: Option<PathBuf>,
    /// Internal: agents of `--measure`.
    #[arg(long, hide = true, default_value_t = 0)]
    measure_agents: u32,
    #[arg(long)]
    bench: bool,
}

const WARMUP: u64 = 200;

/// A daemon of the bench, in network namespace `netns` if given.
struct Daemon {
    child: Child,
    endpoint: String,
    prefix: String,
    dir: tempfile::TempDir,
}

impl Daemon {
    fn start(tag: &str, ip: &str, netns: Option<&str>) -> Self {
        Self::start_keyed(tag, ip, netns, None)
    }

    fn start_keyed(tag: &str, ip: &str, netns: Option<&str>, key: Option<&Path>) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let port = if netns.is_some() { 7501 } else { free_port() };
        let endpoint = format!("tcp/{ip}:{port}");
        let prefix = format!("shoal_bh{}_{tag}_", std::process::id());
        let mut c = match netns {
            None => Command::new(bin("shoal-host")),
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(bin("shoal-host"));
                c
            }
        };
        let child = c
            .args(["--listen", &endpoint, "--iox-prefix"])
            .arg(&prefix)
            .arg("--iox-root")
            .arg(dir.path().join("iox"))
            .arg("--work-dir")
            .arg(dir.path().join("work"))
            .args(
                key.map(|k| ["--key-file".as_ref(), k.as_os_str()])
                    .into_iter()
                    .flatten(),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t0 = Instant::now();
        let listening = || match netns {
            None => std::net::TcpStream::connect((ip, port)).is_ok(),
            Some(ns) => Command::new("ip")
                .args([
                    "netns",
                    "exec",
                    ns,
                    "ss",
                    "-Htln",
                    &format!("sport = :{port}"),
                ])
                .output()
                .is_ok_and(|o| !o.stdout.is_empty()),
        };
        while !listening() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "{endpoint} does not listen"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Self {
            child,
            endpoint,
            prefix,
            dir,
        }
    }

    fn stop(self) {
        drop(self);
    }
}

impl Drop for Daemon {
    /// SIGTERM and wait, also when a measurement panicked.
    fn drop(&mut self) {
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let _ = self.child.wait();
    }
}

/// user + system CPU seconds of this process and of its waited-for descendants.
fn cpu() -> (f64, f64) {
    let get = |who| {
        let mut u: libc::rusage = unsafe { std::mem::zeroed() };
        unsafe { libc::getrusage(who, &mut u) };
        let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
        t(u.ru_utime) + t(u.ru_stime)
    };
    (get(libc::RUSAGE_SELF), get(libc::RUSAGE_CHILDREN))
}

fn hosts_file(dir: &Path, daemons: &[&Daemon], n: u32) -> PathBuf {
    let per = n.div_ceil(daemons.len() as u32);
    let mut s = String::new();
    for (h, d) in daemons.iter().enumerate() {
        let first = h as u32 * per + 1;
        let last = ((h as u32 + 1) * per).min(n);
        let agents: Vec<u32> = (first..=last).collect();
        s.push_str(&format!(
            "[[hosts]]\nname = \"h{h}\"\nendpoint = \"{}\"\nagents = {agents:?}\n",
            d.endpoint
        ));
    }
    let p = dir.join(format!("hosts-{}.toml", daemons.len()));
    std::fs::write(&p, s).unwrap();
    p
}

fn trivial_plan(n: u32, steps: u64) -> Plan {
    let mut s = if n == 5 {
        Scenario::paper()
    } else {
        Scenario::paper_fleet(n)
    };
    s.duration_s = steps as f64 * s.dt_s;
    Plan::new(s, "bench", Topology::ring(n), "ring", Mode::Learn, None).unwrap()
}

/// A keyed run: the key file, and whether it is encrypted.
type Keyed<'a> = Option<(&'a Path, bool)>;

/// One multi-host run: the per-step times after the warm-up and this process's CPU.
fn measure(file: &Path, n: u32, steps: u64) -> (Vec<f64>, f64) {
    measure_keyed(file, n, steps, None)
}

fn measure_keyed(file: &Path, n: u32, steps: u64, keyed: Keyed<'_>) -> (Vec<f64>, f64) {
    let hosts = HostsFile::load(file).unwrap();
    let p = trivial_plan(n, WARMUP + steps);
    let dir = tempfile::tempdir().unwrap();
    let mut mh = MultiHost::new(
        hosts,
        &file.display().to_string(),
        format!("bench-{}", std::process::id()),
    );
    mh.trivial_agents = true;
    mh.quiet = true;
    if let Some((key, encrypt)) = keyed {
        mh.key_file = Some(key.to_path_buf());
        mh.encrypt = encrypt;
    }
    mh.step_timeout = Duration::from_secs(60);
    let run = Run::new(
        p,
        Backend::MultiHost(Box::new(mh)),
        Outputs::files(dir.path().join("out")),
    )
    .unwrap();
    let (c0, _) = cpu();
    let mut times = Vec::new();
    let mut last = Instant::now();
    let mut progress = |k: u64| {
        let now = Instant::now();
        if k >= WARMUP {
            times.push((now - last).as_secs_f64() * 1e6);
        }
        last = now;
    };
    run.execute(&mut progress).unwrap();
    let (c1, _) = cpu();
    (times, c1 - c0)
}

struct Row {
    p50: f64,
    p99: f64,
    mean: f64,
    sup_us: f64,
    host_us: f64,
}

fn stats(mut us: Vec<f64>) -> (f64, f64, f64) {
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99), us.iter().sum::<f64>() / us.len() as f64)
}

/// A run on `daemons` (in this namespace, or in `netns_sup`'s through `ip netns exec`).
fn run_on(dir: &Path, daemons: Vec<Daemon>, n: u32, steps: u64, netns_sup: Option<&str>) -> Row {
    run_keyed(dir, daemons, n, steps, netns_sup, None)
}

fn run_keyed(
    dir: &Path,
    daemons: Vec<Daemon>,
    n: u32,
    steps: u64,
    netns_sup: Option<&str>,
    keyed: Keyed<'_>,
) -> Row {
    let refs: Vec<&Daemon> = daemons.iter().collect();
    let file = hosts_file(dir, &refs, n);
    let (_, k0) = cpu();
    let (times, sup) = match netns_sup {
        None => measure_keyed(&file, n, steps, keyed),
        Some(ns) => {
            let o = Command::new("ip")
                .args(["netns", "exec", ns])
                .arg(std::env::current_exe().unwrap())
                .arg("--measure")
                .arg(&file)
                .args([
                    "--measure-agents",
                    &n.to_string(),
                    "--steps",
                    &steps.to_string(),
                ])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let text = String::from_utf8_lossy(&o.stdout).into_owned();
            let mut it = text.split_whitespace().map(|x| x.parse::<f64>().unwrap());
            let sup = it.next().unwrap();
            (it.collect(), sup)
        }
    };
    for d in daemons {
        d.stop();
    }
    let (_, k1) = cpu();
    // Through `ip netns exec` the supervisor is a child too.
    let host = (k1 - k0) - if netns_sup.is_some() { sup } else { 0.0 };
    let agent_steps = (n as u64 * (WARMUP + steps)) as f64;
    let (p50, p99, mean) = stats(times);
    Row {
        p50,
        p99,
        mean,
        sup_us: sup * 1e6 / agent_steps,
        host_us: host * 1e6 / agent_steps,
    }
}

fn print_row(n: u32, name: &str, r: &Row) {
    println!(
        "{n:>5} {name:<34} {:>8.1} {:>8.1} {:>8.1} {:>10.2} {:>10.2}",
        r.p50, r.p99, r.mean, r.sup_us, r.host_us
    );
}

/// Two network namespaces joined by a veth pair with netem delay on both ends.
struct Netns {
    names: [String; 2],
}

impl Netns {
    fn new(delay: &str) -> Result<Self, String> {
        let pid = std::process::id();
        let ns = Self {
            names: [format!("shoalba{pid}"), format!("shoalbb{pid}")],
        };
        let [a, b] = &ns.names;
        let (va, vb) = (format!("bva{pid}"), format!("bvb{pid}"));
        let mut cmds = vec![
            format!("ip netns add {a}"),
            format!("ip netns add {b}"),
            format!("ip link add {va} type veth peer name {vb}"),
            format!("ip link set {va} netns {a}"),
            format!("ip link set {vb} netns {b}"),
            format!("ip -n {a} addr add 10.78.0.1/24 dev {va}"),
            format!("ip -n {b} addr add 10.78.0.2/24 dev {vb}"),
            format!("ip -n {a} link set {va} up"),
            format!("ip -n {b} link set {vb} up"),
            format!("ip -n {a} link set lo up"),
            format!("ip -n {b} link set lo up"),
        ];
        if !delay.is_empty() && delay != "0" {
            cmds.push(format!(
                "tc -n {a} qdisc add dev {va} root netem delay {delay}"
            ));
            cmds.push(format!(
                "tc -n {b} qdisc add dev {vb} root netem delay {delay}"
            ));
        }
        for c in cmds {
            let args: Vec<&str> = c.split(' ').collect();
            let o = Command::new(args[0])
                .args(&args[1..])
                .output()
                .map_err(|e| format!("{c}: {e}"))?;
            if !o.status.success() {
                return Err(format!(
                    "{c}: {}",
                    String::from_utf8_lossy(&o.stderr).trim()
                ));
            }
        }
        Ok(ns)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

fn per_step(args: &Args) -> Vec<(u32, Row, Row)> {
    let dir = tempfile::tempdir().unwrap();
    let mut fits = Vec::new();
    println!(
        "multi-host lockstep per step, trivial agents, directed ring, h = 20 ms; {} steps after {WARMUP}; {} rounds alternating",
        args.steps, args.rounds
    );
    println!(
        "{:>5} {:<34} {:>8} {:>8} {:>8} {:>10} {:>10}",
        "N", "hosts", "p50 us", "p99 us", "mean us", "sup us/as", "host us/as"
    );
    for &n in &args.agents {
        let mut one = Vec::new();
        let mut two = Vec::new();
        for r in 0..args.rounds {
            let a = run_on(
                dir.path(),
                vec![Daemon::start(&format!("1r{r}"), "127.0.0.1", None)],
                n,
                args.steps,
                None,
            );
            print_row(n, "one host (loopback)", &a);
            let b = run_on(
                dir.path(),
                vec![
                    Daemon::start(&format!("2ar{r}"), "127.0.0.1", None),
                    Daemon::start(&format!("2br{r}"), "127.0.0.1", None),
                ],
                n,
                args.steps,
                None,
            );
            print_row(n, "two hosts (loopback)", &b);
            one.push(a);
            two.push(b);
        }
        let med = |v: Vec<f64>| stats(v).0;
        let added50 = med(one.iter().zip(&two).map(|(a, b)| b.p50 - a.p50).collect());
        let added99 = med(one.iter().zip(&two).map(|(a, b)| b.p99 - a.p99).collect());
        println!(
            "{n:>5} {:<34} {added50:>8.1} {added99:>8.1}   (median over rounds of two − one)",
            "added by the second host, us"
        );
        if !args.netem.is_empty() && args.netem != "0" {
            match Netns::new(&args.netem) {
                Err(why) => println!("{n:>5} netem rows skipped: {why}"),
                Ok(ns) => {
                    let mut one = Vec::new();
                    let mut two = Vec::new();
                    for r in 0..args.rounds {
                        let a = run_on(
                            dir.path(),
                            vec![Daemon::start(
                                &format!("n1r{r}"),
                                "10.78.0.1",
                                Some(&ns.names[0]),
                            )],
                            n,
                            args.steps,
                            Some(&ns.names[0]),
                        );
                        print_row(n, "one host (netns)", &a);
                        let b = run_on(
                            dir.path(),
                            vec![
                                Daemon::start(&format!("n2ar{r}"), "10.78.0.1", Some(&ns.names[0])),
                                Daemon::start(&format!("n2br{r}"), "10.78.0.2", Some(&ns.names[1])),
                            ],
                            n,
                            args.steps,
                            Some(&ns.names[0]),
                        );
                        print_row(n, &format!("two hosts (netns, netem {})", args.netem), &b);
                        one.push(a);
                        two.push(b);
                    }
                    let added50 = med(one.iter().zip(&two).map(|(a, b)| b.p50 - a.p50).collect());
                    let added99 = med(one.iter().zip(&two).map(|(a, b)| b.p99 - a.p99).collect());
                    println!(
                        "{n:>5} {:<34} {added50:>8.1} {added99:>8.1}   (median over rounds of two − one)",
                        format!("added across netem {}, us", args.netem)
                    );
                }
            }
        }
        let one = one.swap_remove(0);
        let two = two.swap_remove(0);
        fits.push((n, one, two));
    }
    fits
}

/// Two hosts on loopback without a key, with one, and with `--encrypt`, alternating: what
/// sealing every message adds per step.
fn sealing(args: &Args) {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("run.key");
    std::fs::write(&key, "a key of this bench, 32 bytes or more").unwrap();
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    println!(
        "\nsealed messages (issue 24): two hosts on loopback, trivial agents, directed ring; {} steps after {WARMUP}; {} rounds alternating",
        args.steps, args.sealing
    );
    let kinds: [(&str, Keyed<'_>); 3] = [
        ("two hosts, no key", None),
        ("two hosts, key file (sealed)", Some((&key, false))),
        ("two hosts, key file + --encrypt", Some((&key, true))),
    ];
    for &n in args.agents.iter().filter(|&&n| n > 0) {
        let mut rows: [Vec<Row>; 3] = Default::default();
        let mut failed = [0u32; 3];
        for r in 0..args.sealing {
            let mut round = Vec::new();
            for (k, (name, keyed)) in kinds.iter().enumerate() {
                let key = keyed.map(|(k, _)| k);
                // A run that fails is counted and its round left out of the pairs.
                let row = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    let daemons = vec![
                        Daemon::start_keyed(&format!("s{k}ar{r}"), "127.0.0.1", None, key),
                        Daemon::start_keyed(&format!("s{k}br{r}"), "127.0.0.1", None, key),
                    ];
                    run_keyed(dir.path(), daemons, n, args.steps, None, *keyed)
                }));
                match row {
                    Ok(row) => {
                        print_row(n, name, &row);
                        round.push(row);
                    }
                    Err(_) => {
                        println!("{n:>5} {name:<34} failed (round {r} left out)");
                        failed[k] += 1;
                    }
                }
            }
            if round.len() == 3 {
                for (k, row) in round.into_iter().enumerate() {
                    rows[k].push(row);
                }
            }
        }
        println!(
            "{n:>5} runs that failed: no key {}, key {}, key + encrypt {} of {} each",
            failed[0], failed[1], failed[2], args.sealing
        );
        let med = |v: Vec<f64>| stats(v).0;
        for k in 1..3 {
            let added50 = med(rows[0]
                .iter()
                .zip(&rows[k])
                .map(|(a, b)| b.p50 - a.p50)
                .collect());
            let added99 = med(rows[0]
                .iter()
                .zip(&rows[k])
                .map(|(a, b)| b.p99 - a.p99)
                .collect());
            let ratio = med(rows[0]
                .iter()
                .zip(&rows[k])
                .map(|(a, b)| b.p50 / a.p50)
                .collect());
            println!(
                "{n:>5} {:<34} {added50:>8.1} {added99:>8.1}   (median over rounds of the difference; p50 ratio {ratio:.3})",
                format!(
                    "added by {}, us",
                    ["", "sealing", "sealing + encryption"][k]
                )
            );
        }
    }
}

/// The paper's five agents (recall on W̄ of a 1 s learning run) on two hosts, host b
/// SIGKILLed mid-run: detection and failover times.
fn failover(runs: u32) {
    let dir = tempfile::tempdir().unwrap();
    let weights = cli::learn_weights(dir.path(), "1");
    println!(
        "\nhost failover: paper ring (recall), host b (agents 3-5) SIGKILLed at ~3 s wall, lease 1 s"
    );
    println!(
        "{:>4} {:>12} {:>16} {:>18}",
        "run", "detect ms", "restart ms (max)", "kill->running ms"
    );
    let mut all = Vec::new();
    for r in 0..runs {
        let a = Daemon::start(&format!("fa{r}"), "127.0.0.1", None);
        let mut b = Daemon::start(&format!("fb{r}"), "127.0.0.1", None);
        let file = dir.path().join("fo-hosts.toml");
        std::fs::write(
            &file,
            format!(
                "[[hosts]]\nname = \"a\"\nendpoint = \"{}\"\nagents = [1, 2]\n[[hosts]]\nname = \"b\"\nendpoint = \"{}\"\n",
                a.endpoint, b.endpoint
            ),
        )
        .unwrap();
        let out = dir.path().join(format!("fo{r}"));
        let mut child = supervisor_command()
            .args(recall_args("120", &weights, &file, &out).to_vec())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let err = child.stderr.take().unwrap();
        std::thread::sleep(Duration::from_secs(3));
        let killed = Instant::now();
        b.child.kill().unwrap();
        b.child.wait().unwrap();
        let mut detect = None;
        for l in std::io::BufReader::new(err).lines().map_while(Result::ok) {
            if detect.is_none() && l.contains("is gone") {
                detect = Some(killed.elapsed().as_secs_f64() * 1e3);
            }
        }
        assert!(child.wait().unwrap().success());
        let restart = summary_json(&out)["restarts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["downtime_wall_ms"].as_f64().unwrap())
            .fold(0.0, f64::max);
        let detect = detect.expect("the supervisor named the lost host");
        println!(
            "{r:>4} {detect:>12.0} {restart:>16.0} {:>18.0}",
            detect + restart
        );
        all.push((detect, restart));
        a.stop();
        // What the killed daemon left in iceoryx2.
        let left = shoal::run::ipc::IpcOptions {
            run_id: "bench".into(),
            prefix: Some(b.prefix.clone()),
            root: Some(b.dir.path().join("iox")),
        };
        left.remove_isolated_leftovers(shoal::run::ipc::service::Existing::NOTHING)
            .unwrap();
    }
    let med = |v: Vec<f64>| stats(v).0;
    println!(
        "median {:>10.0} {:>16.0} {:>18.0}",
        med(all.iter().map(|x| x.0).collect()),
        med(all.iter().map(|x| x.1).collect()),
        med(all.iter().map(|x| x.0 + x.1).collect())
    );
}

/// Wall time per simulated second (h = 20 ms: 50 steps) for N agents on H hosts of this
/// machine's kind (2 cores each): the supervisor's per-agent work on its one machine, each
/// host's share of the agents' work on its two cores, whichever is larger, plus what the
/// crossing edges add per step (a ring cut into H arcs has H crossing edges, which the
/// agents work through in parallel: one crossing's latency per step).
fn model(fits: &[(u32, Row, Row)]) {
    let Some((n, one, two)) = fits.last() else {
        return;
    };
    let (s, c) = (one.sup_us, one.host_us);
    let hop = (two.mean - one.mean).max(0.0);
    println!(
        "\nmodel from N = {n}: supervisor {s:.2} us CPU per agent-step, hosts {c:.2} us per agent-step, a second host adds {hop:.0} us per step (mean)"
    );
    println!(
        "{:>7} {:>6} {:>16} {:>14}",
        "agents", "hosts", "ms per sim s", "x real time"
    );
    for (n, h) in [(1000u32, 10u32), (1000, 100), (10000, 10), (10000, 100)] {
        let step_us = (s * n as f64).max(c * n as f64 / h as f64 / 2.0) + hop;
        let per_s = step_us * 50.0 / 1e3;
        println!("{n:>7} {h:>6} {per_s:>16.1} {:>14.2}", 1e3 / per_s);
    }
}

fn largest(n: u32, hosts: u32, steps: u64, fits: &[(u32, Row, Row)]) {
    let dir = tempfile::tempdir().unwrap();
    let daemons: Vec<Daemon> = (0..hosts)
        .map(|h| Daemon::start(&format!("big{h}"), "127.0.0.1", None))
        .collect();
    let r = run_on(dir.path(), daemons, n, steps, None);
    println!("\nlargest run here: {n} trivial agents on {hosts} daemons (one 2-core machine)");
    print_row(n, &format!("{hosts} hosts (loopback)"), &r);
    if let Some((_, one, _)) = fits.last() {
        // On one machine everything shares its two cores.
        let predicted = (one.sup_us + one.host_us) * n as f64 / 2.0;
        println!(
            "      predicted mean from the model's costs on one 2-core machine: {predicted:.0} us per step (measured {:.0}; ratio {:.2})",
            r.mean,
            r.mean / predicted
        );
    }
}

fn main() {
    let args = Args::parse();
    if let Some(file) = &args.measure {
        let (times, sup) = measure(file, args.measure_agents, args.steps);
        print!("{sup}");
        for t in times {
            print!(" {t}");
        }
        println!();
        return;
    }
    let fits = if args.agents.iter().any(|&n| n > 0) {
        per_step(&args)
    } else {
        Vec::new()
    };
    model(&fits);
    if args.sealing > 0 {
        sealing(&args);
    }
    if args.failover > 0 {
        failover(args.failover);
    }
    if args.largest > 0 {
        largest(args.largest, args.largest_hosts, args.steps, &fits);
    }
}
