//! The ROS 2 message types shoal speaks, written once as their `.msg` definitions (ROS 2
//! Jazzy's, fields in the order and with the types of the `common_interfaces` and
//! `rcl_interfaces` packages; comments and default values left out), and what is derived
//! from them: the `ros2msg` schema text a rosbag2 MCAP file carries ([`schema_text`]), the
//! DDS type name rmw_zenoh puts in its key expressions ([`dds_name`]) and the type hash
//! ([`rihs01`]), computed here as REP 2011 specifies:
//!
//! * the type description of a type is `{"type_name": …, "fields": [{"name": …, "type":
//!   {"type_id": …, "capacity": …, "string_capacity": …, "nested_type_name": …}}, …]}`,
//!   fields in declaration order, constants and default values left out; a type without
//!   fields gets the one field `structure_needs_at_least_one_member` (uint8);
//! * `type_id` is the `type_description_interfaces/msg/FieldType` id of the element type
//!   (nested 1, int8 2, uint8 3, int16 4, uint16 5, int32 6, uint32 7, int64 8, uint64 9,
//!   float32 10, float64 11, char 13, bool 15, byte 16, string 17, bounded string 21), plus
//!   48 for a fixed array (`capacity` its length), 96 for a bounded sequence (`capacity` its
//!   bound), 144 for an unbounded sequence;
//! * the hashed text is the JSON object `{"type_description": <the type>,
//!   "referenced_type_descriptions": [<every type it refers to, directly or not, sorted by
//!   name>]}` with the separators `", "` and `": "`; the hash is `RIHS01_` and the SHA-256
//!   of that text in lower-case hex.
//!
//! The test against an independent implementation (the `rosbags` package's Jazzy typestore)
//! is `python/tests/test_ros2.py`.

use sha2::{Digest, Sha256};

/// A message type: its full name (`geometry_msgs/msg/PoseStamped`) and `.msg` text, nested
/// types written `pkg/Type`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MsgType {
    /// `pkg/msg/Name`.
    pub name: &'static str,
    /// The `.msg` definition.
    pub definition: &'static str,
}

macro_rules! msg {
    ($konst:ident, $name:literal, $def:literal) => {
        #[doc = concat!("`", $name, "`.")]
        pub const $konst: MsgType = MsgType {
            name: $name,
            definition: $def,
        };
    };
}

