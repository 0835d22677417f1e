//! The sweep file and the runs it names: axes, groups varied together, seeds, and how one
//! point becomes a scenario and a topology (module docs of [`crate::sweep`]).

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Value;

use super::error::SweepError;
pub use crate::config::keys::show;
use crate::config::keys::{KeyError, scenario_of, set_path};
use crate::config::plan::{Plan, PlanError};
use crate::config::scenario::{PAPER_SOURCE, Scenario};
use crate::model::controller::Mode;
use crate::world::topology::{Generated, Topology, TopologyError, TopologyFile};

/// The sweep file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: Option<String>,
    scenario: Option<String>,
    topology: Option<String>,
    mode: Option<Mode>,
    weights: Option<String>,
    seeds: Option<Seeds>,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    axes: toml::Table,
    #[serde(default)]
    zip: Vec<toml::Table>,
    #[serde(default)]
    except: Vec<toml::Table>,
    benchmark: Option<BenchmarkSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

/// What a key of `[set]` or an axis sets.
#[derive(Debug, Clone, PartialEq)]
pub enum Target {
    /// `topology`: a topology file (relative to the sweep file) or a generated one.
    Topology,
    /// `agents`: N of a generated topology written with `N` (and so of a `[fleet]`).
    Agents,
    /// `scenario`: the base scenario (`"paper"` or a file relative to the sweep file), which
    /// the other keys then change.
    Base,
    /// `mode`: `"learn"` or `"recall"`.
    Mode,
    /// `weights`: the W̄ directory (relative to the sweep file) for recall and restarts.
    Weights,
    /// `label` (or `label.<anything>`, more than one name): a name for the point in the
    /// outputs; it sets nothing.
    Label,
    /// `topology.<path>`: a key of the topology file.
    TopologyKey(String),
    /// Any other path: a key of the scenario.
    Scenario(String),
}

impl Target {
    fn of(path: &str) -> Self {
        match path {
            "topology" => Target::Topology,
            "agents" => Target::Agents,
            "scenario" => Target::Base,
            "mode" => Target::Mode,
            "weights" => Target::Weights,
            "label" => Target::Label,
            _ if path.starts_with("label.") => Target::Label,
            _ => match path.strip_prefix("topology.") {
                Some(rest) => Target::TopologyKey(rest.to_string()),
                None => Target::Scenario(path.to_string()),
            },
        }
    }
}

/// A sweep file's `[benchmark]` table: the document [`super::benchmark`] writes (its module
/// docs).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkSpec {
    /// The axis whose values make the tables (none: one table).
    #[serde(default)]
    pub tables: Option<String>,
    /// The axes whose values make a table's rows.
    pub rows: Vec<String>,
    /// Markdown put first, relative to the sweep file.
    #[serde(default)]
    pub intro: Option<String>,
    /// Where the document is also written, relative to the sweep file.
    #[serde(default)]
    pub file: Option<String>,
    /// Whether each table names its tuned row.
    #[serde(default)]
    pub tuned: bool,
    /// Instead of the KPIs per row: the smallest value of an axis at which a row meets
    /// bounds ([`super::least`]).
    #[serde(default)]
    pub least: Option<LeastSpec>,
}

/// `[benchmark.least]`: per row, the smallest value of a numeric axis from which on every
/// run meets every bound ([`super::least`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LeastSpec {
    /// The numeric axis searched (neither `tables` nor one of `rows`).
    pub axis: String,
    /// KPI column (of `sweep.csv`) → the largest value that meets the bound.
    pub below: std::collections::BTreeMap<String, f64>,
    /// KPI columns shown at that value besides the bounded ones. Default: none.
    #[serde(default)]
    pub show: Vec<String>,
}

impl LeastSpec {
    /// Its problems against the sweep's axes and KPI columns, each naming the key.
    fn check(&self, spec: &BenchmarkSpec, axes: &[Axis], problems: &mut Vec<String>) {
        let kpis: Vec<&str> = super::columns::KPI_COLUMNS.iter().map(|c| c.0).collect();
        match axes.iter().find(|a| a.key == self.axis) {
            None => problems.push(format!(
                "benchmark.least.axis = {:?} is not an axis of the sweep",
                self.axis
            )),
            Some(a) if !a.is_numeric() => problems.push(format!(
                "benchmark.least.axis = {:?} is not numeric (its values: {})",
                self.axis,
                a.values.iter().map(show).collect::<Vec<_>>().join(", ")
            )),
            Some(_) => {}
        }
        if spec.tables.as_ref() == Some(&self.axis) || spec.rows.contains(&self.axis) {
            problems.push(format!(
                "benchmark.least.axis = {:?} is also benchmark.tables or one of benchmark.rows",
                self.axis
            ));
        }
        if self.below.is_empty() {
            problems.push("benchmark.least.below names no KPI".into());
        }
        for (k, v) in &self.below {
            if !kpis.contains(&k.as_str()) {
                problems.push(format!(
                    "benchmark.least.below.{k}: not a KPI column (one of {})",
                    kpis.join(", ")
                ));
            } else if !v.is_finite() {
                problems.push(format!(
                    "benchmark.least.below.{k} = {v}: a bound must be finite"
                ));
            }
        }
        for k in &self.show {
            if !kpis.contains(&k.as_str()) {
                problems.push(format!(
                    "benchmark.least.show: {k:?} is not a KPI column (one of {})",
                    kpis.join(", ")
                ));
            }
        }
    }
}

