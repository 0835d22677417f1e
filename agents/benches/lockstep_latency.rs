//! Lockstep latency and end-to-end speed of the multi-process lockstep, each against its
//! floor or reference measured in the same run:
//!
//! * per step, for N agents on a directed ring (leader → 1 → 2 → … → N → 1), `--steps`
//!   steps after a warm-up, the default scenario's h (20 ms, 20 substeps):
//!   - `futex barrier (floor)`: N processes that do nothing but a barrier over shared
//!     memory, every process sleeping on a futex (the least a lockstep step can cost here);
//!   - `iceoryx2 (shoal)`, trivial agents: shoal's lockstep with agents that skip the
//!     dynamics (its protocol and outputs only);
//!   - paper agents (learning, 16³): `in-process` (one core) and `iceoryx2 (shoal)`.
//!
//!   A step's time is the wall time between two consecutive steps handed to the outputs;
//!   without a barrier steps complete in bursts, so the mean (wall / steps) is printed
//!   beside p50, p99 and max, with the system time per step and the CPU use (user + sys over
//!   wall, all processes);
//! * `--e2e S`: whole runs of S simulated seconds (outputs included) of the paper's five
//!   agents (`--e2e-agents 5`, the README's ring) or a generated fleet, in-process and
//!   multi-process alternating for `--pairs` pairs, with the ratio of each pair
//!   (`--e2e-topology FILE` instead of the ring, `--window W` for the multi-process runs,
//!   `--multi-only` to profile those alone);
//! * `--events R`: the wake-up mechanism, R notify/wait round trips between two processes
//!   with iceoryx2's default event (`ipc::Service`) and with shoal's `WakeService`
//!   (iceoryx2-cal's semaphore-based event), alternating, three runs each.
//!
//! `cargo bench -p shoal-agent --bench lockstep_latency -- --agents 5,20 --steps 5000`
//! `cargo bench -p shoal-agent --bench lockstep_latency -- --agents 0 --e2e 300 --pairs 3`
//! `cargo bench -p shoal-agent --bench lockstep_latency -- --agents 0 --events 20000`

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use shoal::config::plan::Plan;
use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::output::metrics::Summary;
use shoal::run::ipc::{IpcOptions, MultiProcess};
use shoal::world::topology::Topology;
use shoal_test_support::{bin, root, run_in_process_with, run_multi_process_with};

#[derive(Debug, Parser)]
struct Args {
    /// Agent counts of the per-step table (0: none).
    #[arg(long, value_delimiter = ',', default_value = "5,20")]
    agents: Vec<u32>,
    /// Which agents: `trivial` (protocol only, with the futex floor), `paper`, or both.
    #[arg(long, value_delimiter = ',', default_value = "trivial,paper")]
    kinds: Vec<String>,
    /// Steps per measurement (after the warm-up).
    #[arg(long, default_value_t = 5000)]
    steps: u64,
    /// `default` (h = 20 ms, model hold) or `zoh` (scenarios/paper-zoh.toml: h = 1 ms).
    #[arg(long, default_value = "default")]
    scenario: String,
    /// Simulated seconds of the end-to-end pairs (0: none).
    #[arg(long, default_value_t = 0.0)]
    e2e: f64,
    /// Agents of the end-to-end runs (5: the paper's vehicles on the README's ring; other
    /// N: a generated fleet on a generated ring).
    #[arg(long, value_delimiter = ',', default_value = "5")]
    e2e_agents: Vec<u32>,
    /// End-to-end pairs (in-process, multi-process) per agent count.
    #[arg(long, default_value_t = 3)]
    pairs: u32,
    /// Only the multi-process run of each pair, no ratio (for profiling it).
    #[arg(long)]
    multi_only: bool,
    /// The end-to-end runs' topology file instead of the ring (its agent count must be one
    /// of `--e2e-agents`'), e.g. topologies/star.toml.
    #[arg(long)]
    e2e_topology: Option<PathBuf>,
    /// The end-to-end multi-process runs' window, steps (default: `default_window`).
    #[arg(long)]
    window: Option<u64>,
    /// Round trips of the event-mechanism comparison (0: none).
    #[arg(long, default_value_t = 0)]
    events: u64,
    /// Internal: run as the event comparison's echo process (`default` or `semaphore`).
    #[arg(long, hide = true)]
    event_echo: Option<String>,
    /// Internal: the event comparison's iceoryx2 prefix and root.
    #[arg(long, hide = true, num_args = 2)]
    event_iox: Vec<String>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
    /// Internal: run as floor process i.
    #[arg(long, hide = true)]
    floor_child: Option<u32>,
    /// Internal: the floor's shared file.
    #[arg(long, hide = true)]
    floor_file: Option<PathBuf>,
}

