//! Lockstep latency: the wall time of one lockstep step with trivial agents (no dynamics,
//! the protocol only), shoal's iceoryx2 lockstep against a plain Unix-datagram-socket
//! lockstep with the same protocol, measured the same way in the same run; and the paper run
//! multi-process against in-process.
//!
//! `cargo bench -p shoal-agent --bench lockstep_latency -- --agents 5,20 --steps 5000`
//!
//! The protocol in both: the supervisor sends every agent a tick; each agent takes its
//! in-neighbours' estimates for step k, sends its k + 1 estimate to its out-neighbours and
//! its report (telemetry and record) to the supervisor; the step ends when every report for
//! k has arrived. The topology is the directed ring with the leader feeding agent 1.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use shoal::controller::Mode;
use shoal::lockstep::ipc::{IpcOptions, MultiProcess, run_multi_process, run_multi_process_timed};
use shoal::runner::{Plan, run_in_process};
use shoal::scenario::Scenario;
use shoal::topology::Topology;

#[derive(Debug, Parser)]
struct Args {
    /// Agent counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "5,20")]
    agents: Vec<u32>,
    /// Steps per measurement (after the warm-up steps).
    #[arg(long, default_value_t = 5000)]
    steps: u64,
    /// Simulated seconds of the paper run (multi-process vs in-process); 0 skips it.
    #[arg(long, default_value_t = 10.0)]
    paper_s: f64,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
    /// Internal: run as Unix-socket agent i.
    #[arg(long, hide = true)]
    uds_child: Option<u32>,
    /// Internal: the Unix-socket directory.
    #[arg(long, hide = true)]
    uds_dir: Option<PathBuf>,
    /// Internal: the Unix-socket agent count.
    #[arg(long, hide = true)]
    uds_n: Option<u32>,
}

const WARMUP: u64 = 200;
const TICK: u8 = 1;
const PUBLISH: u8 = 2;
const STOP: u8 = 3;
const ESTIMATE: u8 = 4;
const REPORT: u8 = 5;
const READY: u8 = 6;
/// Payload sizes of shoal's messages: an estimate (42 f64) and telemetry + record (31 f64).
const ESTIMATE_BYTES: usize = 42 * 8;
const REPORT_BYTES: usize = 31 * 8;

fn msg(kind: u8, from: u32, step: u64, payload: usize) -> Vec<u8> {
    let mut m = vec![0u8; 13 + payload];
    m[0] = kind;
    m[1..5].copy_from_slice(&from.to_le_bytes());
    m[5..13].copy_from_slice(&step.to_le_bytes());
    m
}

fn parse(m: &[u8]) -> (u8, u32, u64) {
    (
        m[0],
        u32::from_le_bytes(m[1..5].try_into().unwrap()),
        u64::from_le_bytes(m[5..13].try_into().unwrap()),
    )
}

fn sock(dir: &Path, i: u32) -> PathBuf {
    dir.join(format!("a{i}.sock"))
}

/// A Unix-socket agent of the ring: hears i − 1 (agent 1: the leader and agent n).
fn uds_child(i: u32, dir: &Path, n: u32) {
    let me = UnixDatagram::bind(sock(dir, i)).unwrap();
    let sup = dir.join("sup.sock");
    let next = sock(dir, i % n + 1);
    let hears: Vec<u32> = if i == 1 { vec![0, n] } else { vec![i - 1] };
    me.send_to(&msg(READY, i, 0, 0), &sup).unwrap();
    let mut buf = vec![0u8; 4096];
    let mut have: Vec<(u32, u64)> = Vec::new();
    loop {
        let len = me.recv(&mut buf).unwrap();
        let (kind, from, step) = parse(&buf[..len]);
        match kind {
            PUBLISH => {
                me.send_to(&msg(ESTIMATE, i, 0, ESTIMATE_BYTES), &next)
                    .unwrap();
                me.send_to(&msg(REPORT, i, u64::MAX, 0), &sup).unwrap();
            }
            ESTIMATE => have.push((from, step)),
            TICK => {
                while !hears.iter().all(|j| have.contains(&(*j, step))) {
                    let len = me.recv(&mut buf).unwrap();
                    let (kind, from, s) = parse(&buf[..len]);
                    assert_eq!(kind, ESTIMATE, "agent {i}: expected an estimate");
                    have.push((from, s));
                }
                have.retain(|(_, s)| *s > step);
                me.send_to(&msg(ESTIMATE, i, step + 1, ESTIMATE_BYTES), &next)
                    .unwrap();
                me.send_to(&msg(REPORT, i, step, REPORT_BYTES), &sup)
                    .unwrap();
            }
            STOP => return,
            other => panic!("agent {i}: unexpected message {other}"),
        }
    }
}