msg!(
    TIME,
    "builtin_interfaces/msg/Time",
    "int32 sec\nuint32 nanosec\n"
);
msg!(
    DURATION,
    "builtin_interfaces/msg/Duration",
    "int32 sec\nuint32 nanosec\n"
);
msg!(
    HEADER,
    "std_msgs/msg/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n"
);
msg!(
    COLOR_RGBA,
    "std_msgs/msg/ColorRGBA",
    "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"
);
msg!(
    POINT,
    "geometry_msgs/msg/Point",
    "float64 x\nfloat64 y\nfloat64 z\n"
);
msg!(
    VECTOR3,
    "geometry_msgs/msg/Vector3",
    "float64 x\nfloat64 y\nfloat64 z\n"
);
msg!(
    QUATERNION,
    "geometry_msgs/msg/Quaternion",
    "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
);
msg!(
    POSE,
    "geometry_msgs/msg/Pose",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"
);
msg!(
    POSE_STAMPED,
    "geometry_msgs/msg/PoseStamped",
    "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
);
msg!(
    POSE_WITH_COVARIANCE,
    "geometry_msgs/msg/PoseWithCovariance",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n"
);
msg!(
    TWIST,
    "geometry_msgs/msg/Twist",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"
);
msg!(
    TWIST_WITH_COVARIANCE,
    "geometry_msgs/msg/TwistWithCovariance",
    "geometry_msgs/Twist twist\nfloat64[36] covariance\n"
);
msg!(
    WRENCH,
    "geometry_msgs/msg/Wrench",
    "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"
);
msg!(
    WRENCH_STAMPED,
    "geometry_msgs/msg/WrenchStamped",
    "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n"
);
msg!(
    TRANSFORM,
    "geometry_msgs/msg/Transform",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"
);
msg!(
    TRANSFORM_STAMPED,
    "geometry_msgs/msg/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n"
);
msg!(
    ODOMETRY,
    "nav_msgs/msg/Odometry",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"
);
msg!(
    TF_MESSAGE,
    "tf2_msgs/msg/TFMessage",
    "geometry_msgs/TransformStamped[] transforms\n"
);
msg!(
    CLOCK,
    "rosgraph_msgs/msg/Clock",
    "builtin_interfaces/Time clock\n"
);
msg!(
    COMPRESSED_IMAGE,
    "sensor_msgs/msg/CompressedImage",
    "std_msgs/Header header\nstring format\nuint8[] data\n"
);
msg!(
    UV_COORDINATE,
    "visualization_msgs/msg/UVCoordinate",
    "float32 u\nfloat32 v\n"
);
msg!(
    MESH_FILE,
    "visualization_msgs/msg/MeshFile",
    "string filename\nuint8[] data\n"
);
msg!(
    MARKER,
    "visualization_msgs/msg/Marker",
    "int32 ARROW=0
int32 CUBE=1
int32 SPHERE=2
int32 CYLINDER=3
int32 LINE_STRIP=4
int32 LINE_LIST=5
int32 CUBE_LIST=6
int32 SPHERE_LIST=7
int32 POINTS=8
int32 TEXT_VIEW_FACING=9
int32 MESH_RESOURCE=10
int32 TRIANGLE_LIST=11
int32 ARROW_STRIP=12
int32 ADD=0
int32 MODIFY=0
int32 DELETE=2
int32 DELETEALL=3
std_msgs/Header header
string ns
int32 id
int32 type
int32 action
geometry_msgs/Pose pose
geometry_msgs/Vector3 scale
std_msgs/ColorRGBA color
builtin_interfaces/Duration lifetime
bool frame_locked
geometry_msgs/Point[] points
std_msgs/ColorRGBA[] colors
string texture_resource
sensor_msgs/CompressedImage texture
visualization_msgs/UVCoordinate[] uv_coordinates
string text
string mesh_resource
visualization_msgs/MeshFile mesh_file
bool mesh_use_embedded_materials
"
);
msg!(
    MARKER_ARRAY,
    "visualization_msgs/msg/MarkerArray",
    "visualization_msgs/Marker[] markers\n"
);

/// Every type shoal knows (the ones it publishes and what they refer to).
pub const ALL: [MsgType; 25] = [
    TIME,
    DURATION,
    HEADER,
    COLOR_RGBA,
    POINT,
    VECTOR3,
    QUATERNION,
    POSE,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE,
    TWIST,
    TWIST_WITH_COVARIANCE,
    WRENCH,
    WRENCH_STAMPED,
    TRANSFORM,
    TRANSFORM_STAMPED,
    ODOMETRY,
    TF_MESSAGE,
    CLOCK,
    COMPRESSED_IMAGE,
    UV_COORDINATE,
    MESH_FILE,
    MARKER,
    MARKER_ARRAY,
    MsgType {
        name: "std_msgs/msg/Empty",
        definition: "",
    },
];

/// The type named `name` (`pkg/msg/Name`).
pub fn by_name(name: &str) -> Option<MsgType> {
    ALL.iter().copied().find(|t| t.name == name)
}

/// How a field holds its element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// One value.
    Single,
    /// A fixed array of this length (`T[N]`).
    Array(u64),
    /// A sequence of at most this many (`T[<=N]`).
    Bounded(u64),
    /// A sequence (`T[]`).
    Sequence,
}

/// A field's element type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Element {
    /// A primitive (`float64`, `string`, …), with a string's bound (`string<=N`) if any.
    Primitive(&'static str, u64),
    /// Another message, `pkg/msg/Name`.
    Nested(String),
}

/// A field of a message definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// The field's name.
    pub name: &'static str,
    /// Its element type.
    pub element: Element,
    /// Single, array or sequence.
    pub shape: Shape,
}

/// The primitive types of `.msg` files and their REP 2011 `FieldType` ids.
const PRIMITIVES: [(&str, u32); 14] = [
    ("int8", 2),
    ("uint8", 3),
    ("int16", 4),
    ("uint16", 5),
    ("int32", 6),
    ("uint32", 7),
    ("int64", 8),
    ("uint64", 9),
    ("float32", 10),
    ("float64", 11),
    ("char", 13),
    ("bool", 15),
    ("byte", 16),
    ("string", 17),
];