const WARMUP: u64 = 200;

/// The futex barrier's shared words: the generation the supervisor starts, how many of the
/// processes have not finished it, and whether to stop.
#[repr(C)]
struct Barrier {
    generation: AtomicU32,
    remaining: AtomicU32,
    stop: AtomicU32,
}

fn futex_wait(word: &AtomicU32, expected: u32) {
    // SAFETY: FUTEX_WAIT on a valid, aligned u32 of a shared mapping; a spurious return is
    // handled by the callers' loops.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            std::ptr::null::<libc::timespec>(),
        );
    }
}

fn futex_wake(word: &AtomicU32, n: i32) {
    // SAFETY: FUTEX_WAKE on a valid, aligned u32 of a shared mapping.
    unsafe {
        libc::syscall(libc::SYS_futex, word.as_ptr(), libc::FUTEX_WAKE, n);
    }
}

/// Maps the barrier of `file` (created with its size by the supervisor).
fn map_barrier(file: &Path) -> &'static Barrier {
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(file)
        .unwrap();
    use std::os::fd::AsRawFd;
    // SAFETY: a shared read-write mapping of a file of at least size_of::<Barrier>() bytes,
    // kept for the life of the process; Barrier is plain atomics.
    unsafe {
        let p = libc::mmap(
            std::ptr::null_mut(),
            std::mem::size_of::<Barrier>(),
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED,
            f.as_raw_fd(),
            0,
        );
        assert_ne!(p, libc::MAP_FAILED, "mmap the barrier");
        &*(p as *const Barrier)
    }
}

fn floor_child(file: &Path) {
    let b = map_barrier(file);
    let mut seen = 0;
    loop {
        let g = loop {
            let g = b.generation.load(Ordering::Acquire);
            if g != seen {
                break g;
            }
            futex_wait(&b.generation, seen);
        };
        seen = g;
        if b.stop.load(Ordering::Acquire) == 1 {
            return;
        }
        if b.remaining.fetch_sub(1, Ordering::AcqRel) == 1 {
            futex_wake(&b.remaining, 1);
        }
    }
}

/// CPU seconds (user, sys) of this process and its reaped children.
fn cpu_times() -> (f64, f64) {
    let get = |who| {
        // SAFETY: getrusage fills the struct it is given.
        let mut r: libc::rusage = unsafe { std::mem::zeroed() };
        unsafe { libc::getrusage(who, &mut r) };
        let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
        (s(r.ru_utime), s(r.ru_stime))
    };
    let (a, b) = (get(libc::RUSAGE_SELF), get(libc::RUSAGE_CHILDREN));
    (a.0 + b.0, a.1 + b.1)
}

/// What one measurement gives: per-step wall times, and the run's wall, user and sys seconds.
struct Measured {
    steps: Vec<Duration>,
    wall_s: f64,
    user_s: f64,
    sys_s: f64,
    peak_kib: Option<u64>,
}

