//! `figures/formation.gif`: the vehicles moving in the plane, drawn from a run directory's
//! files (`telemetry.csv`, `resolved.toml`) like the other figures, by every run that writes
//! figures and by `supervisor plot`.
//!
//! **Frames.** With n the number of recorded rows (the rows of `telemetry.csv` per agent, the
//! fewest of any agent), the GIF has F = min([`FRAMES`], n) frames of [`FRAME_DELAY_MS`] ms
//! each, looping: 150 frames, 15 s, for any run with at least 150 rows (≈ 3 s of telemetry
//! at the default 20 ms interval), fewer only for shorter records. Frame f shows row
//! r_f = round(f·(n − 1)/(F − 1)) (r₀ = 0 when F = 1): the first and the last recorded row and
//! evenly spaced rows between them. [`frame_rows`] is the rule.
//!
//! **Each frame**, [`SIZE`] pixels, in the axes of Fig. 6 (`formation`: x, north, to the
//! right, y, east, up), with the same limits in every frame: a square around the extent of
//! every agent's path, the leader's and the references', [`MARGIN`] of its side wider on
//! each side, widened along the longer side of the plotting area so that both axes have one
//! scale (a hull's heading on the picture is its heading in the plane):
//! - every agent as a hull (a pointed outline [`HULL_FRACTION`] of the axis span long, not to
//!   scale) pointing along its heading ψ, i.e. along (cos ψ, sin ψ) in the plane, filled with
//!   [`agent_color`]; the leader as a black hull along ψ₀;
//! - a trail: each vehicle's path over the last [`TRAIL_S`] s of simulated time;
//! - each agent's reference point η₀ + dᵢ (the leader's position plus the agent's offset): a
//!   ring in the agent's colour;
//! - the communication graph: every edge j → i (agent i hears node j) as a grey line from
//!   vehicle j (the leader for j = 0) to vehicle i with an arrowhead at i; for a switching
//!   graph the edges of the epoch active at the frame's time (the last epoch of
//!   `resolved.toml` with `from_s` ≤ t), as the run used them ([`edges_at`]);
//! - the simulated time of the frame.
//!
//! **Drawing and encoding.** plotters draws the title, axes and grid once and, per frame, what
//! moves over a copy of them; [`encoding`] codes each frame as the pixels that changed since
//! the last (plotters' own GIF backend quantises every whole frame with NeuQuant: ≈ 140 ms a
//! frame, 21 s and 5 MB for the default run); the `gif` crate LZW-codes and writes them on a
//! second thread while the next frames are drawn. The same files give the same bytes.

pub mod encoding;

use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};

use plotters::backend::BGRXPixel;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::FigureError;
use super::chart::agent_color;
use super::image::install_font;
use super::run_dir::RunDir;
use super::ticks::tick;
use crate::world::topology::{Edge, TopologyFile};

/// Frames of an animation whose run recorded at least that many rows.
pub const FRAMES: usize = 150;

/// How long each frame is shown, ms (GIF delays are in hundredths of a second).
pub const FRAME_DELAY_MS: u32 = 100;

/// Width and height of the GIF, pixels.
pub const SIZE: (u32, u32) = (640, 640);

/// How much of each path the trail shows, simulated seconds.
pub const TRAIL_S: f64 = 3.0;

/// The margin around the paths, as a fraction of their span.
pub const MARGIN: f64 = 0.06;

/// A hull's length, as a fraction of the axis span.
pub const HULL_FRACTION: f64 = 1.0 / 28.0;

/// Points kept of each trail.
const TRAIL_POINTS: usize = 60;

/// The rows shown by the frames of an animation of `rows` recorded rows (the module's rule).
pub fn frame_rows(rows: usize) -> Vec<usize> {
    let frames = FRAMES.min(rows);
    match frames {
        0 => Vec::new(),
        1 => vec![0],
        f => (0..f)
            .map(|k| ((k * (rows - 1)) as f64 / (f - 1) as f64).round() as usize)
            .collect(),
    }
}

/// The edges of `topology` in force at time `t`: its only edge list, or for a switching graph
/// the epoch with the largest `from_s` ≤ t (the first epoch before it starts).
pub fn edges_at(topology: &TopologyFile, t: f64) -> &[Edge] {
    if topology.epochs.is_empty() {
        return &topology.edges;
    }
    // `from_s` are whole steps; a frame at an epoch's start belongs to that epoch.
    let eps = 1e-9 * t.abs().max(1.0);
    topology
        .epochs
        .iter()
        .rev()
        .find(|e| e.from_s <= t + eps)
        .unwrap_or(&topology.epochs[0])
        .edges
        .as_slice()
}

