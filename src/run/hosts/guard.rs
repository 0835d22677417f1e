//! The guard of a multi-host run (decision B22): what seals every message a member sends,
//! what opens every message it receives, and zenoh's own gate in front of both.
//!
//! - **Messages.** With a key file each run has its own key ([`crate::wire::sealed::Key::run_key`],
//!   salted with the plan's fresh nonce). Every message on the run's keys is sealed by an
//!   [`Outlet`] (one stream per sending thread) and opened by an [`Inbox`] on the receiving
//!   side, which drops what is forged, altered, replayed, reordered or from a sender that may
//!   not send on that key, and counts it ([`Tally`]): nothing an outsider sends is fatal.
//!   Without a key file messages travel as they are (a run exposed to anyone who reaches an
//!   endpoint: the README says so).
//! - **The gate.** With a key file (and unless `--no-link-auth`) every member's zenoh
//!   session authenticates its links with zenoh's user-password extension, the password
//!   derived from the key ([`crate::wire::sealed::Key::zenoh_password`]): a session without it
//!   cannot open a link to a daemon at all, so it can neither subscribe nor publish there.
//! - **Liveliness.** zenoh's tokens carry no payload to seal. A token's end (a host or the
//!   supervisor gone) is acted on only once a query finds no such token left ([`still_alive`]):
//!   an outsider that declares and drops a token of the same name cannot fake a death. (One
//!   that keeps a fake token of a dead host delays its failover until the step timeout: the
//!   gate is what stops that.)

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use zenoh::Wait;

use super::HostsError;
use crate::wire::host::PlanMsg;
use crate::wire::sealed::{self, Inbox, Key, Origin, Sealer, Subkey, random};

/// Counts of refused messages (and faked token ends), by key expression and reason.
pub type Tally = BTreeMap<(String, String), u64>;

/// The reason counted for a token's end while a token of that name stands.
pub const FAKED_END: &str = "faked_token_end";

/// How a run's messages travel.
#[derive(Debug, Clone)]
pub enum Guard {
    /// As they are (no key file).
    Open,
    /// Sealed under the run's key.
    Sealed {
        /// The run's key.
        key: Subkey,
        /// Whether bodies are encrypted.
        encrypt: bool,
    },
}

impl Guard {
    /// The guard of run `run_id` with `nonce`, under `key` (none: [`Guard::Open`]).
    pub fn new(key: Option<&Key>, nonce: &[u8; 32], run_id: &str, encrypt: bool) -> Self {
        match key {
            None => Guard::Open,
            Some(k) => Guard::Sealed {
                key: k.run_key(nonce, run_id),
                encrypt,
            },
        }
    }

    /// A stream of `sender` (0: the supervisor; host h: h + 1).
    pub fn sealer(&self, sender: u32, stream: u32) -> Option<Arc<Sealer>> {
        match self {
            Guard::Open => None,
            Guard::Sealed { key, encrypt } => {
                Some(Arc::new(Sealer::new(key.clone(), sender, stream, *encrypt)))
            }
        }
    }

    /// The inbox of `key_expr`, for `senders` only.
    pub fn inbox(&self, key_expr: &str, senders: Vec<u32>) -> Option<Arc<Inbox>> {
        match self {
            Guard::Open => None,
            Guard::Sealed { key, encrypt } => Some(Arc::new(Inbox::new(
                key.clone(),
                key_expr,
                *encrypt,
                Some(senders),
            ))),
        }
    }
}

/// The body of a message that arrived through `inbox` (none: the run is open, the bytes are
/// the body, not copied), or `None` if the inbox refused it (it counted it).
pub fn receive<'a>(inbox: Option<&Inbox>, bytes: &'a [u8]) -> Option<Cow<'a, [u8]>> {
    match inbox {
        None => Some(Cow::Borrowed(bytes)),
        Some(i) => i.take(bytes).map(Cow::Owned),
    }
}

/// A publisher on one of the run's keys with the stream that seals what it sends.
#[derive(Clone)]
pub struct Outlet {
    publisher: Arc<zenoh::pubsub::Publisher<'static>>,
    key_expr: String,
    sealer: Option<Arc<Sealer>>,
}

