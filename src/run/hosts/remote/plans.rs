//! The plans the supervisor sends the daemons (decisions B17, B22): one for each host, with
//! the resolved run, the placement of the agents, the W̄ files of its agents, the run's
//! nonce, and what makes it run once, on that daemon only, soon ([`PLAN_LIFETIME`]): the
//! daemon's zenoh id, endpoint and current challenge, and an expiry. Sealed under the key
//! file's plan key; the daemon's answer comes sealed under the run's key.

use std::time::Duration;

use zenoh::Wait;

use super::RemoteAgents;
use crate::config::plan::Plan;
use crate::run::hosts::guard::{Guard, count, seal_plan};
use crate::run::hosts::{HostsError, MultiHost, PLAN_LIFETIME, plan_key, unix_ms};
use crate::wire::host::{Hello, PlanMsg, PlanReply};
use crate::wire::sealed::{Inbox, Key};
use crate::world::topology::partition::Partition;

/// How much longer than `--find-timeout` a daemon may take to answer a plan, for each agent
/// of the run.
const PLAN_TIME_PER_AGENT: Duration = Duration::from_millis(100);

impl RemoteAgents {
    /// Sends every host its plan (sealed with `seal`'s key file, if any: the run's guard
    /// opens the answers) and waits for its answer: a refusal stops the run before any agent
    /// starts.
    pub(super) fn send_plans(
        &mut self,
        plan: &Plan,
        mh: &MultiHost,
        parts: &Partition,
        daemons: &[(String, Hello)],
        seal: Option<(&Key, &Guard)>,
        (resolved, window, nonce): (&str, u64, [u8; 32]),
    ) -> Result<(), HostsError> {
        let n = plan.topology.agents() as usize;
        // Every host gets its plan; a refusal stops the run before any agent starts. A host
        // creates every agent's services before it answers (so that it can take over any
        // agent): four hosts of a 400-agent run on one machine took longer than 10 s.
        let plan_timeout = mh.find_timeout + PLAN_TIME_PER_AGENT * n as u32;
        let expires_unix_ms = unix_ms() + PLAN_LIFETIME.as_millis() as u64;
        for (h, (zid, hello)) in daemons.iter().enumerate() {
            let weights = parts.hosts[h]
                .iter()
                .filter_map(|&i| plan.restart_knowledge(i).map(|k| (i, k.to_bytes())))
                .collect();
            let msg = PlanMsg {
                run_id: mh.run_id.clone(),
                host: self.names[h].clone(),
                resolved: resolved.to_string(),
                window,
                trivial: mh.trivial_agents,
                hosts: self.names.clone(),
                host_of: self.host_of.iter().map(|&h| h as u32).collect(),
                weights,
                nonce,
                challenge: hello.challenge,
                daemon: zid.clone(),
                listen: hello.listen.clone(),
                expires_unix_ms,
                encrypt: mh.encrypt,
            };
            let key_expr = plan_key(zid);
            let bytes = seal_plan(seal.map(|(k, _)| k), zid, &msg);
            // The daemon answers under the run's key; with a key file an answer that does
            // not open is counted and passed over (a refusal of a plan that did not open
            // comes as it is: it is the last resort's reason).
            let inbox = seal.and_then(|(_, g)| g.inbox(&key_expr, vec![h as u32 + 1]));
            let asked = ask(
                &self.session,
                &key_expr,
                bytes,
                plan_timeout,
                inbox.as_deref(),
            );
            if let Some(i) = &inbox {
                count(&mut self.tally, i);
            }
            let reply = asked.map_err(|why| HostsError::Refused {
                host: self.names[h].clone(),
                why,
            })?;
            match PlanReply::from_bytes(&reply) {
                Ok(PlanReply::Accepted) => {}
                Ok(PlanReply::Refused(why)) => {
                    return Err(HostsError::Refused {
                        host: self.names[h].clone(),
                        why,
                    });
                }
                Err(source) => {
                    return Err(HostsError::Decode {
                        from: format!("host {}", self.names[h]),
                        source,
                    });
                }
            }
        }
        Ok(())
    }
}

/// Asks `key` with `payload`; the first reply's bytes (through `inbox`, if any: the first
/// reply it opens), or why there is none.
fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Vec<u8>,
    timeout: Duration,
    inbox: Option<&Inbox>,
) -> Result<Vec<u8>, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(timeout)
        .wait()
        .map_err(|e| format!("zenoh: {e}"))?;
    let mut plain = None;
    while let Ok(r) = replies.recv() {
        let bytes = match r.result() {
            Ok(s) => s.payload().to_bytes().into_owned(),
            Err(e) => {
                plain.get_or_insert(format!(
                    "it answered with an error: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                ));
                continue;
            }
        };
        let Some(inbox) = inbox else {
            return Ok(bytes);
        };
        if let Some(body) = inbox.take(&bytes) {
            return Ok(body);
        }
        if let Ok(PlanReply::Refused(why)) = PlanReply::from_bytes(&bytes) {
            plain.get_or_insert(why);
        }
    }
    Err(plain.unwrap_or_else(|| format!("no answer within {:.0} s", timeout.as_secs_f64())))
}