/// One vehicle's recorded pose: x, y, ψ per row.
struct Track<'a> {
    x: &'a [f64],
    y: &'a [f64],
    psi: &'a [f64],
}

impl Track<'_> {
    fn at(&self, r: usize) -> (f64, f64) {
        (self.x[r], self.y[r])
    }
}

/// The hull of a vehicle at (x, y) heading ψ, `len` long: nose, shoulders, stern, in the
/// plane's coordinates (body x along (cos ψ, sin ψ), body y along (−sin ψ, cos ψ)).
fn hull(x: f64, y: f64, psi: f64, len: f64) -> Vec<(f64, f64)> {
    let (s, c) = libm::sincos(psi);
    let (l, b) = (len / 2.0, len / 6.0);
    [
        (l, 0.0),
        (0.2 * l, b),
        (-l, 0.8 * b),
        (-l, -0.8 * b),
        (0.2 * l, -b),
    ]
    .iter()
    .map(|&(bx, by)| (x + c * bx - s * by, y + s * bx + c * by))
    .collect()
}

/// Draws `run`'s animation as `dir/formation.gif`; returns its path.
pub fn animate(run: &RunDir, dir: &Path) -> Result<PathBuf, FigureError> {
    install_font();
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Read {
        file: dir.to_path_buf(),
        source,
    })?;
    let file = dir.join("formation.gif");
    let err = |why: String| FigureError::Draw {
        file: file.clone(),
        why,
    };
    let scene = Scene::of(run).map_err(err)?;
    let out = std::fs::File::create(&file).map_err(|e| err(e.to_string()))?;
    scene.write(std::io::BufWriter::new(out)).map_err(err)?;
    Ok(file)
}

/// Frames are drawn in BGRX: four bytes a pixel, read as one u32.
type Backend<'b> = BitMapBackend<'b, BGRXPixel>;

type Chart<'a, 'b> = ChartContext<'a, Backend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Bytes of one frame.
const FRAME_BYTES: usize = 4 * (SIZE.0 * SIZE.1) as usize;

fn backend(buffer: &mut [u8]) -> Result<Backend<'_>, String> {
    BitMapBackend::with_buffer_and_format(buffer, SIZE).map_err(|e| e.to_string())
}

/// The recorded poses the frames show: every agent's and the leader's, over the rows every
/// one of them has.
struct Poses<'a> {
    time: &'a [f64],
    agents: Vec<u32>,
    tracks: Vec<Track<'a>>,
    leader: Track<'a>,
    /// dᵢ in the plane, per agent.
    offsets: Vec<(f64, f64)>,
    /// Rows every agent has.
    rows: usize,
}

impl<'a> Poses<'a> {
    /// The poses in `run`'s telemetry: an error if no row holds every one.
    fn of(run: &'a RunDir) -> Result<Self, String> {
        let t = &run.telemetry;
        let agents = run.agents();
        let first = agents[0];
        let time = t.col(first, "t_s");
        let pose = |i: u32, pre: &str| Track {
            x: t.col(i, &format!("{pre}x_m")),
            y: t.col(i, &format!("{pre}y_m")),
            psi: t.col(i, &format!("{pre}psi_rad")),
        };
        let tracks: Vec<Track> = agents.iter().map(|&i| pose(i, "")).collect();
        let leader = pose(first, "leader_");
        let offsets: Vec<(f64, f64)> = agents
            .iter()
            .map(|&i| {
                run.resolved
                    .scenario
                    .vehicle(i)
                    .map_or((0.0, 0.0), |v| (v.offset[0], v.offset[1]))
            })
            .collect();
        let rows = tracks
            .iter()
            .chain([&leader])
            .map(|k| k.x.len().min(k.y.len()).min(k.psi.len()))
            .chain([time.len()])
            .min()
            .unwrap_or(0);
        if rows == 0 {
            return Err(
                "telemetry.csv has no complete pose rows (t_s, x_m, y_m, psi_rad, leader_x_m, \
                 leader_y_m, leader_psi_rad)"
                    .into(),
            );
        }
        Ok(Self {
            time,
            agents,
            tracks,
            leader,
            offsets,
            rows,
        })
    }