/// `FieldType` id of a bounded string (`string<=N`).
const BOUNDED_STRING: u32 = 21;

/// The fields of a definition (constants and comments skipped). Panics on a line that is
/// not a field: the definitions are shoal's own constants, checked by the tests.
pub fn fields(t: &MsgType) -> Vec<Field> {
    let mut out = Vec::new();
    for line in t.definition.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (ty, rest) = line.split_once(' ').expect("`type name`");
        let rest = rest.trim();
        if rest.contains('=') {
            // A constant: `int32 ARROW=0`.
            continue;
        }
        let name = rest;
        let (base, shape) = match ty.split_once('[') {
            None => (ty, Shape::Single),
            Some((base, dim)) => {
                let dim = dim.strip_suffix(']').expect("`T[...]`");
                let shape = if dim.is_empty() {
                    Shape::Sequence
                } else if let Some(b) = dim.strip_prefix("<=") {
                    Shape::Bounded(b.parse().expect("a bound"))
                } else {
                    Shape::Array(dim.parse().expect("a length"))
                };
                (base, shape)
            }
        };
        let element = if let Some((pkg, ty)) = base.split_once('/') {
            Element::Nested(format!("{pkg}/msg/{ty}"))
        } else if let Some(b) = base.strip_prefix("string<=") {
            Element::Primitive("string", b.parse().expect("a string bound"))
        } else {
            let p = PRIMITIVES
                .iter()
                .find(|(p, _)| *p == base)
                .unwrap_or_else(|| panic!("{}: unknown type {base}", t.name));
            Element::Primitive(p.0, 0)
        };
        out.push(Field {
            name,
            element,
            shape,
        });
    }
    out
}

/// The `name → MsgType` of a nested type (panics on one shoal does not know: the tests
/// resolve every type).
fn nested(name: &str) -> MsgType {
    by_name(name).unwrap_or_else(|| panic!("no definition of {name}"))
}

/// Every type `t` refers to, directly or not, each once, sorted by name.
pub fn dependencies(t: &MsgType) -> Vec<MsgType> {
    let mut seen: Vec<MsgType> = Vec::new();
    let mut todo = vec![*t];
    while let Some(t) = todo.pop() {
        for f in fields(&t) {
            if let Element::Nested(n) = &f.element
                && !seen.iter().any(|s| s.name == n)
            {
                let d = nested(n);
                seen.push(d);
                todo.push(d);
            }
        }
    }
    seen.retain(|s| s.name != t.name);
    seen.sort_by_key(|s| s.name);
    seen
}

/// One type description as REP 2011's JSON (see the module docs).
fn description_json(t: &MsgType, out: &mut String) {
    let mut fields = fields(t);
    if fields.is_empty() {
        fields.push(Field {
            name: "structure_needs_at_least_one_member",
            element: Element::Primitive("uint8", 0),
            shape: Shape::Single,
        });
    }
    out.push_str("{\"type_name\": ");
    out.push_str(&serde_json::to_string(t.name).expect("a string"));
    out.push_str(", \"fields\": [");
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        let (base_id, string_capacity, nested) = match &f.element {
            Element::Nested(n) => (1, 0, n.as_str()),
            Element::Primitive("string", b) if *b > 0 => (BOUNDED_STRING, *b, ""),
            Element::Primitive(p, _) => (
                PRIMITIVES
                    .iter()
                    .find(|(q, _)| q == p)
                    .expect("a primitive")
                    .1,
                0,
                "",
            ),
        };
        let (offset, capacity) = match f.shape {
            Shape::Single => (0, 0),
            Shape::Array(n) => (48, n),
            Shape::Bounded(n) => (96, n),
            Shape::Sequence => (144, 0),
        };
        out.push_str(&format!(
            "{{\"name\": {}, \"type\": {{\"type_id\": {}, \"capacity\": {capacity}, \"string_capacity\": {string_capacity}, \"nested_type_name\": {}}}}}",
            serde_json::to_string(f.name).expect("a string"),
            base_id + offset,
            serde_json::to_string(nested).expect("a string"),
        ));
    }
    out.push_str("]}");
}

