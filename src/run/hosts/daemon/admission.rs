//! What a daemon lets in (decision B22): a plan sealed under its key (its plan key, for its
//! plan key expression), made for this daemon (its zenoh id and `--listen`), carrying its
//! current challenge, which it then replaces, so that a captured plan runs once at most,
//! and not expired. The challenge comes with the daemon's greeting, sealed under the same
//! key and answering the supervisor's query nonce ([`declare_greeting`]).

use std::sync::Arc;

use zenoh::Wait;
use zenoh::query::Queryable;

use super::DaemonOptions;
use crate::run::hosts::guard::Guard;
use crate::run::hosts::{
    HostsError, PLAN_LIFETIME, hello_key, plan_key, unix_ms, valid_name, zerr,
};
use crate::wire::host::{Hello, PlanMsg};
use crate::wire::sealed::{self, Key, Origin, random};

/// What a daemon lets in: a plan sealed under its key for its plan key expression, made for
/// it, with its current challenge, which it then replaces (so that a plan is run once).
pub struct Admission {
    zid: String,
    /// Its plan key expression (what a plan and the answer to it are sealed for).
    pub(super) key_expr: String,
    challenge: std::sync::Mutex<[u8; 16]>,
}

impl Admission {
    /// The admission of the daemon with zenoh id `zid`, with a fresh challenge.
    pub fn new(zid: &str) -> Self {
        Self {
            zid: zid.to_string(),
            key_expr: plan_key(zid),
            challenge: std::sync::Mutex::new(random()),
        }
    }

    /// The challenge a plan must carry now.
    pub fn challenge(&self) -> [u8; 16] {
        *self.challenge.lock().expect("the challenge")
    }

    /// The plan in `bytes` if this daemon (`o`, busy with run `busy`) may run it, or why
    /// not; and the stream that seals the answer, if the plan opened under the daemon's key.
    pub fn admit(
        &self,
        o: &DaemonOptions,
        bytes: &[u8],
        busy: Option<&str>,
    ) -> (Result<PlanMsg, String>, Option<Arc<sealed::Sealer>>) {
        let plan = match open_plan(o, &self.zid, bytes) {
            Ok(plan) => plan,
            Err(why) => return (Err(why), None),
        };
        let challenge = std::mem::replace(
            &mut *self.challenge.lock().expect("the challenge"),
            random(),
        );
        let me = plan.hosts.iter().position(|h| *h == plan.host).unwrap_or(0);
        let sealer = Guard::new(o.key.as_ref(), &plan.nonce, &plan.run_id, plan.encrypt)
            .sealer(me as u32 + 1, u32::MAX);
        (accept(o, &self.zid, &challenge, plan, busy), sealer)
    }
}

/// Declares the daemon's greeting on `session` (for `admission`'s daemon, listening on
/// `listen`, under `key` if any): its `--listen`, version, whether it has a key, its current
/// challenge and the query it answers.
pub(super) fn declare_greeting(
    session: &zenoh::Session,
    admission: Arc<Admission>,
    listen: &str,
    key: Option<&Key>,
) -> Result<Queryable<()>, HostsError> {
    let hk = hello_key(&admission.zid);
    let (listen, key) = (listen.to_string(), key.cloned());
    session
        .declare_queryable(hk.clone())
        .callback(move |q| {
            let query = q
                .payload()
                .and_then(|p| <[u8; 16]>::try_from(&p.to_bytes()[..]).ok())
                .unwrap_or_default();
            let hello = Hello {
                listen: listen.clone(),
                version: env!("CARGO_PKG_VERSION").into(),
                keyed: key.is_some(),
                challenge: admission.challenge(),
                query,
            };
            let _ = q
                .reply(hk.as_str(), greeting(key.as_ref(), &hk, &hello))
                .wait();
        })
        .wait()
        .map_err(zerr("declare the greeting"))
}

/// The greeting's bytes: sealed under `key`'s plan key for `key_expr` if there is one.
fn greeting(key: Option<&Key>, key_expr: &str, hello: &Hello) -> Vec<u8> {
    match key {
        None => hello.to_bytes(),
        Some(k) => {
            let origin = Origin {
                sender: u32::MAX,
                stream: u32::from_le_bytes(random()),
                seq: u64::from_le_bytes(random()),
            };
            sealed::seal(&k.plan_key(), key_expr, origin, false, &hello.to_bytes())
        }
    }
}

/// The plan in `bytes`: opened under this daemon's key (its plan key, for this daemon's
/// plan key expression), or read as it is without one.
fn open_plan(o: &DaemonOptions, zid: &str, bytes: &[u8]) -> Result<PlanMsg, String> {
    let body = match &o.key {
        Some(k) => sealed::open(&k.plan_key(), &plan_key(zid), bytes)
            .map_err(|why| {
                format!(
                    "the plan is not sealed with this host's key (its --key-file; {why}); give the supervisor --key-file with the same key"
                )
            })?
            .body,
        None if sealed::body_unverified(bytes).is_some() || bytes.starts_with(&sealed::MAGIC) => {
            return Err(
                "the plan is sealed under a key file and this host has none (start it with --key-file)"
                    .into(),
            );
        }
        None => bytes.to_vec(),
    };
    PlanMsg::from_bytes(&body).map_err(|e| e.to_string())
}

