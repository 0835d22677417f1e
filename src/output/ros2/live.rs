//! The run's ROS 2 topics live over zenoh, as rmw_zenoh (ROS 2 Jazzy and later) publishes
//! them ([`crate::wire::ros2::rmw`]), so that `ros2 topic list`, `ros2 topic echo` and RViz2
//! on a machine with `RMW_IMPLEMENTATION=rmw_zenoh_cpp` see the run (the `ros2` feature).
//!
//! [`Participant::open`] opens a zenoh session as rmw_zenoh's sessions are configured (peer mode,
//! listening on `tcp/localhost:0`, connected to the router, no multicast scouting, gossip),
//! and declares the node `/shoal`'s liveliness token. It fails (bad input, exit status 2) if
//! the router cannot be reached within [`CONNECT_TIMEOUT_MS`]: with no router, no ROS 2 node
//! could see the run. Each topic is a zenoh publisher on its key expression with a publisher
//! token; every put carries rmw_zenoh's attachment (sequence number, the wall-clock source
//! time stamp as rmw_zenoh writes it, the GID). Puts block rather than drop when the link is
//! congested (zenoh's `CongestionControl::Block`): a subscriber sees every step, and a slow
//! one slows the run instead of losing messages (docs/model-decisions.md B24).

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;

use super::{Publish, QOS, Ros2, Topic, topics};
use crate::output::sink::OutputError;
use crate::wire::ros2::rmw::{self, Attachment, Kind, Node};
use crate::wire::ros2::types;

/// How long [`Participant::open`] tries to reach the router.
pub const CONNECT_TIMEOUT_MS: u64 = 3000;

/// The ROS 2 node name shoal's session declares.
pub const NODE_NAME: &str = "shoal";

fn zerr(what: &str) -> impl FnOnce(zenoh::Error) -> OutputError + '_ {
    move |e| OutputError::Ros2 {
        what: what.to_string(),
        detail: e.to_string(),
    }
}

struct Inner {
    session: zenoh::Session,
    node: Node,
    next_id: AtomicU32,
    _token: LivelinessToken,
}

/// A participant in the ROS 2 graph: a zenoh session in rmw_zenoh's layout, one ROS 2 node with
/// its publishers and subscriptions. Cloned, it is the same session.
#[derive(Clone)]
pub struct Participant {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Participant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Participant")
            .field("node", &self.inner.node)
            .finish_non_exhaustive()
    }
}

/// The zenoh configuration of a session as rmw_zenoh's default one, connected to `router`.
fn config(router: &str) -> Result<zenoh::Config, OutputError> {
    let mut c = zenoh::Config::default();
    let json = |v: &str| serde_json::to_string(&[v]).expect("strings");
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("listen/endpoints", json("tcp/localhost:0")),
        ("connect/endpoints", json(router)),
        (
            "connect/timeout_ms",
            format!("{{ peer: {CONNECT_TIMEOUT_MS} }}"),
        ),
        ("connect/exit_on_failure", "{ peer: true }".to_string()),
        ("scouting/multicast/enabled", "false".to_string()),
    ] {
        c.insert_json5(key, &value)
            .map_err(|e| OutputError::Ros2Router {
                router: router.to_string(),
                detail: format!("{key}: {e}"),
            })?;
    }
    Ok(c)
}

impl Participant {
    /// Opens the session to `r.router` in domain `r.domain` and declares the node.
    pub fn open(r: &Ros2) -> Result<Self, OutputError> {
        let session =
            zenoh::open(config(&r.router)?)
                .wait()
                .map_err(|e| OutputError::Ros2Router {
                    router: r.router.clone(),
                    detail: e.to_string(),
                })?;
        let node = Node {
            domain: r.domain,
            session: session.zid().to_string(),
            id: 0,
            enclave: String::new(),
            namespace: "/".into(),
            name: NODE_NAME.into(),
        };
        // As rmw_zenoh does at start: ask the router for the graph. Its answer comes after the
        // declarations it forwarded when this session connected, so the subscribers already
        // there are known before the first message goes out (none of it is lost to them).
        let graph = session
            .liveliness()
            .get(format!("{}/{}/**", rmw::ADMIN_SPACE, r.domain))
            .timeout(std::time::Duration::from_millis(CONNECT_TIMEOUT_MS))
            .wait()
            .map_err(zerr("ask the router for the ROS 2 graph"))?;
        while graph.recv().is_ok() {}
        let token = session
            .liveliness()
            .declare_token(rmw::node_token(&node))
            .wait()
            .map_err(zerr("declare the node's liveliness token"))?;
        Ok(Self {
            inner: Arc::new(Inner {
                session,
                node,
                next_id: AtomicU32::new(1),
                _token: token,
            }),
        })
    }