    /// The extent of every path, the leader's and the references': (x range, y range).
    fn extent(&self) -> Result<(Range<f64>, Range<f64>), String> {
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let mut extend = |(x, y): (f64, f64)| {
            if x.is_finite() && y.is_finite() {
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
        };
        for r in 0..self.rows {
            let (lx, ly) = self.leader.at(r);
            extend((lx, ly));
            for (k, d) in self.tracks.iter().zip(&self.offsets) {
                extend(k.at(r));
                extend((lx + d.0, ly + d.1));
            }
        }
        if !x0.is_finite() {
            return Err("telemetry.csv has no finite position".into());
        }
        Ok((x0..x1, y0..y1))
    }

    /// Rows in a trail of [`TRAIL_S`] s.
    fn trail_rows(&self) -> usize {
        let (time, rows) = (self.time, self.rows);
        let dt = match rows {
            1 => 1.0,
            _ => (time[rows - 1] - time[0]) / (rows - 1) as f64,
        };
        match dt > 0.0 {
            true => (TRAIL_S / dt).round().max(1.0) as usize,
            false => 1,
        }
    }

    /// Decimals of the time stamp, enough to tell two frames apart.
    fn decimals(&self) -> usize {
        let (time, rows) = (self.time, self.rows);
        let spacing = match frame_rows(rows).len() {
            0 | 1 => 1.0,
            f => (time[rows - 1] - time[0]) / (f - 1) as f64,
        };
        match spacing {
            s if s >= 0.1 => 1,
            s if s >= 0.01 => 2,
            _ => 3,
        }
    }
}

/// The axis limits of frames showing `extent` (x, y), `span` its longer side: a square
/// [`MARGIN`] wider on each side, widened along the longer side of the plotting area so that
/// both axes have one scale; `scratch` ([`FRAME_BYTES`]) is drawn on to measure that area.
fn limits(
    (x, y): &(Range<f64>, Range<f64>),
    span: f64,
    scratch: &mut [u8],
) -> Result<(Range<f64>, Range<f64>), String> {
    let half = span * (0.5 + MARGIN);
    let (cx, cy) = ((x.start + x.end) / 2.0, (y.start + y.end) / 2.0);
    let (w, h) = {
        let root = backend(scratch)?.into_drawing_area();
        chart(&root, 0.0..1.0, 0.0..1.0)?
            .plotting_area()
            .dim_in_pixel()
    };
    let (w, h) = (f64::from(w.max(1)), f64::from(h.max(1)));
    let (hx, hy) = if w >= h {
        (half * w / h, half)
    } else {
        (half, half * h / w)
    };
    Ok(((cx - hx)..(cx + hx), (cy - hy)..(cy + hy)))
}

/// Draws what every frame shares (the title, the axes, the grid) with limits `x`, `y` into
/// `pixels` ([`FRAME_BYTES`]); returns the plotting area on the picture, pixels.
fn background(
    pixels: &mut [u8],
    x: &Range<f64>,
    y: &Range<f64>,
) -> Result<(Range<i32>, Range<i32>), String> {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let root = backend(pixels)?.into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let mut chart = chart(&root, x.clone(), y.clone())?;
    let plot = chart.plotting_area().get_pixel_range();
    chart
        .configure_mesh()
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .x_desc("x (m), north")
        .y_desc("y (m), east")
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(244, 244, 244))
        .max_light_lines(1)
        .draw()
        .map_err(e)?;
    root.present().map_err(e)?;
    Ok(plot)
}

/// A frame's plotting area in the plane's coordinates (m).
type Plane<'b> = DrawingArea<Backend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What the frames are drawn from.
struct Scene<'a> {
    poses: Poses<'a>,
    topology: &'a TopologyFile,
    /// Fixed axis limits, one scale on both.
    x: Range<f64>,
    y: Range<f64>,
    /// The plotting area on the picture, pixels: x from left to right, y from top to bottom.
    plot: (Range<i32>, Range<i32>),
    /// What every frame shares (the title, the axes, the grid), drawn once.
    background: Vec<u8>,
    /// A hull's length, m.
    hull_m: f64,
    /// Rows in a trail.
    trail_rows: usize,
    /// Decimals of the time stamp.
    decimals: usize,
}

