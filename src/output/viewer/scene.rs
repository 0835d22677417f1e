//! What the 3D panel draws (`/scene`, `foxglove.SceneUpdate`) and the frames it is drawn in
//! (`/tf`, `foxglove.FrameTransforms`).
//!
//! * Each vehicle is an ellipsoid with a heading arrow in its own frame `auv_<i>`, sized as a
//!   hull of the vehicle's mass ([`Hull::of_mass`]) and coloured as in the figures
//!   ([`crate::output::figures::chart::agent_color`]); the leader a grey sphere in frame `leader`. These
//!   move with their frames, so they are sent only every [`Scene::FULL_EVERY_S`] of simulated
//!   time (so that a viewer that joins late or seeks finds them).
//! * The formation's reference points η₀ + dᵢ (small spheres in the agent's colour) and the
//!   communication graph's links j → i of the step's epoch (one line each, from j to i,
//!   coloured by the age of the estimate i holds from j: grey when fresh, orange when older
//!   than one step, red when none has arrived) are in `world` and sent every scene step.
//! * On the shared medium, `/medium/scene` ([`Scene::medium`]): each transmission a
//!   translucent sphere of [`TX_DIAMETER_M`] in its node's colour at the node, for its airtime
//!   (`transmission/<node>/<k>`), and each fate decided a line from sender to receiver
//!   for [`FATE_SHOWN_S`] (`fate/<from>/<to>/<send step>`): green received, red lost to a
//!   collision, orange to half-duplex, grey to the SNR. Positions are the nodes' at the step
//!   it is logged in.

use foxglove::messages::{
    ArrowPrimitive, Color, Duration, FrameTransform, LinePrimitive, Point3, Pose, Quaternion,
    SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3, line_primitive,
};

use crate::output::figures::chart::agent_color;

/// Density of sea water, kg/m³: a hull displaces its own mass.
const RHO_KG_M3: f64 = 1025.0;
/// Length over diameter of the drawn hull (a torpedo-shaped AUV).
const SLENDERNESS: f64 = 7.0;

/// A vehicle's drawn hull: a prolate ellipsoid, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hull {
    /// Length along the vehicle's x (surge) axis, m.
    pub length_m: f64,
    /// Diameter, m.
    pub diameter_m: f64,
}

impl Hull {
    /// The ellipsoid of length/diameter 7 that displaces `mass_kg` of sea water
    /// (V = π/6 · L · D²): a 25 kg vehicle is 1.3 m long.
    pub fn of_mass(mass_kg: f64) -> Self {
        let v = mass_kg / RHO_KG_M3;
        let length_m = libm::cbrt(6.0 * SLENDERNESS * SLENDERNESS * v / std::f64::consts::PI);
        Self {
            length_m,
            diameter_m: length_m / SLENDERNESS,
        }
    }
}

/// Rotation by ψ about the frame's z axis.
pub fn yaw(psi: f64) -> Quaternion {
    let (s, c) = libm::sincos(psi / 2.0);
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

/// The planar pose (x, y, ψ) in its frame.
pub fn pose(x: f64, y: f64, psi: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x, y, z: 0.0 }),
        orientation: Some(yaw(psi)),
    }
}

/// The transform of frame `child` at (x, y, ψ) in `parent`.
pub fn transform(
    ts: Timestamp,
    parent: &str,
    child: &str,
    x: f64,
    y: f64,
    psi: f64,
) -> FrameTransform {
    FrameTransform {
        timestamp: Some(ts),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x, y, z: 0.0 }),
        rotation: Some(yaw(psi)),
    }
}