    /// The node.
    pub fn node(&self) -> &Node {
        &self.inner.node
    }

    /// The zenoh session.
    pub fn session(&self) -> &zenoh::Session {
        &self.inner.session
    }

    /// The data key expression of `t` in this participant's domain.
    pub fn key(&self, t: &Topic) -> String {
        rmw::topic_key(
            self.inner.node.domain,
            &t.name,
            &types::dds_name(&t.ty),
            &types::rihs01(&t.ty),
        )
    }

    /// An entity's liveliness token (declared) and its token text.
    pub fn declare(&self, t: &Topic, kind: Kind) -> Result<(LivelinessToken, String), OutputError> {
        let id = self.inner.next_id.fetch_add(1, Ordering::Relaxed);
        let text = rmw::entity_token(
            &self.inner.node,
            id,
            kind,
            &t.name,
            &types::dds_name(&t.ty),
            &types::rihs01(&t.ty),
            &QOS,
        );
        let token = self
            .inner
            .session
            .liveliness()
            .declare_token(text.clone())
            .wait()
            .map_err(zerr("declare a liveliness token"))?;
        Ok((token, text))
    }

    /// A publisher of `t`.
    pub fn publisher(&self, t: &Topic) -> Result<Publisher, OutputError> {
        let publisher = self
            .inner
            .session
            .declare_publisher(self.key(t))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(zerr("declare a publisher"))?;
        let (token, text) = self.declare(t, Kind::Publisher)?;
        Ok(Publisher {
            publisher,
            gid: rmw::gid(&text),
            sequence: 0,
            _token: token,
        })
    }
}

/// One topic's zenoh publisher with its liveliness token.
pub struct Publisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
    _token: LivelinessToken,
}

impl Publisher {
    /// Puts `data` (CDR) with the attachment.
    pub fn put(&mut self, data: &[u8]) -> Result<(), OutputError> {
        self.sequence += 1;
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX));
        let a = Attachment {
            sequence: self.sequence,
            timestamp_ns: now,
            gid: self.gid,
        };
        self.publisher
            .put(data.to_vec())
            .attachment(a.encode().to_vec())
            .wait()
            .map_err(zerr("publish"))
    }
}

/// The live topics of a run: a publisher per topic shoal publishes (none for those a
/// vehicle's driver owns).
pub struct Publishers {
    publishers: Vec<Option<Publisher>>,
    _participant: Participant,
}

impl Publishers {
    /// The topics of a run of `n` agents on `participant`, but `skipped` (by index).
    pub fn new(
        participant: &Participant,
        n: u32,
        skipped: impl Fn(usize) -> bool,
    ) -> Result<Self, OutputError> {
        let mut publishers = Vec::new();
        for (i, t) in topics(n).iter().enumerate() {
            publishers.push(match skipped(i) {
                true => None,
                false => Some(participant.publisher(t)?),
            });
        }
        Ok(Self {
            publishers,
            _participant: participant.clone(),
        })
    }
}

impl Publish for Publishers {
    fn put(&mut self, topic: usize, _ns: u64, data: &[u8]) -> Result<(), OutputError> {
        match &mut self.publishers[topic] {
            Some(p) => p.put(data),
            None => Ok(()),
        }
    }

    fn close(&mut self, _status: &str) -> Result<(), OutputError> {
        // Undeclared (tokens and publishers) when dropped with the sink.
        Ok(())
    }
}