fn measure(f: impl FnOnce(&mut Vec<Duration>) -> Option<u64>) -> Measured {
    let (u0, s0) = cpu_times();
    let t0 = Instant::now();
    let mut steps = Vec::new();
    let peak_kib = f(&mut steps);
    let wall_s = t0.elapsed().as_secs_f64();
    let (u1, s1) = cpu_times();
    Measured {
        steps,
        wall_s,
        user_s: u1 - u0,
        sys_s: s1 - s0,
        peak_kib,
    }
}

/// The futex barrier floor: N processes, `steps` barriers after the warm-up.
fn floor_run(n: u32, steps: u64) -> Measured {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("barrier");
    std::fs::write(&file, vec![0u8; std::mem::size_of::<Barrier>()]).unwrap();
    let b = map_barrier(&file);
    let exe = std::env::current_exe().unwrap();
    measure(|times| {
        let mut children: Vec<Child> = (1..=n)
            .map(|i| {
                Command::new(&exe)
                    .arg("--floor-child")
                    .arg(i.to_string())
                    .arg("--floor-file")
                    .arg(&file)
                    .stdin(Stdio::null())
                    .spawn()
                    .unwrap()
            })
            .collect();
        let mut last = Instant::now();
        for k in 0..WARMUP + steps {
            b.remaining.store(n, Ordering::Release);
            b.generation.fetch_add(1, Ordering::AcqRel);
            futex_wake(&b.generation, i32::MAX);
            loop {
                let r = b.remaining.load(Ordering::Acquire);
                if r == 0 {
                    break;
                }
                futex_wait(&b.remaining, r);
            }
            let now = Instant::now();
            if k >= WARMUP {
                times.push(now - last);
            }
            last = now;
        }
        b.stop.store(1, Ordering::Release);
        b.generation.fetch_add(1, Ordering::AcqRel);
        futex_wake(&b.generation, i32::MAX);
        for c in &mut children {
            c.wait().unwrap();
        }
        None
    })
}

fn scenario(name: &str, n: u32) -> Scenario {
    let mut s = if n == 5 {
        Scenario::paper()
    } else {
        Scenario::paper_fleet(n)
    };
    match name {
        "default" => {}
        "zoh" => {
            let z = Scenario::load(&root().join("scenarios/paper-zoh.toml")).unwrap();
            s.dt_s = z.dt_s;
            s.substeps = z.substeps;
            s.neighbour_hold = z.neighbour_hold;
            s.output = z.output;
            s.metrics = z.metrics;
        }
        other => panic!("--scenario: {other:?} is not default or zoh"),
    }
    s
}

/// A learning plan for `s` on the generated ring of `n` agents.
fn ring_plan(s: Scenario, n: u32) -> Plan {
    Plan::new(s, "bench", Topology::ring(n), "ring", Mode::Learn, None).unwrap()
}

fn mp(tag: &str, root: &Path, trivial: bool) -> MultiProcess {
    let mut mp = MultiProcess::new(
        bin("agent"),
        IpcOptions {
            run_id: format!("bench-{tag}"),
            prefix: Some(format!("shoal_b{}_{tag}_", std::process::id())),
            root: Some(root.join("iox")),
        },
    );
    mp.step_timeout = Duration::from_secs(60);
    mp.trivial_agents = trivial;
    mp
}

/// A whole run (outputs included), in-process or multi-process, with the wall time between
/// consecutive steps after the warm-up.
fn lockstep_run(p: &Plan, multi: Option<MultiProcess>, warmup: u64) -> (Measured, Summary) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mut summary = None;
    let m = measure(|times| {
        let mut last = Instant::now();
        let mut progress = |k: u64| {
            let now = Instant::now();
            if k >= warmup {
                times.push(now - last);
            }
            last = now;
        };
        let s = match &multi {
            None => run_in_process_with(p, &out, &mut progress).unwrap(),
            Some(mp) => run_multi_process_with(p, &out, mp, &mut progress).unwrap(),
        };
        let peak = s.agent_peak_rss_kib.iter().max().copied();
        summary = Some(s);
        peak
    });
    (m, summary.expect("ran"))
}