impl<'a> Scene<'a> {
    /// The scene of `run`'s animation, its background drawn.
    fn of(run: &'a RunDir) -> Result<Self, String> {
        let poses = Poses::of(run)?;
        let extent = poses.extent()?;
        let (ex, ey) = &extent;
        let span = (ex.end - ex.start).max(ey.end - ey.start).max(1.0);
        let mut pixels = vec![0u8; FRAME_BYTES];
        let (x, y) = limits(&extent, span, &mut pixels)?;
        let plot = background(&mut pixels, &x, &y)?;
        Ok(Self {
            topology: &run.resolved.topology,
            x,
            y,
            plot,
            background: pixels,
            hull_m: span * HULL_FRACTION,
            trail_rows: poses.trail_rows(),
            decimals: poses.decimals(),
            poses,
        })
    }

    /// Draws every frame and writes the GIF to `out`: frames are drawn and compared here,
    /// LZW-coded (by the `gif` crate) and written on a second thread.
    fn write<W: Write + Send>(&self, out: W) -> Result<(), String> {
        let size = (SIZE.0 as u16, SIZE.1 as u16);
        let mut encoder = gif::Encoder::new(out, size.0, size.1, &[]).map_err(|e| e.to_string())?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| e.to_string())?;
        let mut differ = encoding::Differ::new(size, (FRAME_DELAY_MS / 10) as u16);
        let mut pixels = vec![0u8; FRAME_BYTES];
        std::thread::scope(|s| {
            let (tx, rx) = std::sync::mpsc::sync_channel::<gif::Frame<'static>>(4);
            let writer = s.spawn(move || -> Result<(), String> {
                for frame in rx {
                    encoder.write_frame(&frame).map_err(|e| e.to_string())?;
                }
                encoder
                    .into_inner()
                    .and_then(|mut w| w.flush())
                    .map_err(|e| e.to_string())
            });
            let drawn = (|| {
                for r in frame_rows(self.poses.rows) {
                    self.draw(r, &mut pixels)?;
                    if tx.send(differ.frame(&pixels)).is_err() {
                        break; // the writer failed: its error is the one to report
                    }
                }
                Ok::<(), String>(())
            })();
            drop(tx);
            let written = writer
                .join()
                .unwrap_or_else(|_| Err("the GIF writer panicked".into()));
            drawn.and(written)
        })
    }

    /// Draws the frame of row `r` into `pixels` (BGRX, [`FRAME_BYTES`]): the background,
    /// then what moves, in the background's coordinates.
    fn draw(&self, r: usize, pixels: &mut [u8]) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        pixels.copy_from_slice(&self.background);
        let root = backend(pixels)?.into_drawing_area();
        // As plotters' ChartBuilder maps them: the last pixel row and column inclusive, y up.
        let (px, py) = &self.plot;
        let plane = root.apply_coord_spec(Cartesian2d::<RangedCoordf64, RangedCoordf64>::new(
            self.x.clone(),
            self.y.clone(),
            (px.start..px.end - 1, py.end - 1..py.start),
        ));
        self.trails(&plane, r)?;
        self.edges(&plane, r)?;
        self.vehicles(&plane, r)?;
        root.draw(&Text::new(
            format!("t = {:.*} s", self.decimals, self.poses.time[r]),
            (px.start + 8, py.start + 6),
            ("sans-serif", 16),
        ))
        .map_err(e)?;
        root.present().map_err(e)
    }

    /// Every vehicle's trail up to row `r`, under everything else.
    fn trails(&self, plane: &Plane, r: usize) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let p = &self.poses;
        let from = r.saturating_sub(self.trail_rows);
        let stride = (r - from).div_ceil(TRAIL_POINTS).max(1);
        let trail = |k: &Track| -> Vec<(f64, f64)> {
            (from..r)
                .step_by(stride)
                .chain([r])
                .map(|q| k.at(q))
                .collect()
        };
        for (k, &i) in p.tracks.iter().zip(&p.agents) {
            plane
                .draw(&PathElement::new(
                    trail(k),
                    agent_color(i).mix(0.45).stroke_width(2),
                ))
                .map_err(e)?;
        }
        plane
            .draw(&PathElement::new(
                trail(&p.leader),
                BLACK.mix(0.35).stroke_width(2),
            ))
            .map_err(e)
    }

    /// The graph's edges at row `r`'s time, as arrows j → i.
    fn edges(&self, plane: &Plane, r: usize) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let p = &self.poses;
        let at = |j: u32| -> Option<(f64, f64)> {
            match j {
                0 => Some(p.leader.at(r)),
                _ => Some(p.tracks[p.agents.iter().position(|&i| i == j)?].at(r)),
            }
        };
        let len = self.hull_m;
        let grey = RGBColor(150, 150, 150);
        for edge in edges_at(self.topology, p.time[r]) {
            let (Some(a), Some(b)) = (at(edge.from), at(edge.to)) else {
                continue;
            };
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let d = libm::hypot(dx, dy);
            if d.is_nan() || d <= 1.2 * len {
                continue; // too close to draw an arrow between them
            }
            let (ux, uy) = (dx / d, dy / d);
            // The tip stops short of the receiver's hull.
            let tip = (b.0 - ux * 0.6 * len, b.1 - uy * 0.6 * len);
            let base = (tip.0 - ux * 0.5 * len, tip.1 - uy * 0.5 * len);
            let wing = 0.22 * len;
            let head = vec![
                tip,
                (base.0 - uy * wing, base.1 + ux * wing),
                (base.0 + uy * wing, base.1 - ux * wing),
            ];
            plane
                .draw(&PathElement::new(vec![a, tip], grey.stroke_width(1)))
                .map_err(e)?;
            plane.draw(&Polygon::new(head, grey.filled())).map_err(e)?;
        }
        Ok(())
    }

    /// The references at row `r`, then the hulls on top, the leader last.
    fn vehicles(&self, plane: &Plane, r: usize) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<_>| e.to_string();
        let p = &self.poses;
        let (lx, ly) = p.leader.at(r);
        for (d, &i) in p.offsets.iter().zip(&p.agents) {
            plane
                .draw(&Circle::new(
                    (lx + d.0, ly + d.1),
                    5,
                    agent_color(i).stroke_width(2),
                ))
                .map_err(e)?;
        }
        let hulls = p
            .tracks
            .iter()
            .zip(&p.agents)
            .map(|(k, &i)| (k, agent_color(i)))
            .chain([(&p.leader, BLACK)]);
        for (k, color) in hulls {
            let shape = hull(k.x[r], k.y[r], k.psi[r], self.hull_m);
            let mut outline = shape.clone();
            outline.push(shape[0]);
            plane
                .draw(&Polygon::new(shape, color.filled()))
                .map_err(e)?;
            plane
                .draw(&PathElement::new(outline, BLACK.stroke_width(1)))
                .map_err(e)?;
        }
        Ok(())
    }
}

