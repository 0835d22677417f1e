//! The coordinator's agents on the host daemons (decision B17): [`RemoteAgents`] as the
//! [`Agents`] of the one coordinator, each call a message down to the host of the agent
//! (or to every host), each answer taken from what the hosts sent up; what was refused,
//! the supervisor's own refusals and each host's (decision B22); and the end of a run on
//! every host.

use std::path::Path;
use std::time::{Duration, Instant};

use zenoh::Wait;

use super::{PUMP_SLICE, RemoteAgents, hosts_err};
use crate::model::rbf::LatticeSpec;
use crate::model::weights::{Knowledge, file_name};
use crate::output::metrics::{RejectedCount, RejectedMessages};
use crate::run::coordinator::{AgentStart, Agents, Gone};
use crate::run::error::BackendError;
use crate::run::hosts::HostsError;
use crate::run::hosts::guard::{Tally, count};
use crate::wire::host::Down;
use crate::wire::{Control, EstimateMsg, FateMsg, Record};

/// How much longer than the grace a host has to report that it stopped its agents.
const STOP_MARGIN: Duration = Duration::from_secs(3);
/// How long the hosts have to answer a marker ([`Agents::flush`]).
const MARKER_TIMEOUT: Duration = Duration::from_secs(30);
/// How long the supervisor waits, at the end of a run, for every host to have removed
/// everything of it.
const END_WAIT: Duration = Duration::from_secs(10);

impl Agents for RemoteAgents {
    fn spawn(&mut self, start: &AgentStart) -> Result<(), BackendError> {
        let id = start.id;
        if self.pending.iter().any(|p| p.parked.contains(&id)) {
            // Its host is being lost as planned: it starts where it goes.
            self.deferred.push(*start);
            return Ok(());
        }
        self.send_spawn(start)
    }

    fn kill(&mut self, id: u32) {
        let h = self.host_of[id as usize - 1];
        self.alive[id as usize - 1] = false;
        let _ = self.send(h, &Down::Kill(id));
        self.planned_kill(h, id);
    }

    fn exited(&mut self) -> Vec<Gone> {
        let _ = self.pump(Duration::ZERO).map_err(|e| {
            self.failure.get_or_insert(match e {
                BackendError::Hosts(h) => *h,
                other => HostsError::Setup(other.to_string()),
            })
        });
        std::mem::take(&mut self.exits)
    }

    fn any_alive(&self) -> bool {
        self.alive.iter().any(|&a| a)
    }

    fn sweep(&mut self) {
        for h in 0..self.unswept.len() {
            if std::mem::take(&mut self.unswept[h]) {
                let _ = self.send(h, &Down::Sweep);
            }
        }
    }

    fn peak_rss_kib(&self, id: u32) -> Option<u64> {
        self.rss[id as usize - 1]
    }

    fn stop_all(&mut self, grace: Duration) {
        let grace_ms = grace.as_millis() as u64;
        for h in 0..self.downs.len() {
            self.stopped[h] = self.lost[h];
            if !self.lost[h] {
                let _ = self.send(h, &Down::StopAll { grace_ms });
            }
        }
        let until = Instant::now() + grace + STOP_MARGIN;
        while !self.stopped.iter().all(|&s| s) && Instant::now() < until {
            let _ = self.pump(PUMP_SLICE);
        }
        self.alive.iter_mut().for_each(|a| *a = false);
    }

    fn control(&mut self, c: Control) -> Result<(), BackendError> {
        // (A control state wakes every agent: the fates it may wait for go first.)
        for id in 1..=self.fates.len() as u32 {
            self.send_fates(id)?;
        }
        for h in 0..self.downs.len() {
            if !self.lost[h] {
                self.send(h, &Down::Control(c))?;
            }
        }
        Ok(())
    }

    fn leader(&mut self, m: EstimateMsg) -> Result<(), BackendError> {
        for k in 0..self.leader_hosts.len() {
            self.send(self.leader_hosts[k], &Down::Leader(m))?;
        }
        Ok(())
    }

    fn replay(&mut self, to: u32, m: EstimateMsg) -> Result<(), BackendError> {
        self.send(self.host_of[to as usize - 1], &Down::Replay { to, m })
    }

    fn medium(&mut self, to: u32, f: FateMsg) -> Result<(), BackendError> {
        // Held until the agent is woken: a round goes down as one message; a notice asked
        // for goes at once (with what is held).
        self.fates[to as usize - 1].push(f);
        if f.kind == crate::wire::fate_kind::NOTICE {
            self.send_fates(to)?;
        }
        Ok(())
    }

    fn wake(&mut self, id: u32) -> Result<(), BackendError> {
        if self.send_fates(id)? {
            return Ok(());
        }
        self.send(self.host_of[id as usize - 1], &Down::Wake(id))
    }