/// The fixed transform `enu` → `world`: shoal's earth frame is Fossen's NED (x north, y east,
/// z down); the viewers assume z up, so `enu` (x east, y north, z up) is the root and
/// `world` sits in it rotated by π about (1, 1, 0)/√2.
pub fn enu_to_world(ts: Timestamp) -> FrameTransform {
    let h = std::f64::consts::FRAC_1_SQRT_2;
    FrameTransform {
        timestamp: Some(ts),
        parent_frame_id: "enu".into(),
        child_frame_id: "world".into(),
        translation: Some(Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        }),
        rotation: Some(Quaternion {
            x: h,
            y: h,
            z: 0.0,
            w: 0.0,
        }),
    }
}

/// An agent's colour, as in the figures.
pub fn colour(i: u32, a: f64) -> Color {
    let c = agent_color(i);
    Color {
        r: f64::from(c.0) / 255.0,
        g: f64::from(c.1) / 255.0,
        b: f64::from(c.2) / 255.0,
        a,
    }
}

fn rgb(r: f64, g: f64, b: f64) -> Color {
    Color { r, g, b, a: 1.0 }
}

/// A scene entity's lifetime, s: 0, which Foxglove reads as until it is replaced or deleted.
const ENTITY_LIFETIME_S: i32 = 0;

/// The drawn size of a transmitting modem, m.
pub const TX_DIAMETER_M: f64 = 4.0;

/// How long a fate's line is shown, s of simulated time.
pub const FATE_SHOWN_S: f64 = 1.0;