/// p50, p99, max and mean of the per-step times, µs.
fn stats(t: &[Duration]) -> (f64, f64, f64, f64) {
    let mut us: Vec<f64> = t.iter().map(|d| d.as_secs_f64() * 1e6).collect();
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    let mean = us.iter().sum::<f64>() / us.len() as f64;
    (q(0.5), q(0.99), us[us.len() - 1], mean)
}

fn row(n: u32, kind: &str, name: &str, m: &Measured) -> (f64, f64) {
    let (p50, p99, max, mean) = stats(&m.steps);
    let steps = m.steps.len() as f64;
    let peak = m.peak_kib.map_or(String::new(), |k| k.to_string());
    println!(
        "{n:>4} {kind:<8} {name:<24} {p50:>9.1} {p99:>9.1} {max:>9.1} {mean:>9.1} {:>9.0} {:>9.1} {:>6.0} {peak:>9}",
        1e6 / mean,
        m.sys_s * 1e6 / steps,
        100.0 * (m.user_s + m.sys_s) / m.wall_s,
    );
    (p50, mean)
}

fn per_step_table(args: &Args) {
    let dir = tempfile::tempdir().unwrap();
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let h = scenario(&args.scenario, 5);
    println!(
        "lockstep per step, directed ring, h = {} s x {} substeps ({} scenario); {cpus} CPUs; {} steps after {WARMUP} warm-up",
        h.dt_s, h.substeps, args.scenario, args.steps
    );
    println!(
        "{:>4} {:<8} {:<24} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6} {:>9}",
        "N",
        "agents",
        "mechanism",
        "p50 us",
        "p99 us",
        "max us",
        "mean us",
        "steps/s",
        "sys us/st",
        "cpu %",
        "peak KiB"
    );
    for &n in &args.agents {
        let mut s = scenario(&args.scenario, n);
        s.duration_s = (WARMUP + args.steps) as f64 * s.dt_s;
        let p = ring_plan(s, n);
        for kind in &args.kinds {
            match kind.as_str() {
                "trivial" => {
                    let floor = floor_run(n, args.steps);
                    let (f50, fmean) = row(n, kind, "futex barrier (floor)", &floor);
                    let (m, _) =
                        lockstep_run(&p, Some(mp(&format!("t{n}"), dir.path(), true)), WARMUP);
                    let (i50, imean) = row(n, kind, "iceoryx2 (shoal)", &m);
                    println!(
                        "{n:>4} {kind:<8} {:<24} {:>9.2}   (mean ratio {:.2})",
                        "p50 ratio iceoryx2/floor",
                        i50 / f50,
                        imean / fmean
                    );
                }
                "paper" => {
                    let (a, sa) = lockstep_run(&p, None, WARMUP);
                    let (_, amean) = row(n, kind, "in-process (one core)", &a);
                    let (b, sb) =
                        lockstep_run(&p, Some(mp(&format!("p{n}"), dir.path(), false)), WARMUP);
                    let (_, bmean) = row(n, kind, "iceoryx2 (shoal)", &b);
                    assert_eq!(sa.final_state_sha256, sb.final_state_sha256, "same bits");
                    println!(
                        "{n:>4} {kind:<8} {:<24} {:>9.2}   (same final_state_sha256)",
                        "mean ratio iceoryx2/in",
                        bmean / amean
                    );
                }
                other => panic!("--kinds: {other:?} is not trivial or paper"),
            }
        }
    }
}

