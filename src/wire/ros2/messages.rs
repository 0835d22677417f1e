//! The ROS 2 messages shoal writes, encoded as CDR ([`super::cdr`]) field by field in the
//! order of their definitions ([`super::types`]), and the one it reads: a
//! `geometry_msgs/msg/WrenchStamped` command ([`decode_wrench_stamped`]).
//!
//! A vehicle moves in a plane: a pose is (x, y, ψ) with z = 0 and the rotation ψ about the
//! frame's z axis; a body twist is (u, v, 0) and (0, 0, r); a wrench (X, Y, 0) and (0, 0, N).

use super::cdr::{CdrError, Reader, Writer};

/// A ROS 2 time (`builtin_interfaces/msg/Time`) from nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Stamp {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, below 10⁹.
    pub nanosec: u32,
}

impl Stamp {
    /// `ns` nanoseconds (simulated time; a run shorter than 68 years).
    pub fn of_ns(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// In nanoseconds (negative seconds count as 0).
    pub fn ns(&self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// A planar pose: (x, y) and the rotation ψ about z, in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Planar {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// ψ, rad.
    pub psi: f64,
}

impl Planar {
    /// The quaternion (x, y, z, w) of the rotation ψ about z.
    pub fn quaternion(&self) -> [f64; 4] {
        let (s, c) = libm::sincos(0.5 * self.psi);
        [0.0, 0.0, s, c]
    }
}

fn header(w: &mut Writer<'_>, stamp: Stamp, frame: &str) {
    w.i32(stamp.sec);
    w.u32(stamp.nanosec);
    w.string(frame);
}

fn vector(w: &mut Writer<'_>, v: [f64; 3]) {
    for c in v {
        w.f64(c);
    }
}

fn pose(w: &mut Writer<'_>, p: &Planar) {
    vector(w, [p.x, p.y, 0.0]);
    for c in p.quaternion() {
        w.f64(c);
    }
}

fn zeros(w: &mut Writer<'_>, n: usize) {
    for _ in 0..n {
        w.f64(0.0);
    }
}

/// `geometry_msgs/msg/PoseStamped`.
pub fn pose_stamped(buf: &mut Vec<u8>, stamp: Stamp, frame: &str, p: &Planar) {
    let mut w = Writer::new(buf);
    header(&mut w, stamp, frame);
    pose(&mut w, p);
}

/// `nav_msgs/msg/Odometry`: the pose in `frame`, the twist (u, v, r) in `child` (the body
/// frame); covariances zero (the truth, not an estimate).
pub fn odometry(
    buf: &mut Vec<u8>,
    stamp: Stamp,
    frame: &str,
    child: &str,
    p: &Planar,
    twist: [f64; 3],
) {
    let mut w = Writer::new(buf);
    header(&mut w, stamp, frame);
    w.string(child);
    pose(&mut w, p);
    zeros(&mut w, 36);
    vector(&mut w, [twist[0], twist[1], 0.0]);
    vector(&mut w, [0.0, 0.0, twist[2]]);
    zeros(&mut w, 36);
}

/// `geometry_msgs/msg/WrenchStamped`: force (X, Y, 0), torque (0, 0, N).
pub fn wrench_stamped(buf: &mut Vec<u8>, stamp: Stamp, frame: &str, tau: [f64; 3]) {
    let mut w = Writer::new(buf);
    header(&mut w, stamp, frame);
    vector(&mut w, [tau[0], tau[1], 0.0]);
    vector(&mut w, [0.0, 0.0, tau[2]]);
}

/// `rosgraph_msgs/msg/Clock`.
pub fn clock(buf: &mut Vec<u8>, stamp: Stamp) {
    let mut w = Writer::new(buf);
    w.i32(stamp.sec);
    w.u32(stamp.nanosec);
}

/// One transform of a `/tf` message: `child`'s pose in `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    /// The parent frame.
    pub parent: &'static str,
    /// The child frame.
    pub child: String,
    /// Translation (x, y, z), m.
    pub translation: [f64; 3],
    /// Rotation, quaternion (x, y, z, w).
    pub rotation: [f64; 4],
}

impl Transform {
    /// A planar pose `p` of `child` in `parent`.
    pub fn planar(parent: &'static str, child: String, p: &Planar) -> Self {
        Self {
            parent,
            child,
            translation: [p.x, p.y, 0.0],
            rotation: p.quaternion(),
        }
    }
}

/// `tf2_msgs/msg/TFMessage`, every transform stamped `stamp`.
pub fn tf_message(buf: &mut Vec<u8>, stamp: Stamp, transforms: &[Transform]) {
    let mut w = Writer::new(buf);
    w.count(transforms.len());
    for t in transforms {
        header(&mut w, stamp, t.parent);
        w.string(&t.child);
        vector(&mut w, t.translation);
        for c in t.rotation {
            w.f64(c);
        }
    }
}

/// The marker types shoal draws (`visualization_msgs/msg/Marker` constants).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    /// `SPHERE` (an ellipsoid, scaled per axis).
    Sphere = 2,
    /// `LINE_LIST`: a segment per two points.
    LineList = 5,
}