impl BenchmarkSpec {
    /// Its problems against the sweep's axes, each naming the key.
    pub fn check(&self, all: &[Axis], dir: &Path, problems: &mut Vec<String>) {
        let axes: Vec<String> = all.iter().map(|a| a.key.clone()).collect();
        let axes = &axes[..];
        if let Some(l) = &self.least {
            l.check(self, all, problems);
        }
        if let Some(t) = &self.tables
            && !axes.contains(t)
        {
            problems.push(format!(
                "benchmark.tables = {t:?} is not an axis of the sweep (axes: {})",
                axes.join(", ")
            ));
        }
        if self.rows.is_empty() {
            problems.push("benchmark.rows lists no axis".into());
        }
        for r in &self.rows {
            if !axes.contains(r) || Some(r) == self.tables.as_ref() {
                problems.push(format!(
                    "benchmark.rows: {r:?} is not an axis of the sweep other than benchmark.tables"
                ));
            }
        }
        if let Some(i) = &self.intro
            && !dir.join(i).is_file()
        {
            problems.push(format!(
                "benchmark.intro = {i:?}: no such file ({})",
                dir.join(i).display()
            ));
        }
    }
}

/// One axis: a key and its values.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Its path as written (`controller.k1`, `topology`, `vehicles[2].mass_kg`).
    pub key: String,
    /// Its values, in order.
    pub values: Vec<Value>,
    /// The group it varies with (axes of one `[[zip]]` share it; every other axis is its own).
    pub group: usize,
}

impl Axis {
    /// Whether every value is a number (then figures plot KPIs against it).
    pub fn is_numeric(&self) -> bool {
        self.values.iter().all(|v| v.is_integer() || v.is_float())
    }
}

/// One run of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Point {
    /// 0, 1, … in the order of [`Sweep::points`].
    pub index: usize,
    /// The value of every axis, in axis order.
    pub values: Vec<Value>,
    /// The scenario seed of this run (`None`: the scenario's own).
    pub seed: Option<u64>,
}

/// A parsed and checked sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The sweep file.
    pub file: PathBuf,
    /// Its text (kept in the output directory, so that `--resume` knows it is the same).
    pub text: String,
    /// Its name (default: the file's stem).
    pub name: String,
    /// Where the base scenario came from.
    pub scenario_source: String,
    base: Value,
    /// The sweep file's directory, where relative paths start.
    dir: PathBuf,
    topology: String,
    /// Learning or recall.
    pub mode: Mode,
    /// W̄ for recall and restarts.
    pub weights: Option<PathBuf>,
    set: Vec<(String, Value)>,
    /// The axes, in file order: `[axes]` first, then each `[[zip]]`.
    pub axes: Vec<Axis>,
    /// The seeds every point is run with (empty: once, with the scenario's seed).
    pub seeds: Vec<u64>,
    /// The benchmark document it writes besides report.md ([`super::benchmark`]).
    pub benchmark: Option<BenchmarkSpec>,
    /// The combinations not run (`[[except]]`): each a list of (axis, the values that match);
    /// a point matching every entry of one is left out.
    except: Vec<Vec<(usize, Vec<Value>)>>,
}

