//! Lockstep latency: the wall time of one lockstep step of the default scenario (h = 20 ms:
//! one message exchange, and for paper agents 20 RK4 substeps) for N agents on a directed
//! ring, with trivial agents (no dynamics, the protocol only) and with the paper's agents
//! (learning, 16³ lattice), measured the same way in the same run: the in-process
//! runner (no IPC; paper agents only), shoal's iceoryx2 lockstep, and a plain
//! Unix-datagram-socket lockstep with the same protocol (the baseline a user would write).
//! Then the paper run multi-process against in-process.
//!
//! `cargo bench -p shoal-agent --bench lockstep_latency -- --agents 5,10,20,50,100 --steps 2000`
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
use shoal::agent::Agent;
use shoal::controller::Mode;
use shoal::leader::{LeaderTrajectory, a0_matrix};
use shoal::lockstep::Lockstep;
use shoal::lockstep::ipc::{IpcOptions, MultiProcess, run_multi_process, run_multi_process_timed};
use shoal::observer::Estimate;
use shoal::runner::{Plan, run_in_process};
use shoal::scenario::Scenario;
use shoal::topology::Topology;
use shoal::{Mat6, Vec6};

#[derive(Debug, Parser)]
struct Args {
    /// Agent counts to measure.
    #[arg(long, value_delimiter = ',', default_value = "5,20")]
    agents: Vec<u32>,
    /// Which agents: `trivial` (protocol only), `paper` (the real dynamics), or both.
    #[arg(long, value_delimiter = ',', default_value = "trivial,paper")]
    kinds: Vec<String>,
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
    /// Internal: the Unix-socket agents run the paper's dynamics.
    #[arg(long, hide = true)]
    uds_paper: bool,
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

/// An estimate message carrying (χ̂, Â).
fn estimate_msg(from: u32, step: u64, e: &Estimate) -> Vec<u8> {
    let mut m = msg(ESTIMATE, from, step, ESTIMATE_BYTES);
    for (k, v) in e.chi.iter().chain(e.a.iter()).enumerate() {
        m[13 + 8 * k..21 + 8 * k].copy_from_slice(&v.to_le_bytes());
    }
    m
}

fn estimate_of(m: &[u8]) -> Estimate {
    let v = |k: usize| f64::from_le_bytes(m[13 + 8 * k..21 + 8 * k].try_into().unwrap());
    Estimate {
        chi: Vec6::from_fn(|r, _| v(r)),
        a: Mat6::from_fn(|r, c| v(6 + c * 6 + r)),
    }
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

/// A Unix-socket agent of the ring: hears i − 1 (agent 1: the leader and agent n). With
/// `paper` it steps agent i of `Scenario::paper_fleet(n)` on the estimates it receives.
fn uds_child(i: u32, dir: &Path, n: u32, paper: bool) {
    let me = UnixDatagram::bind(sock(dir, i)).unwrap();
    let sup = dir.join("sup.sock");
    let next = sock(dir, i % n + 1);
    let hears: Vec<u32> = if i == 1 { vec![0, n] } else { vec![i - 1] };
    let s = Scenario::paper_fleet(n);
    let mut agent = paper.then(|| Agent::new(&s, i, Mode::Learn, None));
    let own = |a: &Option<Agent>| a.as_ref().map_or(Estimate::zero(), Agent::estimate);
    me.send_to(&msg(READY, i, 0, 0), &sup).unwrap();
    let mut buf = vec![0u8; 4096];
    let mut have: Vec<(u32, u64, Estimate)> = Vec::new();
    loop {
        let len = me.recv(&mut buf).unwrap();
        let (kind, from, step) = parse(&buf[..len]);
        match kind {
            PUBLISH => {
                me.send_to(&estimate_msg(i, 0, &own(&agent)), &next)
                    .unwrap();
                me.send_to(&msg(REPORT, i, u64::MAX, 0), &sup).unwrap();
            }
            ESTIMATE => have.push((from, step, estimate_of(&buf[..len]))),
            TICK => {
                while !hears
                    .iter()
                    .all(|j| have.iter().any(|h| (h.0, h.1) == (*j, step)))
                {
                    let len = me.recv(&mut buf).unwrap();
                    let (kind, from, s) = parse(&buf[..len]);
                    assert_eq!(kind, ESTIMATE, "agent {i}: expected an estimate");
                    have.push((from, s, estimate_of(&buf[..len])));
                }
                if let Some(a) = agent.as_mut() {
                    let held: Vec<(f64, Estimate)> = hears
                        .iter()
                        .map(|j| {
                            let h = have.iter().find(|h| (h.0, h.1) == (*j, step)).unwrap();
                            (1.0, h.2)
                        })
                        .collect();
                    a.step(held.iter().map(|(w, e)| (*w, e))).unwrap();
                }
                have.retain(|h| h.1 > step);
                me.send_to(&estimate_msg(i, step + 1, &own(&agent)), &next)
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
fn uds_run(n: u32, steps: u64, paper: bool) -> Vec<Duration> {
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
                .args(paper.then_some("--uds-paper"))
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
    let s = Scenario::paper_fleet(n);
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    for k in 0..WARMUP + steps {
        let t0 = Instant::now();
        let e = Estimate {
            chi: *leader.state(),
            a: a0,
        };
        sup.send_to(&estimate_msg(0, k, &e), sock(dir.path(), 1))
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
        leader.advance();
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

fn fleet_plan(n: u32, steps: u64) -> Plan {
    let mut s = Scenario::paper_fleet(n);
    s.duration_s = (WARMUP + steps) as f64 * s.dt_s;
    Plan::new(
        s,
        "paper fleet",
        Topology::ring(n),
        "ring",
        Mode::Learn,
        None,
    )
    .unwrap()
}

/// The iceoryx2 lockstep: per-step wall times, and the agents' peak memory (KiB).
fn iox_run(n: u32, steps: u64, paper: bool) -> (Vec<Duration>, Vec<u64>) {
    let plan = fleet_plan(n, steps);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let tag = format!("n{n}{}", if paper { "p" } else { "t" });
    let (summary, times) =
        run_multi_process_timed(&plan, &out, &mp(&tag, dir.path(), !paper)).unwrap();
    (
        times[WARMUP as usize..].to_vec(),
        summary.agent_peak_rss_kib,
    )
}

/// The in-process runner: per-step wall times of `Lockstep::step` (no outputs).
fn in_process_run(n: u32, steps: u64) -> Vec<Duration> {
    let plan = fleet_plan(n, steps);
    let mut ls = Lockstep::new(&plan);
    let mut times = Vec::with_capacity(steps as usize);
    for k in 0..WARMUP + steps {
        let t0 = Instant::now();
        ls.step(|_, _, _, _| Ok(())).unwrap();
        if k >= WARMUP {
            times.push(t0.elapsed());
        }
    }
    times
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
        uds_child(i, dir, n, args.uds_paper);
        return;
    }
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    println!(
        "lockstep latency, directed ring, one step of h = {} s; {cpus} CPUs; {} steps after {WARMUP} warm-up",
        Scenario::paper().dt_s,
        args.steps
    );
    println!(
        "{:>4} {:<8} {:<24} {:>9} {:>9} {:>9} {:>9} {:>12}",
        "N", "agents", "mechanism", "p50 us", "p99 us", "max us", "steps/s", "peak KiB/agent"
    );
    for &n in &args.agents {
        for kind in &args.kinds {
            let paper = match kind.as_str() {
                "paper" => true,
                "trivial" => false,
                other => panic!("--kinds: {other:?} is not trivial or paper"),
            };
            let (iox_t, mem) = iox_run(n, args.steps, paper);
            let iox = stats(&iox_t);
            let uds = stats(&uds_run(n, args.steps, paper));
            let mut rows = vec![("iceoryx2 (shoal)", iox), ("unix datagram sockets", uds)];
            if paper {
                rows.insert(
                    0,
                    ("in-process (no IPC)", stats(&in_process_run(n, args.steps))),
                );
            }
            for (name, (p50, p99, max, rate)) in rows {
                let m = match name {
                    "iceoryx2 (shoal)" => {
                        format!("{}", mem.iter().max().copied().unwrap_or(0))
                    }
                    _ => String::new(),
                };
                println!(
                    "{n:>4} {kind:<8} {name:<24} {p50:>9.1} {p99:>9.1} {max:>9.1} {rate:>9.0} {m:>12}"
                );
            }
            println!(
                "{n:>4} {kind:<8} {:<24} {:>9.2}",
                "p50 ratio iceoryx2/uds",
                iox.0 / uds.0
            );
        }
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