fn end_to_end(args: &Args) {
    let dir = tempfile::tempdir().unwrap();
    for &n in &args.e2e_agents {
        let mut s = scenario(&args.scenario, n);
        s.duration_s = args.e2e;
        let (topology, name) = match &args.e2e_topology {
            None => (Topology::ring(n), "ring".to_string()),
            Some(f) => (Topology::load(f).unwrap(), f.display().to_string()),
        };
        assert_eq!(topology.agents(), n, "--e2e-topology: agents");
        let p = Plan::new(s, "bench", topology, &name, Mode::Learn, None).unwrap();
        let window = args.window.map_or("default".to_string(), |w| w.to_string());
        println!(
            "end to end: {n} agents, {name}, {} scenario, {} s simulated, window {window}, outputs included; wall_s is the run (figures not drawn), start_s the part of it until step 0 was in",
            args.scenario, args.e2e
        );
        println!(
            "{:>4} {:>10} {:>8} {:>8} {:>6} {:>12} {:>8} {:>8} {:>8} {:>6} {:>7}",
            "pair",
            "in wall_s",
            "user",
            "sys",
            "cpu%",
            "multi wall_s",
            "start_s",
            "user",
            "sys",
            "cpu%",
            "ratio"
        );
        let cpu = |m: &Measured| 100.0 * (m.user_s + m.sys_s) / m.wall_s;
        let mut ratios = Vec::new();
        for pair in 1..=args.pairs {
            let a = (!args.multi_only).then(|| lockstep_run(&p, None, 0));
            let mut m = mp(&format!("e{n}_{pair}"), dir.path(), false);
            m.window = args.window;
            let (b, sb) = lockstep_run(&p, Some(m), 0);
            let start_s = b.steps.first().map_or(f64::NAN, Duration::as_secs_f64);
            let wb = sb.wall_s;
            let Some((a, sa)) = a else {
                println!(
                    "{pair:>4} {:>10} {:>8} {:>8} {:>6} {wb:>12.3} {start_s:>8.3} {:>8.2} {:>8.2} {:>6.0} {:>7}",
                    "-",
                    "-",
                    "-",
                    "-",
                    b.user_s,
                    b.sys_s,
                    cpu(&b),
                    "-"
                );
                continue;
            };
            assert_eq!(sa.final_state_sha256, sb.final_state_sha256, "same bits");
            let wa = sa.wall_s;
            ratios.push(wb / wa);
            println!(
                "{pair:>4} {wa:>10.3} {:>8.2} {:>8.2} {:>6.0} {wb:>12.3} {start_s:>8.3} {:>8.2} {:>8.2} {:>6.0} {:>7.3}",
                a.user_s,
                a.sys_s,
                cpu(&a),
                b.user_s,
                b.sys_s,
                cpu(&b),
                wb / wa
            );
        }
        if ratios.is_empty() {
            continue;
        }
        ratios.sort_by(f64::total_cmp);
        println!(
            "{n} agents: median ratio multi/in {:.3} over {} pairs; final_state_sha256 the same in every run",
            ratios[ratios.len() / 2],
            ratios.len()
        );
    }
}

/// The event comparison's two events (ping: parent → echo, pong: echo → parent) on service
/// type `S`; `echo` is the echo process's side. Returns (listener, notifier) and the node.
fn event_ports<S: iceoryx2::service::Service>(
    prefix: &str,
    root: &str,
    wake: bool,
    echo: bool,
) -> (
    iceoryx2::node::Node<S>,
    iceoryx2::port::listener::Listener<S>,
    iceoryx2::port::notifier::Notifier<S>,
) {
    use iceoryx2::prelude::*;
    let node = NodeBuilder::new()
        .config(&event_config(prefix, root, wake))
        .create::<S>()
        .unwrap();
    let ev = |name: &str| {
        node.service_builder(&ServiceName::new(name).unwrap())
            .event()
            .open_or_create()
            .unwrap()
    };
    let (ping, pong) = (ev("events/ping"), ev("events/pong"));
    let (l, n) = if echo { (&ping, &pong) } else { (&pong, &ping) };
    let listener = l.listener_builder().create().unwrap();
    let notifier = n.notifier_builder().create().unwrap();
    (node, listener, notifier)
}

fn event_options(prefix: &str, root: &str) -> IpcOptions {
    IpcOptions {
        run_id: "events".into(),
        prefix: Some(prefix.into()),
        root: Some(PathBuf::from(root)),
    }
}

