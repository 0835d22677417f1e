//! How the supervisor finds the hosts' daemons (decisions B17, B22): its zenoh session,
//! connected to every endpoint of hosts.toml ([`connect`]), asks every daemon for its
//! greeting ([`crate::wire::host::Hello`]: its `--listen`, version and current challenge,
//! sealed under the key file's plan key and answering a fresh query nonce) until each host's
//! endpoint has answered ([`find_daemons`]), or says why one did not.

use std::time::{Duration, Instant};

use zenoh::Wait;

use crate::run::hosts::guard::Tally;
use crate::run::hosts::{HostEntry, HostsError, MultiHost, hello_key, zenoh_config, zerr};
use crate::wire::host::Hello;
use crate::wire::sealed::{self, Key, random};

/// The label under which greetings that do not open are counted.
const HELLO_KEYS: &str = "shoal/daemon/*/hello";
/// How long one round of asking for the greetings waits for them.
const HELLO_TIMEOUT: Duration = Duration::from_millis(500);
/// The pause between two rounds of asking for the greetings.
const FIND_RETRY: Duration = Duration::from_millis(100);

/// The supervisor's zenoh session, connected to every host's endpoint (through the key's
/// gate unless `--no-link-auth`).
pub(super) fn connect(mh: &MultiHost, key: Option<&Key>) -> Result<zenoh::Session, HostsError> {
    let endpoints: Vec<String> = mh.hosts.hosts.iter().map(|h| h.endpoint.clone()).collect();
    let lease = mh.hosts.lease();
    let gate = key.filter(|_| mh.link_auth).map(|k| (k, None));
    let cfg = zenoh_config(mh.zenoh_config.as_deref(), &[], &endpoints, lease, gate)?;
    zenoh::open(cfg).wait().map_err(zerr("open a session"))
}

/// Each host's daemon, its zenoh id and greeting: the daemon whose `--listen` is the host's
/// endpoint (with `key`, one whose greeting is sealed under it; the others are counted in
/// `tally`).
pub(super) fn find_daemons(
    session: &zenoh::Session,
    mh: &MultiHost,
    key: Option<&Key>,
    tally: &mut Tally,
) -> Result<Vec<(String, Hello)>, HostsError> {
    let hosts = &mh.hosts.hosts;
    let mut found = Found::default();
    let deadline = Instant::now() + mh.find_timeout;
    loop {
        found.ask(session, key, tally)?;
        let chosen: Vec<Option<&(String, Hello)>> = hosts
            .iter()
            .map(|e| found.daemons.iter().find(|(_, h)| h.listen == e.endpoint))
            .collect();
        if chosen.iter().all(Option::is_some) {
            found.check(hosts, key)?;
            return Ok(chosen
                .into_iter()
                .map(|c| c.expect("all found").clone())
                .collect());
        }
        if Instant::now() >= deadline {
            let k = chosen
                .iter()
                .position(Option::is_none)
                .expect("one is missing");
            return Err(found.missing(&hosts[k], key, mh));
        }
        std::thread::sleep(FIND_RETRY);
    }
}

/// What the search for the daemons has found so far.
#[derive(Default)]
struct Found {
    /// The daemons whose greeting opened: zenoh id and greeting (the latest challenge).
    daemons: Vec<(String, Hello)>,
    /// The endpoints of daemons whose greeting did not open under the key.
    others: Vec<String>,
}

