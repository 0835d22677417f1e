//! ROS 2 over zenoh as rmw_zenoh lays it out (ros2/rmw_zenoh `docs/design.md`, ROS 2 Jazzy
//! and later), as pure functions of names, so that they are tested field by field:
//!
//! * a topic's data key expression `<domain>/<topic without its leading />/<DDS type
//!   name>/<RIHS01 type hash>` ([`topic_key`]);
//! * liveliness tokens under the hermetic prefix `@ros2_lv`: a node
//!   `@ros2_lv/<domain>/<zenoh session id>/<node id>/<node id>/NN/<enclave>/<namespace>/<node
//!   name>` and a publisher (`MP`) or subscription (`MS`) `@ros2_lv/<domain>/<session
//!   id>/<node id>/<entity id>/<MP|MS>/<enclave>/<namespace>/<node name>/<topic>/<type
//!   name>/<type hash>/<qos>`, each name mangled (every `/` written `%`, an empty one `%`)
//!   ([`node_token`], [`entity_token`]);
//! * the QoS field: reliability, durability, history and depth, deadline, lifespan and
//!   liveliness written `R:D:H,depth:Ds,Dns:Ls,Lns:L,Ls,Lns`, a component equal to
//!   rmw_zenoh's default (reliable, volatile, keep last 42, infinite durations, automatic
//!   liveliness) left empty ([`Qos::keyexpr`]);
//! * the attachment every put carries: the sequence number (i64 LE), the source time stamp
//!   in ns since the UNIX epoch (i64 LE), the GID's length (one byte, 16) and the 16-byte GID
//!   ([`Attachment`]).

use sha2::{Digest, Sha256};

/// The admin space of rmw_zenoh's liveliness tokens.
pub const ADMIN_SPACE: &str = "@ros2_lv";

/// rmw_zenoh's router (`ros2 run rmw_zenoh_cpp rmw_zenohd`) unless another is given.
pub const DEFAULT_ROUTER: &str = "tcp/localhost:7447";

/// `name` with every `/` written `%` (an empty name is `%`).
pub fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// The data key expression of `topic` (fully qualified, `/auv_1/pose`) of type `dds_type`
/// (`geometry_msgs::msg::dds_::PoseStamped_`) with hash `hash` in `domain`.
pub fn topic_key(domain: u32, topic: &str, dds_type: &str, hash: &str) -> String {
    format!(
        "{domain}/{}/{dds_type}/{hash}",
        topic.trim_start_matches('/')
    )
}

/// A node of rmw_zenoh's graph: what its tokens share.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Node {
    /// The ROS domain id.
    pub domain: u32,
    /// The zenoh session id (lower-case hex).
    pub session: String,
    /// The node's id within the session.
    pub id: u32,
    /// The SROS enclave (empty: none).
    pub enclave: String,
    /// The namespace (empty or `/`: none).
    pub namespace: String,
    /// The node's name.
    pub name: String,
}

/// A namespace as rmw_zenoh writes it: `/` (none) is `%`.
fn mangled_namespace(ns: &str) -> String {
    if ns == "/" { mangle("") } else { mangle(ns) }
}

/// The node's liveliness token (kind `NN`).
pub fn node_token(n: &Node) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{}/NN/{}/{}/{}",
        n.domain,
        n.session,
        n.id,
        n.id,
        mangle(&n.enclave),
        mangled_namespace(&n.namespace),
        mangle(&n.name)
    )
}

/// What an entity of a node is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A message publisher.
    Publisher,
    /// A message subscription.
    Subscription,
}

impl Kind {
    /// `MP` or `MS`.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Publisher => "MP",
            Kind::Subscription => "MS",
        }
    }
}

/// A QoS profile as rmw_zenoh's tokens carry it (`rmw_qos_profile_t`'s enum values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// 1 reliable, 2 best effort.
    pub reliability: u8,
    /// 1 transient local, 2 volatile.
    pub durability: u8,
    /// 1 keep last, 2 keep all.
    pub history: u8,
    /// Samples kept (keep last).
    pub depth: u32,
}

impl Qos {
    /// Reliable, volatile, keep last `depth`: what shoal offers on every topic
    /// (docs/model-decisions.md B24).
    pub const fn reliable(depth: u32) -> Self {
        Self {
            reliability: 1,
            durability: 2,
            history: 1,
            depth,
        }
    }

    /// rmw_zenoh's default (its `QoS::default_qos`): reliable, volatile, keep last 42.
    pub const DEFAULT: Qos = Qos::reliable(42);

    /// The compact form of the tokens (module docs): components equal to the default are
    /// empty; shoal's durations are the defaults (infinite) and its liveliness automatic.
    pub fn keyexpr(&self) -> String {
        let d = Self::DEFAULT;
        let part = |v: u32, dv: u32| {
            if v == dv {
                String::new()
            } else {
                v.to_string()
            }
        };
        format!(
            "{}:{}:{},{}:,:,:,,",
            part(self.reliability.into(), d.reliability.into()),
            part(self.durability.into(), d.durability.into()),
            part(self.history.into(), d.history.into()),
            part(self.depth, d.depth),
        )
    }