impl Outlet {
    /// What `publisher` (on `key_expr`) sends, sealed by `sealer` if any.
    pub fn new(
        publisher: Arc<zenoh::pubsub::Publisher<'static>>,
        key_expr: String,
        sealer: Option<Arc<Sealer>>,
    ) -> Self {
        Self {
            publisher,
            key_expr,
            sealer,
        }
    }

    /// The same publisher with another stream (a relay thread's).
    pub fn with_sealer(&self, sealer: Option<Arc<Sealer>>) -> Self {
        Self::new(self.publisher.clone(), self.key_expr.clone(), sealer)
    }

    /// Sends `body`.
    pub fn put(&self, body: Vec<u8>) -> zenoh::Result<()> {
        let bytes = match &self.sealer {
            None => body,
            Some(s) => s.seal(&self.key_expr, &body),
        };
        self.publisher.put(bytes).wait()
    }

    /// Whether a subscriber matches.
    pub fn matching(&self) -> bool {
        self.publisher
            .matching_status()
            .wait()
            .is_ok_and(|m| m.matching())
    }
}

/// A plan's bytes for the daemon with zenoh id `zid`: sealed under `key`'s plan key for the
/// daemon's plan key expression (encrypted if the plan says so), or as they are without a
/// key.
pub fn seal_plan(key: Option<&Key>, zid: &str, plan: &PlanMsg) -> Vec<u8> {
    let Some(k) = key else {
        return plan.to_bytes();
    };
    let origin = Origin {
        sender: 0,
        stream: u32::from_le_bytes(random()),
        seq: u64::from_le_bytes(random()),
    };
    sealed::seal(
        &k.plan_key(),
        &super::plan_key(zid),
        origin,
        plan.encrypt,
        &plan.to_bytes(),
    )
}

/// Adds `inbox`'s refusals to `tally`.
pub fn count(tally: &mut Tally, inbox: &Inbox) {
    for ((key, why), n) in inbox.rejected() {
        *tally.entry((key, why.as_str().to_string())).or_insert(0) += n;
    }
}

/// How long [`still_alive`] is given to find a token whose end was seen: a token's end is
/// acted on only if no such token answers within it.
pub const STILL_ALIVE_TIMEOUT: Duration = Duration::from_millis(500);

/// Whether a liveliness token `key_expr` is still declared (asked within `timeout`).
pub fn still_alive(session: &zenoh::Session, key_expr: &str, timeout: Duration) -> bool {
    session
        .liveliness()
        .get(key_expr)
        .timeout(timeout)
        .wait()
        .is_ok_and(|replies| replies.recv().is_ok_and(|r| r.result().is_ok()))
}

/// zenoh's gate on `config`: the user-password authentication of every link with the key's
/// password; `dictionary_dir` (a daemon's: it accepts links) gets the private file of the
/// users it accepts.
pub fn gate(
    config: &mut zenoh::Config,
    key: &Key,
    dictionary_dir: Option<&Path>,
) -> Result<(), HostsError> {
    let password = key.zenoh_password();
    let mut set = |k: &str, v: String| {
        config.insert_json5(k, &v).map_err(|e| HostsError::Zenoh {
            what: format!("configure {k}"),
            detail: e.to_string(),
        })
    };
    set("transport/auth/usrpwd/user", "\"shoal\"".into())?;
    set("transport/auth/usrpwd/password", format!("\"{password}\""))?;
    if let Some(dir) = dictionary_dir {
        let file = dir.join(".zenoh-users");
        write_private(&file, format!("shoal:{password}\n").as_bytes())
            .map_err(|e| HostsError::Setup(format!("{}: {e}", file.display())))?;
        let name = serde_json::to_string(&file.display().to_string()).expect("a string");
        set("transport/auth/usrpwd/dictionary_file", name)?;
    }
    Ok(())
}

/// Writes `bytes` to a file only its owner can read.
fn write_private(file: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    let _ = std::fs::remove_file(file);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(file)?;
    f.write_all(bytes)
}
