//! Killing a run's agent processes from outside, as a crash would: finding them in `/proc`
//! and SIGKILLing random ones at random moments from a seeded schedule. Used by the fault
//! tests and the crash-storm bench.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use shoal::config::plan::Plan;
use shoal::output::metrics::Summary;
use shoal::run::error::RunError;
use shoal::run::ipc::MultiProcess;

use crate::run_multi_process_with;

/// How long a storm waits for its run to reach the first moment to kill, s.
pub const STORM_START_TIMEOUT_S: u64 = 120;
/// How often a storm waiting for its run looks again, ms.
const STORM_POLL_MS: u64 = 2;

/// Draw `i` of the seeded stream `seed` (SplitMix64 of seed + i: counter-based, so the
/// schedule is the same on every run).
pub fn draw(seed: u64, i: u64) -> u64 {
    let mut z = seed.wrapping_add(i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The pid of agent `id`'s live process in run `run_id`, a child of this process.
pub fn agent_pid(run_id: &str, id: u32) -> Option<u32> {
    let me = std::process::id().to_string();
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // pid (comm) state ppid …; comm may hold spaces, so split after the last ')'.
        let after = &stat[stat.rfind(')').map_or(0, |i| i + 1)..];
        let mut f = after.split_whitespace();
        let (state, ppid) = (f.next(), f.next());
        if ppid != Some(me.as_str()) || state == Some("Z") {
            continue;
        }
        let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<String> = cmd
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let has = |flag: &str, v: &str| args.windows(2).any(|w| w[0] == flag && w[1] == v);
        if has("--id", &id.to_string()) && has("--run-id", run_id) {
            return Some(pid);
        }
    }
    None
}

/// SIGKILLs `pid`; whether the signal was delivered (the process existed).
pub fn kill_9(pid: u32) -> bool {
    crate::signal(pid, crate::SIGKILL)
}

/// Where a storm is.
pub enum Phase {
    /// Not yet (before the first moment to kill).
    Wait,
    /// Kill.
    Go,
    /// Stop.
    Done,
}

/// One kill of a storm.
#[derive(Debug, Clone, Copy)]
pub struct Kill {
    /// The agent killed.
    pub agent: u32,
    /// Its process.
    pub pid: u32,
    /// When.
    pub at: Instant,
}

/// Kills random agents (1..=`agents`) of run `run_id` at random moments, `delay_ms` apart
/// (uniform, wall clock), while `phase()` says so, until `target` kills; the draws come from
/// `seed`. An agent that has no live process at its moment (it is being restarted, or its
/// killed process has not finished exiting) is skipped. Returns the kills made.
pub fn storm(
    run_id: &str,
    agents: u32,
    seed: u64,
    target: usize,
    delay_ms: (u64, u64),
    phase: impl Fn() -> Phase,
) -> Vec<Kill> {
    let mut kills = Vec::new();
    let mut i = 0;
    let t0 = Instant::now();
    while kills.len() < target {
        match phase() {
            Phase::Wait => {
                assert!(
                    t0.elapsed() < Duration::from_secs(STORM_START_TIMEOUT_S),
                    "the run never got to the storm"
                );
                std::thread::sleep(Duration::from_millis(STORM_POLL_MS));
                continue;
            }
            Phase::Done => break,
            Phase::Go => {}
        }
        let (lo, hi) = delay_ms;
        let delay = lo + draw(seed, 2 * i) % (hi - lo + 1);
        let agent = 1 + (draw(seed, 2 * i + 1) % u64::from(agents)) as u32;
        i += 1;
        std::thread::sleep(Duration::from_millis(delay));
        // A process killed a moment ago may not be a zombie yet (its exit is under way):
        // it is not killed, nor counted, twice.
        if let Some(pid) = agent_pid(run_id, agent)
            && kills.iter().all(|k: &Kill| k.pid != pid)
            && kill_9(pid)
        {
            kills.push(Kill {
                agent,
                pid,
                at: Instant::now(),
            });
        }
    }
    kills
}

/// Runs `p` multi-process into `out` while a storm (seed, target kills, delays as in
/// [`storm`]) kills its agents between `from_s` and `until_s` of simulated time (by the
/// steps handed to the outputs). Returns the run's result and the kills.
pub fn run_with_storm(
    p: &Plan,
    out: &Path,
    mp: &MultiProcess,
    (seed, target, delay_ms): (u64, usize, (u64, u64)),
    (from_s, until_s): (f64, f64),
) -> (Result<Summary, RunError>, Vec<Kill>) {
    let dt = p.scenario.dt_s;
    let (from, until) = ((from_s / dt) as u64, (until_s / dt) as u64);
    let agents = p.topology.agents();
    let handed = AtomicU64::new(0);
    std::thread::scope(|sc| {
        let run = sc.spawn(|| {
            run_multi_process_with(p, out, mp, &mut |k| handed.store(k + 1, Ordering::Relaxed))
        });
        let kills = storm(
            &mp.ipc.run_id,
            agents,
            seed,
            target,
            delay_ms,
            || match handed.load(Ordering::Relaxed) {
                k if k < from => Phase::Wait,
                k if k < until => Phase::Go,
                _ => Phase::Done,
            },
        );
        (run.join().unwrap(), kills)
    })
}

/// Agent `id`'s kills in `kills` and the process starts its restarts in `summary` took.
pub fn kills_and_attempts(kills: &[Kill], summary: &Summary, id: u32) -> (u32, u32) {
    let killed = kills.iter().filter(|k| k.agent == id).count() as u32;
    let attempts = summary
        .restarts
        .iter()
        .filter(|r| r.agent == id)
        .map(|r| r.attempts)
        .sum();
    (killed, attempts)
}