    /// As rosbag2 (metadata version 8) writes a publisher's offered QoS profile in YAML:
    /// the enums as integers, infinite durations as (2⁶³ − 1 s, 2³² − 1 ns).
    pub fn rosbag2_yaml(&self) -> String {
        let inf = "\n    sec: 9223372036854775807\n    nsec: 4294967295";
        format!(
            "- history: {}\n  depth: {}\n  reliability: {}\n  durability: {}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false",
            self.history, self.depth, self.reliability, self.durability
        )
    }
}

/// A publisher's or subscription's liveliness token: entity `id` of `node`, on `topic`
/// (fully qualified) of DDS type `dds_type` with hash `hash`.
pub fn entity_token(
    node: &Node,
    id: u32,
    kind: Kind,
    topic: &str,
    dds_type: &str,
    hash: &str,
    qos: &Qos,
) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{id}/{}/{}/{}/{}/{}/{}/{}/{}",
        node.domain,
        node.session,
        node.id,
        kind.as_str(),
        mangle(&node.enclave),
        mangled_namespace(&node.namespace),
        mangle(&node.name),
        mangle(topic),
        mangle(dds_type),
        mangle(hash),
        qos.keyexpr()
    )
}

/// The 16-byte GID of an entity: the first half of the SHA-256 of its liveliness token
/// (rmw_zenoh hashes the token too, with XXH3-128; a GID only has to be unique and stable).
pub fn gid(token: &str) -> [u8; 16] {
    let d = Sha256::digest(token.as_bytes());
    d[..16].try_into().expect("16 of 32 bytes")
}

/// The attachment of a put (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// The publisher's sequence number (1, 2, …).
    pub sequence: i64,
    /// The source time stamp, ns since the UNIX epoch.
    pub timestamp_ns: i64,
    /// The publisher's GID.
    pub gid: [u8; 16],
}

/// The attachment's length: 8 + 8 + 1 + 16.
pub const ATTACHMENT_LEN: usize = 33;

impl Attachment {
    /// Its bytes.
    pub fn encode(&self) -> [u8; ATTACHMENT_LEN] {
        let mut b = [0u8; ATTACHMENT_LEN];
        b[..8].copy_from_slice(&self.sequence.to_le_bytes());
        b[8..16].copy_from_slice(&self.timestamp_ns.to_le_bytes());
        b[16] = 16;
        b[17..].copy_from_slice(&self.gid);
        b
    }

    /// Reads one (None: not 33 bytes with a GID of 16).
    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != ATTACHMENT_LEN || b[16] != 16 {
            return None;
        }
        Some(Self {
            sequence: i64::from_le_bytes(b[..8].try_into().ok()?),
            timestamp_ns: i64::from_le_bytes(b[8..16].try_into().ok()?),
            gid: b[17..].try_into().ok()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> Node {
        Node {
            domain: 2,
            session: "aac3178e146ba6f1fc6e6a4085e77f21".into(),
            id: 0,
            enclave: String::new(),
            namespace: "/".into(),
            name: "listener".into(),
        }
    }

    #[test]
    fn tokens_and_keys_as_the_design_doc_writes_them() {
        // The design doc's own examples (demo_nodes_cpp's listener, its subscription).
        assert_eq!(
            node_token(&node()),
            "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
        );
        let h = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";
        assert_eq!(
            entity_token(
                &node(),
                10,
                Kind::Subscription,
                "/chatter",
                "std_msgs::msg::dds_::String_",
                h,
                &Qos::reliable(10)
            ),
            format!(
                "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{h}/::,10:,:,:,,"
            )
        );
        assert_eq!(
            topic_key(0, "/chatter", "std_msgs::msg::dds_::String_", h),
            format!("0/chatter/std_msgs::msg::dds_::String_/{h}")
        );
        assert_eq!(Qos::DEFAULT.keyexpr(), "::,:,:,:,,");
        let be = Qos {
            reliability: 2,
            durability: 1,
            history: 2,
            depth: 42,
        };
        assert_eq!(be.keyexpr(), "2:1:2,:,:,:,,");
        assert_eq!(mangle("/auv_1/pose"), "%auv_1%pose");
    }

    #[test]
    fn attachments_read_back_and_bad_ones_are_refused() {
        let a = Attachment {
            sequence: 7,
            timestamp_ns: 1_700_000_000_000_000_000,
            gid: gid("x"),
        };
        let b = a.encode();
        assert_eq!(b[16], 16);
        assert_eq!(Attachment::decode(&b), Some(a));
        assert_eq!(Attachment::decode(&b[..32]), None);
        let mut c = b;
        c[16] = 15;
        assert_eq!(Attachment::decode(&c), None);
        assert_ne!(gid("a"), gid("b"));
    }
}