/// `plan` if this daemon may run it now: made for this daemon (its zenoh id and `--listen`)
/// with its current challenge (so never run before: a replayed plan is refused), not
/// expired (with a key), the daemon not busy, and names fit for zenoh keys.
fn accept(
    o: &DaemonOptions,
    zid: &str,
    challenge: &[u8; 16],
    plan: PlanMsg,
    busy: Option<&str>,
) -> Result<PlanMsg, String> {
    if plan.daemon != zid || plan.listen != o.listen {
        return Err(format!(
            "the plan is for the daemon {} at {}, this is {zid} at {} (a plan replayed to another daemon?)",
            plan.daemon, plan.listen, o.listen
        ));
    }
    if plan.challenge != *challenge {
        return Err(
            "the plan does not carry this daemon's current challenge: it was run already (a replayed plan) or it is stale (another run started since the supervisor's greeting); start the run again"
                .into(),
        );
    }
    if o.key.is_some() {
        let now = unix_ms();
        let lifetime = PLAN_LIFETIME.as_millis() as u64;
        if now > plan.expires_unix_ms {
            return Err(format!(
                "the plan expired {:.1} s ago (a plan is valid for {} s; is this host's clock behind the supervisor's?)",
                (now - plan.expires_unix_ms) as f64 / 1e3,
                lifetime / 1000
            ));
        }
        if plan.expires_unix_ms - now > 2 * lifetime {
            return Err(format!(
                "the plan expires in {:.0} s, more than a plan's {} s (is the supervisor's clock ahead of this host's?)",
                (plan.expires_unix_ms - now) as f64 / 1e3,
                lifetime / 1000
            ));
        }
    }
    if let Some(run) = busy {
        return Err(format!("this host is busy with run {run}"));
    }
    if !valid_name(&plan.run_id) || !valid_name(&plan.host) {
        return Err(format!(
            "run id {:?} or host name {:?} cannot name zenoh keys",
            plan.run_id, plan.host
        ));
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::hosts::guard::seal_plan;
    use std::path::PathBuf;
    use std::time::Duration;

    fn options(key: Option<Key>) -> DaemonOptions {
        DaemonOptions {
            listen: "tcp/127.0.0.1:7501".into(),
            key,
            link_auth: true,
            iox_prefix: None,
            iox_root: None,
            agent_bin: PathBuf::from("agent"),
            zenoh_config: None,
            lease: Duration::from_secs(1),
            work_dir: PathBuf::from("/nonexistent"),
        }
    }

    fn plan(a: &Admission, expires_unix_ms: u64) -> PlanMsg {
        PlanMsg {
            run_id: "r".into(),
            host: "a".into(),
            resolved: String::new(),
            window: 2,
            trivial: false,
            hosts: vec!["a".into()],
            host_of: vec![0],
            weights: vec![],
            nonce: random(),
            challenge: a.challenge(),
            daemon: a.zid.clone(),
            listen: "tcp/127.0.0.1:7501".into(),
            expires_unix_ms,
            encrypt: false,
        }
    }

    fn now() -> u64 {
        crate::run::hosts::unix_ms()
    }

    #[test]
    fn a_plan_is_admitted_once_for_its_daemon_only_and_before_it_expires() {
        let key = Key::from_bytes(b"0123456789abcdef0123");
        let o = options(Some(key.clone()));
        let a = Admission::new("d1");
        let bytes = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        let (first, sealer) = a.admit(&o, &bytes, None);
        assert!(first.is_ok(), "{first:?}");
        assert!(sealer.is_some(), "the answer is sealed under the run's key");
        // The same bytes again (a captured plan replayed): refused, naming why.
        let (again, _) = a.admit(&o, &bytes, None);
        let why = again.unwrap_err();
        assert!(why.contains("a replayed plan"), "{why}");
        // A plan for this daemon replayed to another: refused (its challenge and zid
        // differ; the key expression is in the tag).
        let b = Admission::new("d2");
        let (other, sealer) = b.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000)),
            None,
        );
        assert!(
            other
                .unwrap_err()
                .contains("not sealed with this host's key")
        );
        assert!(
            sealer.is_none(),
            "a plan that did not open gets a plain answer"
        );
        let mut p = plan(&b, now() + 60_000);
        p.daemon = "d1".into();
        let (other, _) = b.admit(&o, &seal_plan(Some(&key), "d2", &p), None);
        let why = other.unwrap_err();
        assert!(why.contains("replayed to another daemon"), "{why}");
        // Expired, or valid for too long (clocks apart).
        let (old, _) = a.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() - 1_000)),
            None,
        );
        let why = old.unwrap_err();
        assert!(why.contains("expired"), "{why}");
        let (far, _) = a.admit(
            &o,
            &seal_plan(Some(&key), "d1", &plan(&a, now() + 3_600_000)),
            None,
        );
        let why = far.unwrap_err();
        assert!(why.contains("clock ahead"), "{why}");
        // Sealed under another key, altered, or not sealed at all.
        let other_key = Key::from_bytes(b"0123456789abcdef0124");
        let (forged, _) = a.admit(
            &o,
            &seal_plan(Some(&other_key), "d1", &plan(&a, now() + 60_000)),
            None,
        );
        assert!(
            forged
                .unwrap_err()
                .contains("not sealed with this host's key")
        );
        let mut flipped = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        flipped[30] ^= 1;
        assert!(a.admit(&o, &flipped, None).0.is_err());
        let (plain, _) = a.admit(&o, &plan(&a, now() + 60_000).to_bytes(), None);
        assert!(plain.unwrap_err().contains("not sealed"));
        // A daemon with no key says that it has none.
        let (keyless, _) = Admission::new("d1").admit(&options(None), &bytes, None);
        assert!(keyless.unwrap_err().contains("this host has none"));
        // Busy.
        let bytes = seal_plan(Some(&key), "d1", &plan(&a, now() + 60_000));
        let (busy, _) = a.admit(&o, &bytes, Some("earlier"));
        assert!(busy.unwrap_err().contains("busy with run earlier"));
    }
}