/// `s` seconds as a lifetime (at least 1 ns: 0 would be for ever).
fn lifetime(s: f64) -> Duration {
    let ns = libm::ceil(s.max(0.0) * 1e9).max(1.0) as u64;
    Duration::new(
        (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
        (ns % 1_000_000_000) as u32,
    )
}

/// A fate's colour.
fn fate_colour(f: crate::world::medium::Fate) -> Color {
    use crate::world::medium::{Fate, Loss};
    match f {
        Fate::Arrives(_) => rgb(0.1, 0.65, 0.2),
        Fate::Lost(Loss::Collision) => rgb(0.85, 0.1, 0.1),
        Fate::Lost(Loss::HalfDuplex) => rgb(1.0, 0.55, 0.0),
        Fate::Lost(Loss::Snr) => rgb(0.5, 0.5, 0.5),
    }
}

/// The scene of one run: hull sizes and reference offsets, from which each step's update is
/// built.
#[derive(Debug, Clone)]
pub struct Scene {
    hulls: Vec<Hull>,
    dt: f64,
}

impl Scene {
    /// How often the vehicles and the leader are sent again, s of simulated time.
    pub const FULL_EVERY_S: f64 = 1.0;

    /// The scene of vehicles with these hulls (index i − 1), step `dt` s.
    pub fn new(hulls: Vec<Hull>, dt: f64) -> Self {
        Self { hulls, dt }
    }

    fn entity(ts: Timestamp, frame: &str, id: &str) -> SceneEntity {
        SceneEntity {
            timestamp: Some(ts),
            frame_id: frame.into(),
            id: id.into(),
            lifetime: Some(Duration::new(ENTITY_LIFETIME_S, 0)),
            frame_locked: true,
            ..Default::default()
        }
    }

    /// The vehicles and the leader, each in its own frame.
    fn bodies(&self, ts: Timestamp) -> Vec<SceneEntity> {
        let mut out = Vec::with_capacity(self.hulls.len() + 1);
        for (idx, h) in self.hulls.iter().enumerate() {
            let i = idx as u32 + 1;
            let mut e = Self::entity(ts, &format!("auv_{i}"), &format!("auv_{i}"));
            e.spheres.push(SpherePrimitive {
                pose: Some(pose(0.0, 0.0, 0.0)),
                size: Some(Vector3 {
                    x: h.length_m,
                    y: h.diameter_m,
                    z: h.diameter_m,
                }),
                color: Some(colour(i, 1.0)),
            });
            e.arrows.push(ArrowPrimitive {
                pose: Some(pose(0.0, 0.0, 0.0)),
                shaft_length: 0.6 * h.length_m,
                shaft_diameter: 0.25 * h.diameter_m,
                head_length: 0.3 * h.length_m,
                head_diameter: 0.8 * h.diameter_m,
                color: Some(colour(i, 1.0)),
            });
            e.texts.push(TextPrimitive {
                pose: Some(Pose {
                    position: Some(Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: -2.0 * h.diameter_m,
                    }),
                    orientation: Some(yaw(0.0)),
                }),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(colour(i, 1.0)),
                text: format!("{i}"),
            });
            out.push(e);
        }
        let mut leader = Self::entity(ts, "leader", "leader");
        let d = self.hulls.first().map_or(1.0, |h| h.length_m);
        leader.spheres.push(SpherePrimitive {
            pose: Some(pose(0.0, 0.0, 0.0)),
            size: Some(Vector3 { x: d, y: d, z: d }),
            color: Some(Color {
                r: 0.2,
                g: 0.2,
                b: 0.2,
                a: 0.8,
            }),
        });
        leader.texts.push(TextPrimitive {
            pose: Some(pose(0.0, 0.0, 0.0)),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(rgb(0.2, 0.2, 0.2)),
            text: "leader".into(),
        });
        out.push(leader);
        out
    }

    /// The update of step k: the references `refs` (index i − 1, (x, y) in `world`) and the
    /// links (j → i with the age of i's estimate from j, s; j = 0 the leader) between
    /// `positions` (index = node, 0 the leader); the vehicles too when `full`.
    pub fn update(
        &self,
        ts: Timestamp,
        full: bool,
        refs: &[[f64; 2]],
        positions: &[[f64; 2]],
        links: &[(u32, u32, f64)],
    ) -> SceneUpdate {
        let mut entities = if full { self.bodies(ts) } else { Vec::new() };
        let mut r = Self::entity(ts, "world", "references");
        r.frame_locked = false;
        for (idx, p) in refs.iter().enumerate() {
            let d = 0.5 * self.hulls[idx].length_m;
            r.spheres.push(SpherePrimitive {
                pose: Some(pose(p[0], p[1], 0.0)),
                size: Some(Vector3 { x: d, y: d, z: d }),
                color: Some(colour(idx as u32 + 1, 0.45)),
            });
        }
        entities.push(r);
        let mut g = Self::entity(ts, "world", "graph");
        g.frame_locked = false;
        let mut line = LinePrimitive {
            r#type: line_primitive::Type::LineList as i32,
            pose: Some(pose(0.0, 0.0, 0.0)),
            thickness: 2.0,
            scale_invariant: true,
            ..Default::default()
        };
        for &(j, i, age) in links {
            let c = if age <= self.dt * (1.0 + 1e-9) {
                rgb(0.55, 0.55, 0.55)
            } else if age.is_finite() {
                rgb(1.0, 0.55, 0.0)
            } else {
                rgb(0.85, 0.1, 0.1)
            };
            for n in [j as usize, i as usize] {
                line.points.push(Point3 {
                    x: positions[n][0],
                    y: positions[n][1],
                    z: 0.0,
                });
                line.colors.push(c);
            }
        }
        g.lines.push(line);
        entities.push(g);
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }

    /// The shared medium at step k (module docs): the transmissions that started in it and
    /// the fates decided after it, between `positions` (index = node, 0 the leader).
    pub fn medium(
        &self,
        ts: Timestamp,
        k: u64,
        positions: &[[f64; 2]],
        transmissions: &[crate::world::medium::Transmission],
        decisions: &[crate::world::medium::Decision],
    ) -> SceneUpdate {
        let at = |n: u32| {
            let p = positions[n as usize];
            Point3 {
                x: p[0],
                y: p[1],
                z: 0.0,
            }
        };
        let mut entities = Vec::with_capacity(transmissions.len() + decisions.len());
        for t in transmissions {
            let mut e = Self::entity(ts, "world", &format!("transmission/{}/{k}", t.node));
            e.frame_locked = false;
            e.lifetime = Some(lifetime(t.airtime_s.max(self.dt)));
            let p = at(t.node);
            e.spheres.push(SpherePrimitive {
                pose: Some(pose(p.x, p.y, 0.0)),
                size: Some(Vector3 {
                    x: TX_DIAMETER_M,
                    y: TX_DIAMETER_M,
                    z: TX_DIAMETER_M,
                }),
                color: Some(if t.node == 0 {
                    Color {
                        r: 0.2,
                        g: 0.2,
                        b: 0.2,
                        a: 0.35,
                    }
                } else {
                    colour(t.node, 0.35)
                }),
            });
            entities.push(e);
        }
        for d in decisions {
            let id = format!("fate/{}/{}/{}", d.from, d.to, d.step);
            let mut e = Self::entity(ts, "world", &id);
            e.frame_locked = false;
            e.lifetime = Some(lifetime(FATE_SHOWN_S));
            e.lines.push(LinePrimitive {
                r#type: line_primitive::Type::LineList as i32,
                pose: Some(pose(0.0, 0.0, 0.0)),
                thickness: 3.0,
                scale_invariant: true,
                points: vec![at(d.from), at(d.to)],
                color: Some(fate_colour(d.fate)),
                ..Default::default()
            });
            entities.push(e);
        }
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hull_displaces_its_mass() {
        let h = Hull::of_mass(25.0);
        let v = std::f64::consts::PI / 6.0 * h.length_m * h.diameter_m * h.diameter_m;
        assert!((v * RHO_KG_M3 - 25.0).abs() < 1e-9);
        assert!((h.length_m / h.diameter_m - SLENDERNESS).abs() < 1e-12);
        assert!(Hull::of_mass(200.0).length_m > h.length_m);
    }

    /// The `enu` → `world` rotation takes NED's north to ENU's y, east to x, down to −z.
    #[test]
    fn world_is_ned_inside_enu() {
        let q = enu_to_world(Timestamp::new(0, 0)).rotation.unwrap();
        let rot = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            q.w, q.x, q.y, q.z,
        ));
        let map = |v: [f64; 3]| rot * nalgebra::Vector3::from(v);
        assert!((map([1.0, 0.0, 0.0]) - nalgebra::Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        assert!((map([0.0, 1.0, 0.0]) - nalgebra::Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((map([0.0, 0.0, 1.0]) - nalgebra::Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }

    #[test]
    fn links_are_lines_between_the_nodes_coloured_by_age() {
        let s = Scene::new(vec![Hull::of_mass(25.0); 2], 0.02);
        let pos = [[0.0, 0.0], [1.0, 2.0], [3.0, 4.0]];
        let u = s.update(
            Timestamp::new(0, 0),
            false,
            &[[5.0, 5.0], [6.0, 6.0]],
            &pos,
            &[(0, 1, 0.02), (1, 2, 0.1), (2, 1, f64::INFINITY)],
        );
        assert_eq!(u.entities.len(), 2);
        let line = &u.entities[1].lines[0];
        let pts: Vec<(f64, f64)> = line.points.iter().map(|p| (p.x, p.y)).collect();
        assert_eq!(
            pts,
            vec![
                (0.0, 0.0),
                (1.0, 2.0),
                (1.0, 2.0),
                (3.0, 4.0),
                (3.0, 4.0),
                (1.0, 2.0)
            ]
        );
        let reds: Vec<f64> = line.colors.iter().step_by(2).map(|c| c.r).collect();
        assert_eq!(reds, vec![0.55, 1.0, 0.85]);
        assert_eq!(u.entities[0].spheres.len(), 2);
        let full = s.update(Timestamp::new(0, 0), true, &[[0.0; 2]; 2], &pos, &[]);
        assert_eq!(full.entities.len(), 2 + 3);
    }
}