/// One marker of a `visualization_msgs/msg/MarkerArray` (action `ADD`, no lifetime).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Its namespace.
    pub ns: &'static str,
    /// Its id within the namespace.
    pub id: i32,
    /// Its shape.
    pub shape: Shape,
    /// Its pose.
    pub pose: Planar,
    /// Its size per axis (a line list: x is the line width), m.
    pub scale: [f64; 3],
    /// Colour (r, g, b, a), 0..1.
    pub color: [f32; 4],
    /// A line list's points, (x, y) with z = 0.
    pub points: Vec<[f64; 2]>,
}

/// `visualization_msgs/msg/MarkerArray`, every marker in `frame` stamped `stamp`.
pub fn marker_array(buf: &mut Vec<u8>, stamp: Stamp, frame: &str, markers: &[Marker]) {
    let mut w = Writer::new(buf);
    w.count(markers.len());
    for m in markers {
        header(&mut w, stamp, frame);
        w.string(m.ns);
        w.i32(m.id);
        w.i32(m.shape as i32);
        w.i32(0); // ADD
        pose(&mut w, &m.pose);
        vector(&mut w, m.scale);
        for c in m.color {
            w.f32(c);
        }
        // lifetime: 0 (forever, until replaced)
        w.i32(0);
        w.u32(0);
        w.bool(false); // frame_locked
        w.count(m.points.len());
        for p in &m.points {
            vector(&mut w, [p[0], p[1], 0.0]);
        }
        w.count(0); // colors
        w.string(""); // texture_resource
        // texture: sensor_msgs/CompressedImage, empty
        header(&mut w, Stamp { sec: 0, nanosec: 0 }, "");
        w.string("");
        w.count(0);
        w.count(0); // uv_coordinates
        w.string(""); // text
        w.string(""); // mesh_resource
        w.string(""); // mesh_file.filename
        w.count(0); // mesh_file.data
        w.bool(false); // mesh_use_embedded_materials
    }
}

/// A `geometry_msgs/msg/WrenchStamped` as read.
#[derive(Debug, Clone, PartialEq)]
pub struct WrenchCommand {
    /// Its header's stamp.
    pub stamp: Stamp,
    /// Its header's frame.
    pub frame_id: String,
    /// Force (x, y, z), N.
    pub force: [f64; 3],
    /// Torque (x, y, z), N m.
    pub torque: [f64; 3],
}

/// Reads a `geometry_msgs/msg/WrenchStamped` (CDR, little endian).
pub fn decode_wrench_stamped(data: &[u8]) -> Result<WrenchCommand, CdrError> {
    let mut r = Reader::new(data)?;
    let sec = r.i32()?;
    let nanosec = r.u32()?;
    let frame_id = r.string()?.to_string();
    let mut v = [0.0; 6];
    for c in &mut v {
        *c = r.f64()?;
    }
    r.end()?;
    Ok(WrenchCommand {
        stamp: Stamp { sec, nanosec },
        frame_id,
        force: [v[0], v[1], v[2]],
        torque: [v[3], v[4], v[5]],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wrench_reads_back_and_stamps_convert() {
        let mut buf = Vec::new();
        let s = Stamp::of_ns(12_340_000_000);
        assert_eq!((s.sec, s.nanosec), (12, 340_000_000));
        assert_eq!(s.ns(), 12_340_000_000);
        wrench_stamped(&mut buf, s, "auv_2", [1.5, -2.0, 0.25]);
        let c = decode_wrench_stamped(&buf).unwrap();
        assert_eq!(c.stamp, s);
        assert_eq!(c.frame_id, "auv_2");
        assert_eq!(c.force, [1.5, -2.0, 0.0]);
        assert_eq!(c.torque, [0.0, 0.0, 0.25]);
        // Truncated anywhere: an error, never a panic.
        for n in 0..buf.len() {
            assert!(decode_wrench_stamped(&buf[..n]).is_err(), "{n}");
        }
        let q = Planar {
            x: 0.0,
            y: 0.0,
            psi: std::f64::consts::PI,
        }
        .quaternion();
        assert!((q[2] - 1.0).abs() < 1e-15 && q[3].abs() < 1e-15);
    }
}