/// The Unix-socket lockstep: per-step wall times.
fn uds_run(n: u32, steps: u64) -> Vec<Duration> {
    let dir = tempfile::tempdir().unwrap();
    let sup = UnixDatagram::bind(dir.path().join("sup.sock")).unwrap();
    let exe = std::env::current_exe().unwrap();
    let children: Vec<Child> = (1..=n)
        .map(|i| {
            Command::new(&exe)
                .args([
                    "--uds-child",
                    &i.to_string(),
                    "--uds-n",
                    &n.to_string(),
                    "--uds-dir",
                ])
                .arg(dir.path())
                .stdin(Stdio::null())
                .spawn()
                .unwrap()
        })
        .collect();
    let mut buf = vec![0u8; 4096];
    let mut ready = 0;
    while ready < n {
        let len = sup.recv(&mut buf).unwrap();
        if parse(&buf[..len]).0 == READY {
            ready += 1;
        }
    }
    let to_all = |kind: u8, step: u64| {
        for i in 1..=n {
            sup.send_to(&msg(kind, 0, step, 16), sock(dir.path(), i))
                .unwrap();
        }
    };
    to_all(PUBLISH, 0);
    let mut acks = 0;
    while acks < n {
        let len = sup.recv(&mut buf).unwrap();
        if parse(&buf[..len]).0 == REPORT {
            acks += 1;
        }
    }
    let mut times = Vec::with_capacity(steps as usize);
    for k in 0..WARMUP + steps {
        let t0 = Instant::now();
        sup.send_to(&msg(ESTIMATE, 0, k, ESTIMATE_BYTES), sock(dir.path(), 1))
            .unwrap();
        to_all(TICK, k);
        let mut done = 0;
        while done < n {
            let len = sup.recv(&mut buf).unwrap();
            let (kind, _, step) = parse(&buf[..len]);
            if kind == REPORT && step == k {
                done += 1;
            }
        }
        if k >= WARMUP {
            times.push(t0.elapsed());
        }
    }
    to_all(STOP, 0);
    for mut c in children {
        c.wait().unwrap();
    }
    times
}

fn mp(tag: &str, root: &Path, trivial: bool) -> MultiProcess {
    MultiProcess {
        agent_bin: PathBuf::from(env!("CARGO_BIN_EXE_agent")),
        ipc: IpcOptions {
            run_id: format!("bench-{tag}"),
            prefix: Some(format!("shoal_b{}_{tag}_", std::process::id())),
            root: Some(root.join("iox")),
        },
        step_timeout: Duration::from_secs(30),
        weights_dir: None,
        trivial_agents: trivial,
    }
}

/// The iceoryx2 lockstep with trivial agents: per-step wall times.
fn iox_run(n: u32, steps: u64) -> Vec<Duration> {
    let mut s = Scenario::paper_fleet(n);
    s.duration_s = (WARMUP + steps) as f64 * s.dt_s;
    let plan = Plan::new(
        s,
        "paper fleet",
        Topology::ring(n),
        "ring",
        Mode::Learn,
        None,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let (_, times) =
        run_multi_process_timed(&plan, &out, &mp(&format!("n{n}"), dir.path(), true)).unwrap();
    times[WARMUP as usize..].to_vec()
}

/// (p50, p99, max) in µs and steps/s.
fn stats(t: &[Duration]) -> (f64, f64, f64, f64) {
    let mut us: Vec<f64> = t.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    let total: f64 = us.iter().sum();
    (
        q(0.5),
        q(0.99),
        us[us.len() - 1],
        us.len() as f64 / (total * 1e-6),
    )
}

fn main() {
    let args = Args::parse();
    if let (Some(i), Some(dir), Some(n)) = (args.uds_child, &args.uds_dir, args.uds_n) {
        uds_child(i, dir, n);
        return;
    }
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "lockstep latency, trivial agents, directed ring; {cpus} CPUs; {} steps after {WARMUP} warm-up",
        args.steps
    );
    println!(
        "{:>4} {:<24} {:>9} {:>9} {:>9} {:>9}",
        "N", "mechanism", "p50 us", "p99 us", "max us", "steps/s"
    );
    for &n in &args.agents {
        let iox = stats(&iox_run(n, args.steps));
        let uds = stats(&uds_run(n, args.steps));
        for (name, (p50, p99, max, rate)) in
            [("iceoryx2 (shoal)", iox), ("unix datagram sockets", uds)]
        {
            println!("{n:>4} {name:<24} {p50:>9.1} {p99:>9.1} {max:>9.1} {rate:>9.0}");
        }
        println!(
            "{n:>4} {:<24} {:>9.2}",
            "p50 ratio iceoryx2/uds",
            iox.0 / uds.0
        );
    }
    if args.paper_s > 0.0 {
        let mut s = Scenario::paper();
        s.duration_s = args.paper_s;
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let topo = Topology::load(&root.join("topologies/ring.toml")).unwrap();
        let plan = Plan::new(s, "paper", topo, "ring", Mode::Learn, None).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        let a = run_in_process(&plan, &dir.path().join("in")).unwrap();
        let in_s = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let b = run_multi_process(
            &plan,
            &dir.path().join("mp"),
            &mp("paper", dir.path(), false),
        )
        .unwrap();
        let mp_s = t0.elapsed().as_secs_f64();
        assert_eq!(a.final_state_sha256, b.final_state_sha256);
        println!(
            "paper run, 5 agents, {} s simulated: in-process {in_s:.2} s ({:.1} ms/s), multi-process {mp_s:.2} s ({:.1} ms/s), ratio {:.2}; same final_state_sha256",
            args.paper_s,
            1e3 * in_s / args.paper_s,
            1e3 * mp_s / args.paper_s,
            mp_s / in_s
        );
    }
}
