//! Host failover: where the agents of a lost host go ([`reassign`]), and the planned loss of a
//! host at a step boundary (`--kill-host NAME@T`, [`HostKill`], [`schedule`]).
//!
//! A lost host's agents are restarted on the surviving hosts from the supervisor's last
//! complete boundary state of each (the step after its last record, its vehicle there, its
//! observer's rejoin value) and its W̄, exactly as an agent that crashed on one machine
//! ([`super::super::coordinator`]); only their host changes. Which surviving host takes an
//! agent does not change a bit of the run (no assignment does), so [`reassign`] only keeps
//! the cut small: in ascending agent order each goes to the surviving host holding most of
//! its graph neighbours, ties to the host with fewer agents, then to the first.
//!
//! A planned `--kill-host NAME@T` is a failover at a step boundary: every agent on the host
//! at T gets a planned kill at T's boundary (so each parks there, as for `--kill`), and once
//! the last of them has parked the host is ended and they are restarted on the others. The
//! restarts are the planned kills', so the run's bits are the same on every rerun.

use crate::config::faults::Kill;
use crate::world::topology::Topology;

/// Errors of `--kill-host`.
#[derive(Debug, thiserror::Error)]
pub enum HostKillError {
    /// The text is not NAME@T.
    #[error("--kill-host {given:?}: {why} (expected NAME@T, e.g. b@2.5)")]
    Parse {
        /// What was given.
        given: String,
        /// What is wrong.
        why: String,
    },
    /// It cannot be carried out in this run.
    #[error("--kill-host {kill}: {why}")]
    Invalid {
        /// The kill.
        kill: String,
        /// What is wrong.
        why: String,
    },
}

/// A planned host loss: host `host` (hosts.toml's name) at the first step boundary at or
/// after `t_s` simulated seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct HostKill {
    /// The host's name.
    pub host: String,
    /// When, simulated seconds.
    pub t_s: f64,
}

impl std::fmt::Display for HostKill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.host, self.t_s)
    }
}

impl std::str::FromStr for HostKill {
    type Err = HostKillError;
    fn from_str(s: &str) -> Result<Self, HostKillError> {
        let bad = |why: &str| HostKillError::Parse {
            given: s.to_string(),
            why: why.to_string(),
        };
        let (h, t) = s.rsplit_once('@').ok_or_else(|| bad("no '@'"))?;
        let host = h.trim();
        if host.is_empty() {
            return Err(bad("no host name before '@'"));
        }
        let t_s: f64 = t
            .trim()
            .parse()
            .map_err(|_| bad(&format!("time {t:?} is not a number of seconds")))?;
        Ok(HostKill {
            host: host.to_string(),
            t_s,
        })
    }
}

/// A planned host loss as the run carries it out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlannedLoss {
    /// The host's index (hosts.toml's order).
    pub host: usize,
    /// The step boundary.
    pub step: u64,
    /// The agents on the host then (each has a planned kill there).
    pub agents: Vec<u32>,
}

/// The host of every agent (index i − 1) after host `lost` is gone: its agents over the
/// others (module docs); `alive[h]`: host h is still there. `None`: no host is left.
pub fn reassign(
    t: &Topology,
    host_of: &[usize],
    lost: usize,
    alive: &[bool],
) -> Option<Vec<usize>> {
    let hosts = alive.len();
    if !(0..hosts).any(|h| h != lost && alive[h]) {
        return None;
    }
    let mut next = host_of.to_vec();
    let mut count = vec![0usize; hosts];
    for &h in host_of {
        if h != lost {
            count[h] += 1;
        }
    }
    let n = host_of.len() as u32;
    for i in 1..=n {
        if host_of[i as usize - 1] != lost {
            continue;
        }
        let mut near = vec![0usize; hosts];
        let ins = t.in_neighbours(i).iter().map(|&(j, _)| j);
        for j in ins.chain(t.out_neighbours(i)) {
            if j > 0 && j != i {
                let h = next[j as usize - 1];
                if h != lost {
                    near[h] += 1;
                }
            }
        }
        let best = (0..hosts)
            .filter(|&h| h != lost && alive[h])
            .max_by_key(|&h| (near[h], std::cmp::Reverse(count[h]), std::cmp::Reverse(h)))
            .expect("a host is left");
        next[i as usize - 1] = best;
        count[best] += 1;
    }
    Some(next)
}