/// The configuration shoal's runs use for `WakeService` (`wake`) or for everything else.
fn event_config(prefix: &str, root: &str, wake: bool) -> iceoryx2::config::Config {
    let o = event_options(prefix, root);
    if wake { o.wake_config() } else { o.config() }.unwrap()
}

fn wait_one<S: iceoryx2::service::Service>(l: &iceoryx2::port::listener::Listener<S>) {
    let mut got = false;
    while !got {
        l.timed_wait(|_| got = true, Duration::from_secs(1))
            .unwrap();
    }
}

fn event_echo<S: iceoryx2::service::Service>(prefix: &str, root: &str, wake: bool) {
    let (_node, l, n) = event_ports::<S>(prefix, root, wake, true);
    n.notify().unwrap(); // ready
    loop {
        wait_one(&l);
        n.notify().unwrap();
    }
}

/// Round trips per second through `S`'s events with an echo process; µs per round trip.
fn event_round_trip<S: iceoryx2::service::Service>(kind: &str, rounds: u64, tag: &str) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("shoal_e{}_{tag}_", std::process::id());
    let root = dir.path().join("iox").display().to_string();
    let wake = kind == "semaphore";
    let (node, l, n) = event_ports::<S>(&prefix, &root, wake, false);
    let mut echo = Command::new(std::env::current_exe().unwrap())
        .args([
            "--agents",
            "0",
            "--event-echo",
            kind,
            "--event-iox",
            &prefix,
            &root,
        ])
        .spawn()
        .unwrap();
    wait_one(&l);
    for _ in 0..WARMUP {
        n.notify().unwrap();
        wait_one(&l);
    }
    let t0 = Instant::now();
    for _ in 0..rounds {
        n.notify().unwrap();
        wait_one(&l);
    }
    let us = t0.elapsed().as_secs_f64() * 1e6 / rounds as f64;
    echo.kill().unwrap();
    echo.wait().unwrap();
    drop((l, n));
    drop(node);
    event_options(&prefix, &root)
        .remove_isolated_leftovers(shoal::run::ipc::service::Existing::NOTHING)
        .unwrap();
    us
}

fn events_table(rounds: u64) {
    use shoal::run::ipc::service::WakeService;
    println!(
        "wake-up mechanism: notify + wait round trips between two processes, {rounds} after {WARMUP} warm-up"
    );
    println!(
        "{:>4} {:>22} {:>22} {:>7}",
        "run", "default event µs", "semaphore event µs", "ratio"
    );
    let mut ratios = Vec::new();
    for run in 1..=3 {
        let a = event_round_trip::<iceoryx2::service::ipc::Service>(
            "default",
            rounds,
            &format!("d{run}"),
        );
        let b = event_round_trip::<WakeService>("semaphore", rounds, &format!("s{run}"));
        ratios.push(b / a);
        println!("{run:>4} {a:>22.1} {b:>22.1} {:>7.3}", b / a);
    }
    ratios.sort_by(f64::total_cmp);
    println!("median ratio semaphore/default {:.3}", ratios[1]);
}

fn main() {
    let args = Args::parse();
    if let Some(kind) = &args.event_echo {
        let (prefix, root) = (&args.event_iox[0], &args.event_iox[1]);
        match kind.as_str() {
            "default" => event_echo::<iceoryx2::service::ipc::Service>(prefix, root, false),
            _ => event_echo::<shoal::run::ipc::service::WakeService>(prefix, root, true),
        }
        return;
    }
    if args.events > 0 {
        events_table(args.events);
    }
    if let (Some(_), Some(file)) = (args.floor_child, &args.floor_file) {
        floor_child(file);
        return;
    }
    if args.agents.iter().any(|&n| n > 0) {
        per_step_table(&args);
    }
    if args.e2e > 0.0 {
        end_to_end(&args);
    }
}