impl Found {
    /// One round: asks every daemon for its greeting with a fresh query nonce and takes the
    /// answers (with `key`, a greeting that does not open is counted in `tally`).
    fn ask(
        &mut self,
        session: &zenoh::Session,
        key: Option<&Key>,
        tally: &mut Tally,
    ) -> Result<(), HostsError> {
        let query: [u8; 16] = random();
        let replies = session
            .get(hello_key("*"))
            .payload(query.to_vec())
            .timeout(HELLO_TIMEOUT)
            .wait()
            .map_err(zerr("ask for the daemons"))?;
        while let Ok(r) = replies.recv() {
            let Ok(s) = r.result() else { continue };
            let key_expr = s.key_expr().as_str().to_string();
            let zid = key_expr
                .trim_start_matches("shoal/daemon/")
                .trim_end_matches("/hello")
                .to_string();
            match greeting(&s.payload().to_bytes(), &key_expr, key, &query) {
                Some(h) => {
                    if let Some(f) = self.daemons.iter_mut().find(|(z, _)| *z == zid) {
                        // The latest challenge.
                        f.1 = h;
                    } else {
                        self.daemons.push((zid, h));
                    }
                }
                None if key.is_some() => {
                    *tally
                        .entry((HELLO_KEYS.into(), "forged".into()))
                        .or_insert(0) += 1;
                    // A daemon with another key says where it listens all the same.
                    if let Some(h) = greeting(&s.payload().to_bytes(), &key_expr, None, &query)
                        && !self.others.contains(&h.listen)
                    {
                        self.others.push(h.listen);
                    }
                }
                None => {}
            }
        }
        Ok(())
    }

    /// Whether the daemons found can run the plans of this supervisor (with `key`, or
    /// none): the same shoal, and no keyed daemon for a supervisor without a key.
    fn check(&self, hosts: &[HostEntry], key: Option<&Key>) -> Result<(), HostsError> {
        if let Some((_, h)) = self
            .daemons
            .iter()
            .find(|(_, h)| h.version != env!("CARGO_PKG_VERSION"))
        {
            return Err(HostsError::Setup(format!(
                "the daemon at {} is shoal {}, this supervisor {} (run the same shoal on every host)",
                h.listen,
                h.version,
                env!("CARGO_PKG_VERSION")
            )));
        }
        if key.is_none()
            && let Some((_, h)) = self.daemons.iter().find(|(_, h)| h.keyed)
        {
            return Err(HostsError::Refused {
                host: hosts
                    .iter()
                    .find(|e| e.endpoint == h.listen)
                    .map_or(h.listen.clone(), |e| e.name.clone()),
                why: "it runs only plans sealed with its --key-file, and this supervisor has no --key-file".into(),
            });
        }
        Ok(())
    }

    /// Why no daemon of host `e` was found, with what may help.
    fn missing(&self, e: &HostEntry, key: Option<&Key>, mh: &MultiHost) -> HostsError {
        if self.others.contains(&e.endpoint) {
            return HostsError::Refused {
                host: e.name.clone(),
                why: "its greeting is not sealed with this supervisor's key: the daemon has another --key-file".into(),
            };
        }
        let list: Vec<&str> = self
            .daemons
            .iter()
            .map(|(_, h)| h.listen.as_str())
            .collect();
        let mut hint = String::new();
        if e.endpoint.starts_with("quic/") {
            hint.push_str(
                "; over QUIC both sides need certificates the other trusts (the \
                 transport.link.tls keys of --zenoh-config, here and on the host)",
            );
        }
        if key.is_none() {
            hint.push_str(
                "; a daemon started with --key-file refuses links from a supervisor \
                 without the same --key-file",
            );
        } else {
            hint.push_str(if mh.link_auth {
                "; with --key-file zenoh refuses links to a daemon without the same key \
                 file (or started with --no-link-auth: both sides must agree)"
            } else {
                "; with --no-link-auth the daemon must have it too, and the same key file"
            });
        }
        HostsError::NotFound {
            host: e.name.clone(),
            endpoint: e.endpoint.clone(),
            secs: mh.find_timeout.as_secs_f64(),
            found: if list.is_empty() {
                String::new()
            } else {
                format!("; daemons found at {}", list.join(", "))
            },
            hint,
        }
    }
}

/// The greeting in a reply's `bytes`: with `key`, only one sealed under it for `key_expr`
/// that answers `query`; without, any (a sealed one is read unverified, to say that the
/// daemon has a key).
fn greeting(bytes: &[u8], key_expr: &str, key: Option<&Key>, query: &[u8; 16]) -> Option<Hello> {
    match key {
        Some(k) => {
            let m = sealed::open(&k.plan_key(), key_expr, bytes).ok()?;
            Hello::from_bytes(&m.body)
                .ok()
                .filter(|h| h.query == *query)
        }
        None => match sealed::body_unverified(bytes) {
            Some(body) => Hello::from_bytes(body).ok(),
            None => Hello::from_bytes(bytes).ok(),
        },
    }
}