/// The chart every frame is drawn on (and whose plotting area fixes the scale).
fn chart<'a, 'b>(
    root: &'a DrawingArea<Backend<'b>, Shift>,
    x: Range<f64>,
    y: Range<f64>,
) -> Result<Chart<'a, 'b>, String> {
    ChartBuilder::on(root)
        .caption(
            "Formation: agents in their figure colours, leader black, ○ η₀ + dᵢ, → edges",
            ("sans-serif", 15),
        )
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x, y)
        .map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::faults::Faults;
    use crate::config::plan::Resolved;
    use crate::config::scenario::Scenario;
    use crate::model::controller::Mode;
    use crate::output::figures::csv::CsvTable;
    use crate::world::topology::Topology;

    /// A run of the paper's five vehicles with `rows` rows at 20 ms: the leader on its
    /// circle, every agent closing in on its reference from 10 m away.
    fn synthetic(dir: &Path, rows: usize, topology: &Topology) -> RunDir {
        let scenario = Scenario::paper();
        let mut csv =
            String::from("t_s,agent,x_m,y_m,psi_rad,leader_x_m,leader_y_m,leader_psi_rad\n");
        for k in 0..rows {
            let t = k as f64 * 0.02;
            // From (57.4, 55.7) m at t = 0: the upper right of the picture.
            let (lx, ly, lpsi) = (
                80.0 * libm::sin(t + 0.8),
                80.0 * libm::cos(t + 0.8),
                1.4 * libm::sin(t),
            );
            for v in &scenario.vehicles {
                let e = 10.0 * libm::exp(-t);
                let (x, y) = (lx + v.offset[0] + e, ly + v.offset[1] - e);
                csv.push_str(&format!(
                    "{t},{},{x},{y},{},{lx},{ly},{lpsi}\n",
                    v.id,
                    lpsi + 0.1 * f64::from(v.id)
                ));
            }
        }
        let file = dir.join("telemetry.csv");
        RunDir {
            dir: dir.to_path_buf(),
            resolved: Resolved {
                mode: Mode::Learn,
                scenario_source: "paper".into(),
                topology_source: "test".into(),
                scenario,
                topology: topology.file().clone(),
                faults: Faults::default(),
                fleet: None,
                start: None,
                law: None,
            },
            summary: None,
            telemetry: CsvTable::parse(&csv, &file).unwrap(),
            weights_sample: None,
            links: None,
        }
    }

    /// (width, height, and per frame its delay in hundredths of a second, its rectangle
    /// and the picture after it: the frames composed as a viewer does, RGB).
    type Decoded = (u16, u16, Vec<(u16, [u16; 4], Vec<u8>)>);

    fn decode(file: &Path) -> Decoded {
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut d = options
            .read_info(std::fs::File::open(file).unwrap())
            .unwrap();
        let (w, h) = (d.width(), d.height());
        let mut canvas = vec![0u8; 3 * usize::from(w) * usize::from(h)];
        let mut frames = Vec::new();
        while let Some(f) = d.read_next_frame().unwrap() {
            assert_eq!(f.dispose, gif::DisposalMethod::Keep);
            let rect = [f.left, f.top, f.width, f.height];
            for y in 0..usize::from(f.height) {
                for x in 0..usize::from(f.width) {
                    let p = &f.buffer[4 * (y * usize::from(f.width) + x)..][..4];
                    if p[3] != 0 {
                        let at = y + usize::from(f.top);
                        let i = 3 * (at * usize::from(w) + x + usize::from(f.left));
                        canvas[i..i + 3].copy_from_slice(&p[..3]);
                    }
                }
            }
            frames.push((f.delay, rect, canvas.clone()));
        }
        (w, h, frames)
    }

    #[test]
    fn the_frame_rule_spans_the_record_evenly() {
        assert!(frame_rows(0).is_empty());
        assert_eq!(frame_rows(1), vec![0]);
        assert_eq!(frame_rows(3), vec![0, 1, 2]);
        for rows in [2, 149, 150, 151, 15_001] {
            let r = frame_rows(rows);
            assert_eq!(r.len(), rows.min(FRAMES), "{rows}");
            assert_eq!((r[0], *r.last().unwrap()), (0, rows - 1));
            assert!(r.windows(2).all(|w| w[0] < w[1]), "{rows}: {r:?}");
            // Evenly: the gaps differ by at most one row.
            let gaps: Vec<usize> = r.windows(2).map(|w| w[1] - w[0]).collect();
            let (lo, hi) = (gaps.iter().min().unwrap(), gaps.iter().max().unwrap());
            assert!(hi - lo <= 1, "{rows}: gaps {lo}..{hi}");
        }
    }

    #[test]
    fn a_switching_graph_draws_the_epoch_of_the_frame() {
        let s = Topology::load(Path::new("topologies/switching.toml")).unwrap();
        let f = s.file();
        assert_eq!(f.epochs.len(), 3);
        for (t, epoch) in [
            (0.0, 0),
            (9.98, 0),
            (10.0, 1),
            (11.5, 1),
            (12.0, 2),
            (300.0, 2),
        ] {
            assert_eq!(edges_at(f, t), f.epochs[epoch].edges.as_slice(), "t = {t}");
        }
        let ring = Topology::ring(5);
        assert_eq!(edges_at(ring.file(), 7.0), ring.file().edges.as_slice());
        assert_eq!(ring.file().edges.len(), 6);
    }

    /// x north to the right, y east up: in the first frame (`picture`, RGB, `w` pixels
    /// wide) each agent's colour is on the side of the plotting area's middle where its
    /// position is.
    fn agents_are_where_they_are(run: &RunDir, scene: &Scene, w: u16, picture: &[u8]) {
        let (px, py) = &scene.plot;
        let middle = (
            f64::from(px.start + px.end) / 2.0,
            f64::from(py.start + py.end) / 2.0,
        );
        let centre = (
            (scene.x.start + scene.x.end) / 2.0,
            (scene.y.start + scene.y.end) / 2.0,
        );
        let span = scene.x.end - scene.x.start;
        for i in 1..=5 {
            let c = agent_color(i);
            let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
            for (k, p) in picture.chunks(3).enumerate() {
                if p == [c.0, c.1, c.2] {
                    sx += (k % usize::from(w)) as f64;
                    sy += (k / usize::from(w)) as f64;
                    n += 1.0;
                }
            }
            assert!(n > 20.0, "agent {i}: {n} pixels of its colour");
            let (x, y) = (
                run.telemetry.col(i, "x_m")[0],
                run.telemetry.col(i, "y_m")[0],
            );
            if (x - centre.0).abs() > 0.05 * span {
                assert_eq!(
                    sx / n > middle.0,
                    x > centre.0,
                    "agent {i}: x = {x} m at {} px",
                    sx / n
                );
            }
            if (y - centre.1).abs() > 0.05 * span {
                assert_eq!(
                    sy / n < middle.1,
                    y > centre.1,
                    "agent {i}: y = {y} m at {} px",
                    sy / n
                );
            }
        }
    }

    /// Frame k as a viewer shows it (`picture`, RGB) is the frame as drawn (`bgrx`), but for
    /// the few pixels whose colour did not make a frame's palette (≈ 0.4 %, most of them the
    /// anti-aliased text of the first frame), drawn in the nearest that did; mostly white
    /// paper with something drawn on it; and, after the `before` frame, moved.
    fn shows_the_drawing(k: usize, picture: &[u8], bgrx: &[u8], before: Option<&[u8]>) {
        let drawn: Vec<u8> = bgrx.chunks(4).flat_map(|p| [p[2], p[1], p[0]]).collect();
        let n = picture.len() / 3;
        let off = picture
            .chunks(3)
            .zip(drawn.chunks(3))
            .filter(|(a, b)| a != b)
            .count();
        let error = picture
            .iter()
            .zip(&drawn)
            .map(|(&a, &b)| f64::from(a.abs_diff(b)))
            .sum::<f64>()
            / picture.len() as f64;
        assert!(
            off <= n / 100 && error < 0.25,
            "frame {k}: {off} of {n} pixels differ from the drawing, by {error} on average"
        );
        let white = picture.chunks(3).filter(|p| *p == [255; 3]).count();
        assert!(
            white > n / 2 && white < n,
            "frame {k}: {white} of {n} white"
        );
        if let Some(before) = before {
            let moved = picture
                .chunks(3)
                .zip(before.chunks(3))
                .filter(|(a, b)| a != b)
                .count();
            assert!(moved > 200, "frame {k}: only {moved} pixels changed");
        }
    }

    #[test]
    fn the_gif_decodes_with_the_documented_frames_and_the_vehicles_move() {
        let dir = tempfile::tempdir().unwrap();
        for (rows, topology) in [
            (1000, Topology::ring(5)),
            (
                40,
                Topology::load(Path::new("topologies/switching.toml")).unwrap(),
            ),
        ] {
            let run = synthetic(dir.path(), rows, &topology);
            let out = dir.path().join(format!("figures-{rows}"));
            let file = animate(&run, &out).unwrap();
            assert_eq!(file, out.join("formation.gif"));
            let (w, h, frames) = decode(&file);
            assert_eq!((u32::from(w), u32::from(h)), SIZE);
            assert_eq!(frames.len(), frame_rows(rows).len(), "{rows} rows");
            assert_eq!(frames.len(), rows.min(FRAMES));
            assert_eq!(frames[0].1, [0, 0, w, h], "the first frame is whole");
            let scene = Scene::of(&run).unwrap();
            agents_are_where_they_are(&run, &scene, w, &frames[0].2);
            let mut bgrx = vec![0u8; FRAME_BYTES];
            for (k, (&r, (delay, rect, picture))) in
                frame_rows(rows).iter().zip(&frames).enumerate()
            {
                assert_eq!(u32::from(*delay) * 10, FRAME_DELAY_MS, "frame {k}");
                assert!(rect[2] > 0 && rect[0] + rect[2] <= w && rect[1] + rect[3] <= h);
                scene.draw(r, &mut bgrx).unwrap();
                let before = (k > 0).then(|| frames[k - 1].2.as_slice());
                shows_the_drawing(k, picture, &bgrx, before);
            }
            // The same files give the same bytes.
            let again = animate(&run, &dir.path().join("again")).unwrap();
            assert_eq!(
                std::fs::read(&again).unwrap(),
                std::fs::read(&file).unwrap()
            );
        }
    }

    #[test]
    fn a_record_without_poses_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut run = synthetic(dir.path(), 3, &Topology::ring(5));
        run.telemetry = CsvTable::parse("t_s,agent,x_m\n0,1,2\n", Path::new("t.csv")).unwrap();
        let e = animate(&run, dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("formation.gif") && e.contains("no complete pose rows"),
            "{e}"
        );
    }
}