/// Why a point of a sweep cannot run: a key or value it cannot set, its topology, or its
/// plan. The messages name the key and value; the sweep adds the axis or the run.
#[derive(Debug, thiserror::Error)]
pub enum PointError {
    /// A key path or value that cannot be set (e.g. `vehicles` has 5 entries, no [7]).
    #[error("{0}")]
    Key(String),
    /// A key path of the scenario or the topology file that cannot be set.
    #[error(transparent)]
    KeyPath(#[from] KeyError),
    /// The point's topology.
    #[error(transparent)]
    Topology(#[from] TopologyError),
    /// The point's plan (scenario and topology together, W̄).
    #[error(transparent)]
    Plan(#[from] PlanError),
}

/// `table`'s leaves as (dotted path, value): nested tables are walked, anything else is a
/// leaf (so `controller.k1 = …` and `[controller] k1 = …` are the same key).
fn leaves(table: &toml::Table, prefix: &str, out: &mut Vec<(String, Value)>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Table(t) => leaves(t, &path, out),
            _ => out.push((path, v.clone())),
        }
    }
}

/// The axes of `f`: each key of `[axes]` a group of its own, the keys of each `[[zip]]` one
/// group, numbered 0.. in order; lists checked (not empty, not set twice, a zip's of one
/// length).
fn axes_of(f: &SweepFile, set: &[(String, Value)], problems: &mut Vec<String>) -> Vec<Axis> {
    let mut axes = Vec::new();
    let mut flat = Vec::new();
    leaves(&f.axes, "", &mut flat);
    for (key, v) in flat {
        let group = axes.len();
        axes.push((key, v, group, "axes".to_string()));
    }
    for (z, table) in f.zip.iter().enumerate() {
        let mut flat = Vec::new();
        leaves(table, "", &mut flat);
        if flat.is_empty() {
            problems.push(format!("zip[{z}] names no key"));
        }
        let group = axes.len();
        for (key, v) in flat {
            axes.push((key, v, group, format!("zip[{z}]")));
        }
    }
    let mut checked = Vec::new();
    for (key, v, group, table) in axes {
        let Value::Array(values) = v else {
            problems.push(format!(
                "{table}.{key} must be a list of values (got {})",
                show(&v)
            ));
            continue;
        };
        if values.is_empty() {
            problems.push(format!("{table}.{key} lists no value"));
            continue;
        }
        if set.iter().any(|(k, _)| *k == key) || checked.iter().any(|a: &Axis| a.key == key) {
            problems.push(format!("{table}.{key} is set twice"));
            continue;
        }
        checked.push(Axis { key, values, group });
    }
    // The groups, numbered 0.. in order.
    let mut groups: Vec<usize> = checked.iter().map(|a| a.group).collect();
    groups.dedup();
    for a in &mut checked {
        a.group = groups.iter().position(|g| *g == a.group).expect("listed");
    }
    for g in 0..groups.len() {
        let members: Vec<&Axis> = checked.iter().filter(|a| a.group == g).collect();
        let n = members[0].values.len();
        if members.iter().any(|a| a.values.len() != n) {
            let lens: Vec<String> = members
                .iter()
                .map(|a| format!("{} has {}", a.key, a.values.len()))
                .collect();
            problems.push(format!(
                "the keys of a [[zip]] vary together and need as many values each: {}",
                lens.join(", ")
            ));
        }
    }
    checked
}

/// The seeds of `f` (`seeds = n` or a list; empty: the scenario's own).
fn seeds_of(
    f: &SweepFile,
    set: &[(String, Value)],
    axes: &[Axis],
    problems: &mut Vec<String>,
) -> Vec<u64> {
    let seeds = match &f.seeds {
        None => Vec::new(),
        Some(Seeds::Count(0)) => {
            problems.push("seeds must be >= 1 (got 0)".into());
            Vec::new()
        }
        Some(Seeds::Count(n)) => (0..*n).collect(),
        Some(Seeds::List(l)) if l.is_empty() => {
            problems.push("seeds lists no seed".into());
            Vec::new()
        }
        Some(Seeds::List(l)) => l.clone(),
    };
    if !seeds.is_empty()
        && (set.iter().any(|(k, _)| k == "seed") || axes.iter().any(|a| a.key == "seed"))
    {
        problems.push("give the seeds either as `seeds` or as the key `seed`, not both".into());
    }
    seeds
}

/// The `[[except]]` tables of a sweep file against its axes: each key an axis, each value
/// one of its values or a list of them (any of which matches).
fn except_of(
    tables: &[toml::Table],
    axes: &[Axis],
    problems: &mut Vec<String>,
) -> Vec<Vec<(usize, Vec<Value>)>> {
    let mut out = Vec::new();
    for (i, t) in tables.iter().enumerate() {
        if t.is_empty() {
            problems.push(format!("except[{i}] names no axis"));
            continue;
        }
        let mut entry = Vec::new();
        for (k, v) in t {
            let Some(a) = axes.iter().position(|a| &a.key == k) else {
                problems.push(format!(
                    "except[{i}].{k}: not an axis of the sweep (axes: {})",
                    axes.iter()
                        .map(|a| a.key.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
                continue;
            };
            let vs = match v {
                Value::Array(vs) => vs.clone(),
                one => vec![one.clone()],
            };
            for x in &vs {
                if !axes[a].values.contains(x) {
                    problems.push(format!(
                        "except[{i}].{k} = {}: not a value of that axis ({})",
                        show(x),
                        axes[a]
                            .values
                            .iter()
                            .map(show)
                            .collect::<Vec<_>>()
                            .join(", ")
                    ));
                }
            }
            entry.push((a, vs));
        }
        out.push(entry);
    }
    out
}

/// The base scenario `name` (`None` or `"paper"`: the built-in one; else a file relative to
/// `dir`) as a TOML value, and where it came from.
fn base_scenario(name: Option<&str>, dir: &Path) -> Result<(Value, String), String> {
    let (scenario, source) = match name {
        None | Some("paper") => (Scenario::paper(), PAPER_SOURCE.to_string()),
        Some(p) => {
            let path = dir.join(p);
            (
                Scenario::load(&path).map_err(|e| e.to_string())?,
                path.display().to_string(),
            )
        }
    };
    Ok((
        Value::try_from(&scenario).expect("a scenario serialises"),
        source,
    ))
}

/// The pieces of one run, before it is planned.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The scenario with every override.
    pub scenario: Scenario,
    /// The topology.
    pub topology: Topology,
    /// How the topology is named (a path or a generated spec with N and SEED filled in).
    pub topology_source: String,
    /// Where the base scenario came from.
    pub scenario_source: String,
    /// Learning or recall.
    pub mode: Mode,
    /// W̄ for recall and restarts.
    pub weights: Option<PathBuf>,
}

impl Sweep {
    /// Reads and checks a sweep file: its keys, the base scenario and topology, and every
    /// value of every axis against them. Nothing runs and nothing is written.
    pub fn load(file: &Path) -> Result<Self, SweepError> {
        let name = file.display().to_string();
        let text = std::fs::read_to_string(file).map_err(|source| SweepError::Read {
            file: name.clone(),
            source,
        })?;
        Self::from_toml(&text, file)
    }

    /// [`Sweep::load`] from text; `file` names it and is where relative paths start.
    pub fn from_toml(text: &str, file: &Path) -> Result<Self, SweepError> {
        let fname = file.display().to_string();
        let f: SweepFile = toml::from_str(text).map_err(|e| SweepError::Parse {
            file: fname.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let invalid = |problems: Vec<String>| SweepError::Invalid {
            file: fname.clone(),
            problems,
        };
        let dir = file.parent().unwrap_or(Path::new("")).to_path_buf();
        let rel = |p: &str| {
            let p = Path::new(p);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                dir.join(p)
            }
        };
        let (base, scenario_source) = base_scenario(f.scenario.as_deref(), &dir)
            .map_err(|e| invalid(vec![format!("scenario: {e}")]))?;
        let mut problems = Vec::new();
        let mut set = Vec::new();
        leaves(&f.set, "", &mut set);
        let checked = axes_of(&f, &set, &mut problems);
        let seeds = seeds_of(&f, &set, &checked, &mut problems);
        for (key, given) in [
            ("scenario", f.scenario.is_some()),
            ("topology", f.topology.is_some()),
            ("mode", f.mode.is_some()),
            ("weights", f.weights.is_some()),
        ] {
            let also = set.iter().any(|(k, _)| k == key) || checked.iter().any(|a| a.key == key);
            if given && also {
                problems.push(format!(
                    "`{key}` is given at the top of the file and in [set] or an axis: give it once"
                ));
            }
        }
        let except = except_of(&f.except, &checked, &mut problems);
        let sweep = Sweep {
            file: file.to_path_buf(),
            text: text.to_string(),
            name: f.name.clone().unwrap_or_else(|| {
                file.file_stem()
                    .map_or("sweep".into(), |s| s.to_string_lossy().into_owned())
            }),
            scenario_source,
            base,
            dir: dir.clone(),
            topology: f.topology.clone().unwrap_or_else(|| "ring:5".into()),
            mode: f.mode.unwrap_or(Mode::Learn),
            weights: f.weights.as_deref().map(rel),
            set,
            axes: checked,
            seeds,
            benchmark: f.benchmark.clone(),
            except,
        };
        if let Some(b) = &sweep.benchmark {
            b.check(&sweep.axes, &dir, &mut problems);
        }
        if !problems.is_empty() {
            return Err(invalid(problems));
        }
        if sweep.points().is_empty() {
            return Err(invalid(vec![
                "[[except]] leaves out every point of the sweep".into(),
            ]));
        }
        let problems = sweep.check_values();
        if problems.is_empty() {
            Ok(sweep)
        } else {
            Err(invalid(problems))
        }
    }

    /// Every value checked before anything runs: each scenario key alone over the base and
    /// `[set]` (unknown keys, wrong types); then the first point, and every other value of
    /// every axis with the other axes at their first values. The problems are named by
    /// their axis.
    fn check_values(&self) -> Vec<String> {
        let mut problems = Vec::new();
        let mut base = self.base.clone();
        for (k, v) in &self.set {
            if let Target::Scenario(path) = Target::of(k)
                && let Err(e) = set_path(&mut base, &path, v.clone())
            {
                problems.push(format!("set.{k}: {e}"));
            }
        }
        for axis in &self.axes {
            let Target::Scenario(path) = Target::of(&axis.key) else {
                continue;
            };
            for v in &axis.values {
                let mut one = base.clone();
                let r = set_path(&mut one, &path, v.clone())
                    .and_then(|()| scenario_of(one).map(|_| ()));
                if let Err(e) = r {
                    problems.push(format!("axes `{}` = {}: {e}", axis.key, show(v)));
                }
            }
        }
        if !problems.is_empty() {
            return problems;
        }
        let firsts: Vec<Option<&Value>> = self.axes.iter().map(|a| a.values.first()).collect();
        if let Err(e) = self.prepare_with(&firsts, None) {
            let what: Vec<String> = self
                .axes
                .iter()
                .map(|a| format!("{} = {}", a.key, show(&a.values[0])))
                .collect();
            problems.push(if what.is_empty() {
                format!("set: {e}")
            } else {
                format!("the first point ({}): {e}", what.join(", "))
            });
        } else {
            for (a, axis) in self.axes.iter().enumerate() {
                for v in &axis.values[1..] {
                    let mut one = firsts.clone();
                    one[a] = Some(v);
                    if let Err(e) = self.prepare_with(&one, None) {
                        problems.push(format!("axes `{}` = {}: {e}", axis.key, show(v)));
                    }
                }
            }
        }
        problems
    }

    /// Every run: the groups crossed (the first varies slowest), the axes of a group
    /// together, each point with every seed.
    pub fn points(&self) -> Vec<Point> {
        let groups = self.axes.iter().map(|a| a.group + 1).max().unwrap_or(0);
        let len = |g: usize| {
            self.axes
                .iter()
                .find(|a| a.group == g)
                .map_or(1, |a| a.values.len())
        };
        let mut combos: Vec<Vec<usize>> = vec![Vec::new()];
        for g in 0..groups {
            combos = combos
                .into_iter()
                .flat_map(|c| {
                    (0..len(g)).map(move |i| {
                        let mut c = c.clone();
                        c.push(i);
                        c
                    })
                })
                .collect();
        }
        let seeds: Vec<Option<u64>> = if self.seeds.is_empty() {
            vec![None]
        } else {
            self.seeds.iter().map(|s| Some(*s)).collect()
        };
        let mut out = Vec::new();
        for c in combos {
            let values: Vec<Value> = self
                .axes
                .iter()
                .map(|a| a.values[c[a.group]].clone())
                .collect();
            let excepted = self
                .except
                .iter()
                .any(|e| e.iter().all(|(a, vs)| vs.contains(&values[*a])));
            if excepted {
                continue;
            }
            for seed in &seeds {
                out.push(Point {
                    index: out.len(),
                    values: values.clone(),
                    seed: *seed,
                });
            }
        }
        out
    }

    /// The scenario and topology of `point`.
    pub fn prepare(&self, point: &Point) -> Result<Prepared, PointError> {
        let values: Vec<Option<&Value>> = point.values.iter().map(Some).collect();
        self.prepare_with(&values, point.seed)
    }

    /// The W̄ directory of `point` (its `weights` axis, else `[set]`'s, else the file's).
    pub fn weights_of(&self, point: &Point) -> Option<PathBuf> {
        let given = self
            .axes
            .iter()
            .zip(&point.values)
            .map(|(a, v)| (a.key.as_str(), v))
            .chain(self.set.iter().map(|(k, v)| (k.as_str(), v)));
        for (k, v) in given {
            if k == "weights" {
                return v.as_str().map(|w| self.dir.join(w));
            }
        }
        self.weights.clone()
    }

    /// The plan of `point` (everything validated, nothing written).
    pub fn plan(&self, point: &Point) -> Result<Plan, PointError> {
        let p = self.prepare(point)?;
        Ok(Plan::new(
            p.scenario,
            &p.scenario_source,
            p.topology,
            &p.topology_source,
            p.mode,
            p.weights.as_deref(),
        )?)
    }

    fn prepare_with(
        &self,
        values: &[Option<&Value>],
        seed: Option<u64>,
    ) -> Result<Prepared, PointError> {
        let given = || {
            self.set.iter().map(|(k, v)| (k.as_str(), v)).chain(
                self.axes
                    .iter()
                    .zip(values)
                    .filter_map(|(a, v)| v.map(|v| (a.key.as_str(), v))),
            )
        };
        let text = |key: &str, v: &Value, what: &str| {
            v.as_str()
                .map(str::to_string)
                .ok_or_else(|| PointError::Key(format!("{key} must be {what} (got {})", show(v))))
        };
        // The base scenario first: every other key changes it.
        let (mut scenario, scenario_source) = match given().find(|(k, _)| *k == "scenario") {
            None => (self.base.clone(), self.scenario_source.clone()),
            Some((k, v)) => {
                let name = text(k, v, "\"paper\" or a scenario file")?;
                base_scenario(Some(&name), &self.dir)
                    .map_err(|e| PointError::Key(format!("scenario = {}: {e}", show(v))))?
            }
        };
        let mut topology = self.topology.clone();
        let mut agents: Option<u32> = None;
        let mut topology_keys = Vec::new();
        let (mut mode, mut weights) = (self.mode, self.weights.clone());
        for (key, v) in given() {
            match Target::of(key) {
                Target::Base => {}
                Target::Label => {
                    text(key, v, "a name")?;
                }
                Target::Mode => {
                    mode = match v.as_str() {
                        Some("learn") => Mode::Learn,
                        Some("recall") => Mode::Recall,
                        _ => {
                            return Err(PointError::Key(format!(
                                "mode must be \"learn\" or \"recall\" (got {})",
                                show(v)
                            )));
                        }
                    }
                }
                Target::Weights => {
                    weights = Some(self.dir.join(text(key, v, "a W-bar directory")?));
                }
                Target::Topology => {
                    topology = v
                        .as_str()
                        .ok_or_else(|| {
                            PointError::Key(format!(
                                "topology must be a file or a generated topology such as \"ring:10\" (got {})",
                                show(v)
                            ))
                        })?
                        .to_string();
                }
                Target::Agents => {
                    agents = Some(
                        v.as_integer()
                            .and_then(|n| u32::try_from(n).ok())
                            .filter(|n| *n >= 1)
                            .ok_or_else(|| {
                                PointError::Key(format!(
                                    "agents must be a whole number >= 1 (got {})",
                                    show(v)
                                ))
                            })?,
                    );
                }
                Target::TopologyKey(k) => topology_keys.push((k, v.clone())),
                Target::Scenario(k) if k == crate::model::controller::policy::FILE_KEY => {
                    // A path, relative to the sweep file as every path of a sweep is.
                    let f = self.dir.join(text(key, v, "a policy file")?);
                    set_path(&mut scenario, &k, Value::String(f.display().to_string()))?
                }
                Target::Scenario(k) => set_path(&mut scenario, &k, v.clone())?,
            }
        }
        if let Some(s) = seed {
            set_path(&mut scenario, "seed", Value::Integer(s as i64))?;
        }
        let scenario = scenario_of(scenario)?;
        let (topology, topology_source) =
            self.topology(&topology, agents, scenario.seed, &topology_keys)?;
        Ok(Prepared {
            scenario,
            topology,
            topology_source,
            scenario_source,
            mode,
            weights,
        })
    }

    /// `random:N:P:*`: the run's random graph conditioned on Assumption 2. The graph seeds
    /// seed, seed + 2³², seed + 2·2³², … are tried in turn and the first whose graph has a
    /// spanning tree rooted at 0 is taken (its SEED is in the topology source), so every run
    /// gets a graph the scheme applies to, the same one every time (decision B15).
    fn conditioned_random(
        &self,
        parts: &[String],
        agents: Option<u32>,
        seed: u64,
        keys: &[(String, Value)],
    ) -> Result<(Topology, String), PointError> {
        const ATTEMPTS: u64 = 1000;
        let mut last = String::new();
        for attempt in 0..ATTEMPTS {
            let graph_seed = seed.wrapping_add(attempt << 32);
            let spec = format!("{}:{}:{}:{graph_seed}", parts[0], parts[1], parts[2]);
            let unreachable = match Generated::parse(&spec) {
                Some(Ok(g)) => !g.unreachable().is_empty(),
                _ => false,
            };
            match self.topology(&spec, agents, seed, keys) {
                Err(e) if unreachable => last = e.to_string(),
                other => return other,
            }
        }
        Err(PointError::Key(format!(
            "{}: none of {ATTEMPTS} graphs drawn for seed {seed} has a spanning tree rooted at the leader (the last: {last})",
            parts.join(":")
        )))
    }

    /// The topology `spec` (placeholders filled in) with `keys` set.
    fn topology(
        &self,
        spec: &str,
        agents: Option<u32>,
        seed: u64,
        keys: &[(String, Value)],
    ) -> Result<(Topology, String), PointError> {
        // Placeholders (N, *) make a spec invalid, not a path: parse says which it is.
        let generated = Generated::parse(spec).is_some();
        let (t, source) = if generated {
            let mut parts: Vec<String> = spec.split(':').map(str::to_string).collect();
            if parts.get(1).is_some_and(|n| n == "N") {
                let n = agents.ok_or_else(|| {
                    PointError::Key(format!(
                        "topology {spec} takes N from `agents`, which is not set"
                    ))
                })?;
                parts[1] = n.to_string();
            }
            if parts[0] == "random" && parts.get(3).is_some_and(|s| s == "*") {
                return self.conditioned_random(&parts, agents, seed, keys);
            }
            let spec = parts.join(":");
            let g = Generated::parse(&spec)
                .expect("a generator's name")
                .map_err(|e| PointError::Key(e.to_string()))?;
            (g.topology()?, spec)
        } else {
            let path = if Path::new(spec).is_absolute() {
                PathBuf::from(spec)
            } else {
                self.file.parent().unwrap_or(Path::new("")).join(spec)
            };
            let t = Topology::load(&path)?;
            (t, path.display().to_string())
        };
        if let Some(n) = agents
            && n != t.agents()
        {
            return Err(PointError::Key(format!(
                "agents = {n} but topology {source} has {} agents (write N in a generated topology, e.g. \"ring:N\", to take it from agents)",
                t.agents()
            )));
        }
        if keys.is_empty() {
            return Ok((t, source));
        }
        let mut v = Value::try_from(t.file()).expect("a topology serialises");
        for (k, x) in keys {
            set_path(&mut v, k, x.clone())
                .map_err(|e| PointError::Key(format!("topology.{k}: {e}")))?;
        }
        let file = TopologyFile::deserialize(v).map_err(|e| {
            PointError::Key(format!(
                "not a valid topology key or value: {}",
                e.to_string().trim_end()
            ))
        })?;
        let t = Topology::new(file, &source)?;
        Ok((t, source))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep(text: &str) -> Result<Sweep, SweepError> {
        // Relative paths start at the repository root's sweeps/.
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("sweeps/t.toml");
        Sweep::from_toml(text, &file)
    }

    fn problems(text: &str) -> Vec<String> {
        match sweep(text) {
            Err(SweepError::Invalid { problems, .. }) => problems,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn axes_are_crossed_zips_vary_together_and_seeds_repeat_every_point() {
        let s = sweep(
            "seeds = [4, 9]\n[axes]\n\"controller.gamma\" = [5, 10.0, 20.0]\nlattice.points_per_axis = [8, 12]\n\
             [[zip]]\n\"channel.delay_s\" = [0.0, 0.5]\n\"channel.loss\" = [0.0, 0.1]\n",
        )
        .unwrap();
        let keys: Vec<&str> = s.axes.iter().map(|a| a.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "controller.gamma",
                "lattice.points_per_axis",
                "channel.delay_s",
                "channel.loss"
            ]
        );
        let p = s.points();
        assert_eq!(p.len(), 3 * 2 * 2 * 2);
        // The first group varies slowest, the seed fastest; zipped keys move together.
        let shown = |i: usize| (p[i].values.iter().map(show).collect::<Vec<_>>(), p[i].seed);
        assert_eq!(
            shown(0),
            (
                vec!["5".into(), "8".into(), "0.0".into(), "0.0".into()],
                Some(4)
            )
        );
        assert_eq!(shown(1).1, Some(9));
        assert_eq!(
            shown(2),
            (
                vec!["5".into(), "8".into(), "0.5".into(), "0.1".into()],
                Some(4)
            )
        );
        assert_eq!(shown(4).0[1], "12");
        assert_eq!(
            shown(23),
            (
                vec!["20.0".into(), "12".into(), "0.5".into(), "0.1".into()],
                Some(9)
            )
        );
        assert!(p.iter().enumerate().all(|(i, x)| x.index == i));
        // And each point's scenario has them (the integer 5 taken as a float).
        let r = s.prepare(&p[23]).unwrap();
        assert_eq!(r.scenario.controller.gamma, 20.0);
        assert_eq!(r.scenario.lattice.points_per_axis, 12);
        assert_eq!(
            (
                r.scenario.channel.link.delay_s,
                r.scenario.channel.link.loss
            ),
            (Some(0.5), Some(0.1))
        );
        assert_eq!(r.scenario.seed, 9);
        assert_eq!(s.prepare(&p[0]).unwrap().scenario.controller.gamma, 5.0);
        assert_eq!(
            s.points().len(),
            sweep("seeds = 3\n").unwrap().points().len() * 8
        );
        assert_eq!(sweep("").unwrap().points().len(), 1);
    }

    #[test]
    fn except_leaves_out_the_combinations_it_names_and_refuses_what_is_not_an_axis() {
        let text = "seeds = 2\n[[zip]]\nlabel = [\"paper\", \"acoustic\"]\nscenario = [\"paper\", \"../scenarios/acoustic.toml\"]\n\
             [axes]\n\"controller.kind\" = [\"ddl\", \"pid\", \"smc\"]\n";
        let all = sweep(text).unwrap().points();
        assert_eq!(all.len(), 12);
        let s = sweep(&format!(
            "{text}[[except]]\nlabel = \"paper\"\n\"controller.kind\" = [\"pid\", \"smc\"]\n"
        ))
        .unwrap();
        let p = s.points();
        // Paper with pid and smc (2 x 2 seeds) left out; the rest in order, indices 0.. .
        assert_eq!(p.len(), 8);
        assert!(p.iter().enumerate().all(|(i, x)| x.index == i));
        let named: Vec<(String, String)> = p
            .iter()
            .map(|x| (show(&x.values[1]), show(&x.values[0])))
            .collect();
        assert!(!named.contains(&("paper".into(), "pid".into())));
        assert!(named.contains(&("paper".into(), "ddl".into())));
        assert!(named.contains(&("acoustic".into(), "smc".into())));
        let bad = problems(&format!(
            "{text}[[except]]\nlabels = \"paper\"\n\"controller.kind\" = \"mpc\"\n"
        ));
        assert!(
            bad.iter()
                .any(|p| p.starts_with("except[0].labels: not an axis")),
            "{bad:?}"
        );
        assert!(
            bad.iter()
                .any(|p| p.contains("except[0].controller.kind = mpc: not a value")),
            "{bad:?}"
        );
        let bad = problems(&format!(
            "{text}[[except]]\n\"controller.kind\" = [\"ddl\", \"pid\", \"smc\"]\n"
        ));
        assert!(
            bad.iter().any(|p| p.contains("leaves out every point")),
            "{bad:?}"
        );
    }

    #[test]
    fn the_scenario_mode_weights_and_a_label_vary_per_point() {
        let s = sweep(
            "[[zip]]\nlabel = [\"paper\", \"acoustic\"]\nscenario = [\"paper\", \"../scenarios/acoustic.toml\"]\n\
             [[zip]]\n\"controller.kind\" = [\"ddl\", \"pid\"]\nmode = [\"learn\", \"learn\"]\n\
             weights = [\"w\", \"v\"]\n",
        )
        .unwrap();
        let p = s.points();
        assert_eq!(p.len(), 4);
        let acoustic = s.prepare(&p[3]).unwrap();
        assert!(
            acoustic
                .scenario_source
                .ends_with("scenarios/acoustic.toml")
        );
        assert_eq!(acoustic.scenario.dt_s, 0.1, "the acoustic scenario's step");
        assert_eq!(acoustic.scenario.controller.kind.as_str(), "pid");
        assert!(acoustic.weights.unwrap().ends_with("sweeps/v"));
        assert_eq!(s.weights_of(&p[2]).unwrap(), s.dir.join("w"));
        let paper = s.prepare(&p[0]).unwrap();
        assert_eq!(paper.scenario_source, PAPER_SOURCE);
        assert_eq!(paper.mode, Mode::Learn);
        // A bad value is named; a key given twice refused.
        let p = problems("[axes]\nmode = [\"learn\", \"forget\"]\n");
        assert!(
            p.iter()
                .any(|m| m.contains("mode must be \"learn\" or \"recall\" (got forget)")),
            "{p:?}"
        );
        let p = problems("[axes]\nscenario = [\"paper\", \"../scenarios/none.toml\"]\n");
        assert!(
            p.iter()
                .any(|m| m.starts_with("axes `scenario` = ../scenarios/none.toml:")),
            "{p:?}"
        );
        let p = problems("scenario = \"paper\"\n[axes]\nscenario = [\"paper\"]\n");
        assert!(
            p.iter()
                .any(|m| m.contains("`scenario` is given at the top")),
            "{p:?}"
        );
    }

    #[test]
    fn unknown_keys_wrong_types_and_bad_shapes_are_refused_naming_the_axis() {
        let p =
            problems("[axes]\n\"controller.gama\" = [1.0]\nlattice.points_per_axis = [\"x\"]\n");
        assert!(
            p.iter()
                .any(|m| m.starts_with("axes `controller.gama` = 1.0:") && m.contains("gama")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.starts_with("axes `lattice.points_per_axis` = x:")),
            "{p:?}"
        );
        let p = problems("[axes]\n\"controller.gamma\" = 5.0\n\"channel.loss\" = []\n");
        assert!(
            p.iter()
                .any(|m| m.contains("axes.controller.gamma must be a list of values (got 5.0)")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.contains("axes.channel.loss lists no value")),
            "{p:?}"
        );
        let p = problems("[[zip]]\n\"channel.loss\" = [0.0, 0.1]\n\"channel.delay_s\" = [0.0]\n");
        assert!(
            p[0].contains("channel.loss has 2, channel.delay_s has 1"),
            "{p:?}"
        );
        let p = problems("seeds = 2\n[set]\nseed = 3\n");
        assert!(p[0].contains("either as `seeds`"), "{p:?}");
        let p = problems("[set]\nduration_s = 5.0\n[axes]\nduration_s = [1.0]\n");
        assert!(p[0].contains("axes.duration_s is set twice"), "{p:?}");
        let p = problems("[axes]\n\"vehicles[7].mass_kg\" = [1.0]\n");
        assert!(p[0].contains("`vehicles` has 5 entries, no [7]"), "{p:?}");
        let p = problems("[axes]\ntopology = [\"ring:N\", 3]\n");
        assert!(
            p[0].starts_with("the first point (topology = ring:N): topology ring:N takes N from `agents`, which is not set"),
            "{p:?}"
        );
        let p = problems("[axes]\ntopology = [\"ring:5\", 3]\n");
        assert!(
            p[0].starts_with(
                "axes `topology` = 3: topology must be a file or a generated topology"
            ),
            "{p:?}"
        );
        let p = problems("[axes]\nagents = [0]\ntopology = [\"ring:N\"]\n");
        assert!(
            p.iter()
                .any(|m| m.contains("agents must be a whole number >= 1 (got 0)")),
            "{p:?}"
        );
        let p = problems("[axes]\nagents = [6]\n");
        assert!(
            p.iter()
                .any(|m| m.contains("agents = 6 but topology ring:5 has 5 agents")),
            "{p:?}"
        );
        let p = problems("[axes]\n\"topology.edges[0].loss\" = [\"x\"]\n");
        assert!(
            p[0].starts_with(
                "the first point (topology.edges[0].loss = x): not a valid topology key or value"
            ),
            "{p:?}"
        );
        // Not TOML of the schema: the file and the key.
        match sweep("axis = 1\n") {
            Err(SweepError::Parse { file, message }) => {
                assert!(
                    file.ends_with("t.toml") && message.contains("axis"),
                    "{message}"
                )
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn generated_topologies_take_n_from_agents_and_a_random_seed_from_the_run() {
        let s = sweep(
            "seeds = [3]\n[set]\nfleet.formation = \"line\"\n[axes]\nagents = [4, 6]\n\
             topology = [\"ring:N\", \"random:N:0.5:*\", \"../topologies/ring.toml\"]\n",
        );
        // ring.toml has 5 agents: the value is refused, naming it.
        let e = s.unwrap_err().to_string();
        assert!(
            e.contains("agents = 4 but topology") && e.contains("ring.toml has 5"),
            "{e}"
        );
        let s = sweep(
            "seeds = [3]\n[set]\nfleet.formation = \"line\"\n[axes]\nagents = [4, 6]\n\
             topology = [\"ring:N\", \"random:N:0.5:*\"]\n",
        )
        .unwrap();
        let p = s.points();
        assert_eq!(p.len(), 4);
        let r = s.prepare(&p[3]).unwrap();
        assert_eq!(r.topology_source, "random:6:0.5:3");
        assert_eq!(r.topology.agents(), 6);
        let plan = s.plan(&p[3]).unwrap();
        assert_eq!(plan.scenario.vehicles.len(), 6);
        assert_eq!(plan.scenario.vehicles[5].offset, [0.0, 25.0, 0.0]);
        assert_eq!(s.prepare(&p[0]).unwrap().topology_source, "ring:4");
        // P = 0.2 on 5 agents rarely reaches everyone: `*` takes the first graph that does.
        let s = sweep("seeds = 10\n[set]\nfleet = {}\n[axes]\nagents = [5]\ntopology = [\"random:N:0.2:*\"]\n").unwrap();
        let mut redrawn = 0;
        for p in s.points() {
            let r = s.prepare(&p).unwrap();
            let graph_seed: u64 = r
                .topology_source
                .rsplit(':')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            assert_eq!(graph_seed & 0xffff_ffff, p.seed.unwrap());
            if graph_seed != p.seed.unwrap() {
                // The run's own seed drew a graph without the tree: refused written out.
                redrawn += 1;
                let own = format!("random:5:0.2:{}", p.seed.unwrap());
                assert!(Topology::from_arg(&own).is_err(), "{own}");
            }
            // The same again.
            assert_eq!(s.prepare(&p).unwrap().topology_source, r.topology_source);
        }
        assert!(redrawn > 0);
    }
}
