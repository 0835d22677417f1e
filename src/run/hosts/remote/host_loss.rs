//! The supervisor's side of a host loss (decision B17): a host whose liveliness token
//! vanished, or one ended as planned (`--kill-host`, [`crate::run::hosts::failover::schedule`])
//! once every agent of it has parked at its boundary and been killed there ([`Pending`]). Its
//! agents move to the surviving hosts ([`reassign`]), which are told with one
//! [`Down::Adopt`] (the new placement, the W̄ files of the agents they take over); those still
//! running on it are gone for the coordinator, which restarts them there.

use std::time::Instant;

use super::{RemoteAgents, leader_hosts};
use crate::exit::AgentExit;
use crate::run::coordinator::Gone;
use crate::run::hosts::HostsError;
use crate::run::hosts::failover::{PlannedLoss, reassign};
use crate::wire::host::Down;
use crate::wire::{Record, record_kind};

/// A planned host loss on its way: it happens once every agent of the host has parked at
/// its boundary and been killed there.
pub(super) struct Pending {
    pub(super) loss: PlannedLoss,
    pub(super) parked: Vec<u32>,
    pub(super) killed: Vec<u32>,
}

impl Pending {
    /// `loss`, none of whose agents has parked yet.
    pub(super) fn new(loss: &PlannedLoss) -> Self {
        Self {
            loss: loss.clone(),
            parked: Vec::new(),
            killed: Vec::new(),
        }
    }
}

impl RemoteAgents {
    /// Host `h` is gone (`unplanned`: its token vanished; else a planned loss whose
    /// agents have all parked): its agents move to the other hosts ([`reassign`]), which
    /// are told ([`Down::Adopt`], with the W̄ files of the agents they take over); those
    /// still running on it are gone for the coordinator, which restarts them there.
    pub(super) fn fail_over(&mut self, h: usize, unplanned: bool) -> Result<(), HostsError> {
        let alive: Vec<bool> = self.lost.iter().map(|&l| !l).collect();
        let Some(next) = reassign(&self.topology, &self.host_of, h, &alive) else {
            self.lost[h] = true;
            return Err(HostsError::Lost {
                host: self.names[h].clone(),
            });
        };
        if !unplanned {
            let _ = self.send(h, &Down::End);
        }
        self.lost[h] = true;
        self.stopped[h] = true;
        self.finished[h] = true;
        let moved: Vec<u32> = (1..=next.len() as u32)
            .filter(|&i| self.host_of[i as usize - 1] == h)
            .collect();
        self.send_adopt(h, &next, &moved)?;
        self.host_of = next;
        let now = Instant::now();
        for &i in &moved {
            if std::mem::take(&mut self.alive[i as usize - 1]) {
                self.exits.push(Gone {
                    agent: i,
                    exit: AgentExit::Killed(None),
                    at: now,
                });
            }
            self.records[i as usize - 1].clear();
        }
        self.leader_hosts = leader_hosts(&self.topology, &self.host_of);
        // A planned loss of this host is moot now; one of another host keeps its agents'
        // kills (they park where they are now).
        self.pending.retain(|p| p.loss.host != h);
        if !self.quiet {
            self.say_moved(h, unplanned, &moved);
        }
        for start in std::mem::take(&mut self.deferred) {
            self.send_spawn(&start)
                .map_err(|e| HostsError::Setup(e.to_string()))?;
        }
        Ok(())
    }

    /// Tells every surviving host that host `h` is lost and the agents are where `next`
    /// says now, with the W̄ files of the `moved` agents it takes over.
    fn send_adopt(&self, h: usize, next: &[usize], moved: &[u32]) -> Result<(), HostsError> {
        let host_of: Vec<u32> = next.iter().map(|&g| g as u32).collect();
        for g in 0..self.names.len() {
            if self.lost[g] {
                continue;
            }
            let weights = moved
                .iter()
                .filter(|&&i| next[i as usize - 1] == g)
                .filter_map(|&i| self.knowledge[i as usize - 1].clone().map(|k| (i, k)))
                .collect();
            let d = Down::Adopt {
                lost: h as u32,
                host_of: host_of.clone(),
                weights,
            };
            self.send(g, &d).map_err(|e| HostsError::Failed {
                host: self.names[g].clone(),
                why: format!("the failover from host {}: {e}", self.names[h]),
            })?;
        }
        Ok(())
    }

    /// The notice of host `h`'s loss: where its `moved` agents went.
    fn say_moved(&self, h: usize, unplanned: bool, moved: &[u32]) {
        let to: Vec<String> = moved
            .iter()
            .map(|&i| format!("{i}->{}", self.names[self.host_of[i as usize - 1]]))
            .collect();
        eprintln!(
            "supervisor: host {} {}; its agents move: {}",
            self.names[h],
            if unplanned {
                "is gone (its liveliness token vanished: its daemon ended, or was silent for its --lease-s)"
            } else {
                "is ended as planned"
            },
            to.join(", ")
        );
    }

    /// Agent `id` of host `h` was killed: if it had parked for a planned loss of `h`, that
    /// loss happens once every agent of it has been killed.
    pub(super) fn planned_kill(&mut self, h: usize, id: u32) {
        let Some(k) = self
            .pending
            .iter()
            .position(|p| p.loss.host == h && p.parked.contains(&id))
        else {
            return;
        };
        let p = &mut self.pending[k];
        if !p.killed.contains(&id) {
            p.killed.push(id);
        }
        if p.killed.len() == p.loss.agents.len() {
            let p = self.pending.remove(k);
            if let Err(e) = self.fail_over(p.loss.host, false) {
                self.failure.get_or_insert(e);
            }
        }
    }

    /// Agent `id`'s record `r`: a PARKED one at the step of a planned loss of the agent
    /// parks it for that loss.
    pub(super) fn note_parked(&mut self, id: u32, r: &Record) {
        if r.kind != record_kind::PARKED {
            return;
        }
        for p in &mut self.pending {
            if p.loss.step == r.step && p.loss.agents.contains(&id) && !p.parked.contains(&id) {
                p.parked.push(id);
            }
        }
    }
}