/// The planned losses of `kills` (in the order of their boundaries) for agents first placed
/// as `host_of`, and the planned agent kills they add; `names`: the hosts; `steps`, `dt_s`:
/// the run's. A host may be lost once, and one host must be left.
pub fn schedule(
    t: &Topology,
    host_of: &[usize],
    names: &[String],
    kills: &[HostKill],
    steps: u64,
    dt_s: f64,
) -> Result<(Vec<PlannedLoss>, Vec<Kill>), HostKillError> {
    let mut planned: Vec<(u64, usize, &HostKill)> = Vec::new();
    for k in kills {
        let invalid = |why: String| HostKillError::Invalid {
            kill: k.to_string(),
            why,
        };
        let h = names.iter().position(|n| *n == k.host).ok_or_else(|| {
            invalid(format!(
                "there is no host {:?} in the hosts file (hosts: {})",
                k.host,
                names.join(", ")
            ))
        })?;
        if !(k.t_s >= 0.0 && k.t_s.is_finite()) {
            return Err(invalid(format!("t = {} s must be >= 0", k.t_s)));
        }
        let step = Kill {
            agent: 0,
            t_s: k.t_s,
        }
        .step(dt_s);
        if step >= steps {
            return Err(invalid(format!(
                "t = {} s is not before the end of the run ({} s)",
                k.t_s,
                steps as f64 * dt_s
            )));
        }
        if step == 0 {
            return Err(invalid(
                "a host is lost at a boundary after the start (t > 0)".into(),
            ));
        }
        if planned.iter().any(|&(_, g, _)| g == h) {
            return Err(invalid(format!("host {} is already lost once", k.host)));
        }
        planned.push((step, h, k));
    }
    planned.sort_by_key(|&(step, h, _)| (step, h));
    let mut alive = vec![true; names.len()];
    let mut now = host_of.to_vec();
    let mut losses = Vec::new();
    let mut agent_kills = Vec::new();
    for (step, h, k) in planned {
        if losses.iter().any(|l: &PlannedLoss| l.step == step) {
            return Err(HostKillError::Invalid {
                kill: k.to_string(),
                why: format!(
                    "another host is lost at step {step} already; lose one host per boundary"
                ),
            });
        }
        let agents: Vec<u32> = (1..=now.len() as u32)
            .filter(|&i| now[i as usize - 1] == h)
            .collect();
        now = reassign(t, &now, h, &alive).ok_or_else(|| HostKillError::Invalid {
            kill: k.to_string(),
            why: "it is the last host left".into(),
        })?;
        alive[h] = false;
        agent_kills.extend(agents.iter().map(|&agent| Kill { agent, t_s: k.t_s }));
        losses.push(PlannedLoss {
            host: h,
            step,
            agents,
        });
    }
    Ok((losses, agent_kills))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(n: u32) -> Topology {
        Topology::from_arg(&format!("ring:{n}")).unwrap()
    }

    #[test]
    fn a_lost_hosts_agents_go_next_to_their_neighbours() {
        let t = ring(6);
        // Hosts: 0 holds 1, 2; 1 holds 3, 4; 2 holds 5, 6.
        let host_of = [0, 0, 1, 1, 2, 2];
        let next = reassign(&t, &host_of, 1, &[true, false, true]).unwrap();
        assert_eq!(next[0..2], [0, 0]);
        assert_eq!(next[4..6], [2, 2]);
        assert!(next[2..4].iter().all(|&h| h != 1));
        // Every agent of the lost host has a neighbour where it goes.
        for i in [3u32, 4] {
            let h = next[i as usize - 1];
            let ins = t.in_neighbours(i).iter().map(|&(j, _)| j);
            let near = ins
                .chain(t.out_neighbours(i))
                .filter(|&j| j > 0)
                .any(|j| next[j as usize - 1] == h);
            assert!(near, "agent {i} on host {h}: {next:?}");
        }
        assert_eq!(reassign(&t, &host_of, 1, &[false, false, false]), None);
        assert_eq!(reassign(&t, &[0; 6], 0, &[true]), None);
    }

    #[test]
    fn host_kills_are_scheduled_in_order_and_checked() {
        let t = ring(4);
        let names: Vec<String> = ["a", "b", "c"].map(String::from).to_vec();
        let host_of = [0, 1, 1, 2];
        let kills = ["c@2".parse().unwrap(), "b@1".parse().unwrap()];
        let (losses, agent_kills) = schedule(&t, &host_of, &names, &kills, 1000, 0.01).unwrap();
        assert_eq!(losses[0].host, 1);
        assert_eq!(losses[0].step, 100);
        assert_eq!(losses[0].agents, [2, 3]);
        assert_eq!(losses[1].host, 2);
        assert_eq!(losses[1].step, 200);
        // Host c holds agent 4 and whichever of 2, 3 went there at step 100.
        assert!(losses[1].agents.contains(&4));
        assert_eq!(agent_kills.len(), 2 + losses[1].agents.len());
        let err = |k: &str| {
            schedule(&t, &host_of, &names, &[k.parse().unwrap()], 1000, 0.01)
                .unwrap_err()
                .to_string()
        };
        assert!(err("d@1").contains("no host \"d\""), "{}", err("d@1"));
        assert!(err("a@10").contains("not before the end"));
        assert!(err("a@0").contains("after the start"));
        let twice = ["a@1".parse().unwrap(), "a@2".parse().unwrap()];
        let e = schedule(&t, &host_of, &names, &twice, 1000, 0.01).unwrap_err();
        assert!(e.to_string().contains("already lost once"));
        let all = ["a@1", "b@2", "c@3"].map(|k| k.parse().unwrap());
        let e = schedule(&t, &host_of, &names, &all, 1000, 0.01).unwrap_err();
        assert!(e.to_string().contains("last host left"), "{e}");
        assert!("b".parse::<HostKill>().is_err());
        assert!("@1".parse::<HostKill>().is_err());
        assert!("b@x".parse::<HostKill>().is_err());
    }
}