/// The text REP 2011 hashes for `t` (module docs).
pub fn hashed_text(t: &MsgType) -> String {
    let mut s = String::from("{\"type_description\": ");
    description_json(t, &mut s);
    s.push_str(", \"referenced_type_descriptions\": [");
    for (i, d) in dependencies(t).iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        description_json(d, &mut s);
    }
    s.push_str("]}");
    s
}

/// `RIHS01_<sha256 hex>`: the type hash of `t` (REP 2011).
pub fn rihs01(t: &MsgType) -> String {
    let digest = Sha256::digest(hashed_text(t).as_bytes());
    let mut s = String::with_capacity(7 + 64);
    s.push_str("RIHS01_");
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// The `ros2msg` schema of `t` as rosbag2 writes it: its definition, then each type it
/// refers to, each introduced by a line of 80 `=` and `MSG: pkg/Name`.
pub fn schema_text(t: &MsgType) -> String {
    let mut s = String::from(t.definition);
    for d in dependencies(t) {
        s.push_str(&"=".repeat(80));
        s.push('\n');
        s.push_str("MSG: ");
        s.push_str(&d.name.replacen("/msg/", "/", 1));
        s.push('\n');
        s.push_str(d.definition);
    }
    s
}

/// The DDS name of `t` (`geometry_msgs::msg::dds_::PoseStamped_`), as rmw_zenoh writes it
/// in key expressions.
pub fn dds_name(t: &MsgType) -> String {
    let (pkg, rest) = t.name.split_once("/msg/").expect("pkg/msg/Name");
    format!("{pkg}::msg::dds_::{rest}_")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_definition_parses_and_every_nested_type_is_known() {
        for t in ALL {
            for f in fields(&t) {
                if let Element::Nested(n) = &f.element {
                    assert!(by_name(n).is_some(), "{}: {n}", t.name);
                }
            }
            assert!(rihs01(&t).starts_with("RIHS01_"));
            assert_eq!(rihs01(&t).len(), 7 + 64);
        }
        let marker = fields(&MARKER);
        assert_eq!(marker.len(), 19, "the constants are not fields");
        assert_eq!(marker[0].name, "header");
        assert_eq!(
            fields(&POSE_WITH_COVARIANCE)[1].shape,
            Shape::Array(36),
            "float64[36]"
        );
    }

    #[test]
    fn the_hashed_text_follows_rep_2011() {
        let t = hashed_text(&CLOCK);
        assert_eq!(
            t,
            "{\"type_description\": {\"type_name\": \"rosgraph_msgs/msg/Clock\", \"fields\": [{\"name\": \"clock\", \"type\": {\"type_id\": 1, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"builtin_interfaces/msg/Time\"}}]}, \"referenced_type_descriptions\": [{\"type_name\": \"builtin_interfaces/msg/Time\", \"fields\": [{\"name\": \"sec\", \"type\": {\"type_id\": 6, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}, {\"name\": \"nanosec\", \"type\": {\"type_id\": 7, \"capacity\": 0, \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}]}"
        );
        // Sequences (+144), arrays (+48) and a type with no fields.
        assert!(hashed_text(&TF_MESSAGE).contains("\"type_id\": 145"));
        assert!(hashed_text(&POSE_WITH_COVARIANCE).contains("\"type_id\": 59, \"capacity\": 36"));
        let empty = by_name("std_msgs/msg/Empty").unwrap();
        assert!(hashed_text(&empty).contains("structure_needs_at_least_one_member"));
        // Dependencies sorted by name, each once.
        let deps: Vec<&str> = dependencies(&ODOMETRY).iter().map(|d| d.name).collect();
        let mut sorted = deps.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(deps, sorted);
        assert!(deps.contains(&"builtin_interfaces/msg/Time"));
    }

    #[test]
    fn schemas_and_dds_names() {
        let s = schema_text(&POSE_STAMPED);
        assert!(s.starts_with("std_msgs/Header header\ngeometry_msgs/Pose pose\n"));
        assert!(s.contains(&format!("{}\nMSG: std_msgs/Header\n", "=".repeat(80))));
        assert!(s.contains("MSG: builtin_interfaces/Time\nint32 sec\n"));
        assert_eq!(
            dds_name(&POSE_STAMPED),
            "geometry_msgs::msg::dds_::PoseStamped_"
        );
    }
}