    fn record(&mut self, id: u32) -> Result<Option<Record>, BackendError> {
        if self.records[id as usize - 1].is_empty() {
            self.pump(Duration::ZERO)?;
        }
        let r = self.records[id as usize - 1].pop_front();
        if let Some(r) = &r {
            self.note_parked(id, r);
        }
        Ok(r)
    }

    fn final_state(&mut self, id: u32) -> Result<Option<Vec<f64>>, BackendError> {
        Ok(self.finals[id as usize - 1].take())
    }

    fn learned(&mut self, id: u32, lattice: &LatticeSpec) -> Result<Knowledge, BackendError> {
        let what = Path::new("<W-bar sent by agent's host>").join(file_name(id));
        let bytes = self.learned[id as usize - 1].take().ok_or_else(|| {
            hosts_err(HostsError::Failed {
                host: self.names[self.host_of[id as usize - 1]].clone(),
                why: format!("agent {id} finished without its learned W-bar"),
            })
        })?;
        Ok(Knowledge::decode_for(&bytes, &what, id, lattice)?)
    }

    fn wait(&mut self, slice: Duration) -> Result<(), BackendError> {
        self.pump(slice)
    }

    fn rejected_messages(&mut self) -> Option<RejectedMessages> {
        // An open run (no key file) has no inboxes and refuses nothing.
        if self.inboxes.is_empty() {
            return None;
        }
        let _ = self.pump(Duration::ZERO);
        let by_key: Vec<RejectedCount> = self
            .rejected()
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .map(|((key, why), count)| RejectedCount { key, why, count })
            .collect();
        Some(RejectedMessages {
            total: by_key.iter().map(|c| c.count).sum(),
            by_key,
        })
    }

    fn flush(&mut self, agents: &[u32]) -> Result<(), BackendError> {
        let mut hosts: Vec<usize> = agents
            .iter()
            .map(|&i| self.host_of[i as usize - 1])
            .filter(|&h| !self.lost[h])
            .collect();
        hosts.sort_unstable();
        hosts.dedup();
        if hosts.is_empty() {
            return Ok(());
        }
        self.seq += 1;
        let seq = self.seq;
        for &h in &hosts {
            self.send(h, &Down::Marker(seq))?;
        }
        let until = Instant::now() + MARKER_TIMEOUT;
        while !hosts
            .iter()
            .all(|&h| self.markers[h] >= seq || self.lost[h])
        {
            if Instant::now() >= until {
                return Err(hosts_err(HostsError::Failed {
                    host: self.names[hosts[0]].clone(),
                    why: format!(
                        "no answer to a marker within {} s",
                        MARKER_TIMEOUT.as_secs()
                    ),
                }));
            }
            self.pump(PUMP_SLICE)?;
        }
        Ok(())
    }
}

impl RemoteAgents {
    /// Sends agent `id`'s held fates to its host (which then wakes it); whether there were
    /// any.
    fn send_fates(&mut self, id: u32) -> Result<bool, BackendError> {
        let fates = std::mem::take(&mut self.fates[id as usize - 1]);
        if fates.is_empty() {
            return Ok(false);
        }
        let h = self.host_of[id as usize - 1];
        self.send(h, &Down::Medium { to: id, fates })?;
        Ok(true)
    }

    /// Starts `start` on its agent's host.
    pub(super) fn send_spawn(&mut self, start: &AgentStart) -> Result<(), BackendError> {
        let h = self.host_of[start.id as usize - 1];
        self.alive[start.id as usize - 1] = true;
        self.unswept[h] = true;
        self.send(
            h,
            &Down::Spawn {
                id: start.id,
                incarnation: start.incarnation,
                rejoin: start.rejoin,
            },
        )
    }

    /// Tells every host the run is over (once), and waits (a while) until each has removed
    /// everything of it.
    fn end(&mut self) {
        if std::mem::replace(&mut self.ended, true) {
            return;
        }
        for h in 0..self.downs.len() {
            if !self.lost[h] {
                let _ = self.send(h, &Down::End);
            }
        }
        let until = Instant::now() + END_WAIT;
        while (0..self.downs.len()).any(|h| !self.lost[h] && !self.finished[h])
            && Instant::now() < until
        {
            let _ = self.pump(PUMP_SLICE);
        }
        self._alive.take();
        self._watch.take();
    }

    /// Everything refused in the run so far: by the supervisor (the hosts' messages,
    /// greetings, plan answers, faked token ends) and by every host (as each last reported).
    fn rejected(&self) -> Tally {
        let mut t = self.tally.clone();
        for i in &self.inboxes {
            count(&mut t, i);
        }
        for list in &self.host_tallies {
            for (key, why, n) in list {
                *t.entry((key.clone(), why.clone())).or_insert(0) += n;
            }
        }
        t
    }
}

impl Drop for RemoteAgents {
    fn drop(&mut self) {
        self.end();
        let _ = self.session.close().wait();
    }
}
