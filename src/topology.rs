//! The communication graph G (section 2.1, Assumption 2, eq. laplacian), static or switching.
//!
//! Nodes are 0..=N: node 0 is the virtual leader, nodes 1..=N are the agents. A directed
//! weighted edge j → i with weight aᵢⱼ > 0 means *agent i hears node j*: j's observer
//! estimate enters i's observer (eqs. DAO and adaptation law) over the link j → i
//! ([`crate::channel`]). This is the only communication in the system.
//!
//! The edge set is either one graph (`[[edges]]`) or a schedule of epochs (`[[epochs]]`, each
//! with `from_s` and its own `[[epochs.edges]]`; epoch e holds from its `from_s` until the
//! next one's, the last until the end of the run). An edge may carry any key of the
//! scenario's `[channel]` table ([`crate::channel::LinkParams`]), which then holds for that
//! edge only.
//!
//! Contract of [`Topology::new`] (run by [`Topology::from_toml`]): every node index is in
//! 0..=N, no edge enters the leader, no self-loops or duplicate edges, weights finite and
//! positive, link keys in range, and every graph has a directed spanning tree rooted at 0
//! (Assumption 2); an error names the epoch and the unreachable agents. With
//! `jointly_connected_dwell_s = T` a switching graph need not be connected in every epoch:
//! for every epoch e, the union of the graphs of the epochs that start in
//! [from_s(e), from_s(e) + T) must have the spanning tree (the usual "jointly connected"
//! condition; the last epoch, which lasts to the end, must have it by itself).
//!
//! File format (TOML, unknown keys rejected):
//! ```toml
//! agents = 5                  # N
//! [[edges]]
//! from = 0                    # j
//! to = 1                      # i (i hears j)
//! weight = 1.0                # a_ij > 0, default 1
//! loss = 0.2                  # optional: any [channel] key, for this edge
//! ```
//! or, switching:
//! ```toml
//! agents = 2
//! jointly_connected_dwell_s = 10.0   # optional
//! [[epochs]]
//! from_s = 0.0
//! edges = [{ from = 0, to = 1 }, { from = 1, to = 2 }]
//! [[epochs]]
//! from_s = 5.0
//! edges = [{ from = 0, to = 2 }, { from = 2, to = 1 }]
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::channel::{Link, LinkParams, LinksInto};
use crate::scenario::{Problems, bullet_list, whole_steps};

/// Errors from reading, parsing or validating a topology.
#[derive(Debug, thiserror::Error)]
pub enum TopologyError {
    /// The file could not be read.
    #[error("{file}: cannot read topology: {source}")]
    Read {
        /// The topology file.
        file: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or not the schema (unknown key, wrong type, missing key).
    #[error("{file}: {message}")]
    Parse {
        /// The topology file.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// Parsed, but not an acceptable graph.
    #[error("{file}: invalid topology:{}", bullet_list(problems))]
    Invalid {
        /// The topology file.
        file: String,
        /// One line per problem, naming the key and value.
        problems: Vec<String>,
    },
}

/// The topology file as written (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TopologyFile {
    /// Optional name for reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// N, the number of agents (nodes 1..=N; node 0 is the leader).
    pub agents: u32,
    /// Only the union of the graphs over any window of this many seconds must have a
    /// spanning tree rooted at 0 (switching graphs). Default: every epoch's graph must.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jointly_connected_dwell_s: Option<f64>,
    /// Directed edges j → i (i hears j) of a static graph.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub edges: Vec<Edge>,
    /// A switching graph: its epochs, `from_s` ascending from 0 (instead of `edges`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub epochs: Vec<EpochFile>,
}

/// One epoch of a switching graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpochFile {
    /// When it starts, s (a whole number of steps; the first epoch starts at 0).
    pub from_s: f64,
    /// Its directed edges.
    #[serde(default)]
    pub edges: Vec<Edge>,
}

/// A directed edge `from` → `to`: agent `to` hears node `from` with weight a_to,from, over a
/// link with the scenario's `[channel]` parameters, overridden by the keys given here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Edge {
    /// The node heard, j (0 = the leader).
    pub from: u32,
    /// The hearing agent, i (never 0).
    pub to: u32,
    /// aᵢⱼ > 0. Default 1.
    #[serde(default = "one")]
    pub weight: f64,
    /// This edge's link keys (any of `[channel]`'s).
    #[serde(flatten)]
    pub link: LinkParams,
    /// Any other key: refused by validation, naming it (serde cannot reject unknown keys
    /// next to a flattened table by itself).
    #[serde(flatten, skip_serializing)]
    pub unknown: std::collections::BTreeMap<String, toml::Value>,
}

fn one() -> f64 {
    1.0
}

/// One edge as validated: j, aᵢⱼ, its own link keys and where it was written.
#[derive(Debug, Clone, PartialEq)]
struct InEdge {
    from: u32,
    weight: f64,
    link: LinkParams,
    key: String,
}

/// One epoch's graph: in-edges of every node, sorted by j.
#[derive(Debug, Clone, PartialEq)]
struct Epoch {
    from_s: f64,
    key: String,
    in_edges: Vec<Vec<InEdge>>,
}

/// A validated communication graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    file: TopologyFile,
    epochs: Vec<Epoch>,
    /// The union over epochs: in_neighbours[i] = [(j, aᵢⱼ)] sorted by j, for i in 0..=N
    /// (empty for 0), with the weight of the first epoch that has the edge.
    in_neighbours: Vec<Vec<(u32, f64)>>,
}

/// Checks `edges` (written under `key`) of a graph of `n` agents into per-node in-edge lists.
fn check_edges(edges: &[Edge], n: u32, key: &str, p: &mut Problems) -> Vec<Vec<InEdge>> {
    let mut in_edges: Vec<Vec<InEdge>> = vec![Vec::new(); n as usize + 1];
    for (k, e) in edges.iter().enumerate() {
        let key = format!("{key}[{k}]");
        let before = p.0.len();
        if e.from > n {
            p.push(format!(
                "{key}.from = {} is not a node (nodes are 0..={n})",
                e.from
            ));
        }
        if e.to > n {
            p.push(format!(
                "{key}.to = {} is not a node (nodes are 0..={n})",
                e.to
            ));
        }
        if e.to == 0 {
            p.push(format!(
                "{key}: edge {} -> 0 enters the leader; node 0 hears no one",
                e.from
            ));
        }
        if e.from == e.to {
            p.push(format!("{key}: self-loop {} -> {}", e.from, e.to));
        }
        if !(e.weight > 0.0 && e.weight.is_finite()) {
            p.push(format!(
                "{key}.weight must be > 0 and finite (got {})",
                e.weight
            ));
        }
        for k in e.unknown.keys() {
            p.push(format!(
                "{key}: unknown key `{k}` (an edge takes from, to, weight and the keys of [channel]: model, delay_s, sound_speed_m_s, bitrate_bps, period_s, loss, loss_range_m, loss_range_width_m)"
            ));
        }
        e.link.check(&key, p);
        if p.0.len() == before {
            let list = &mut in_edges[e.to as usize];
            if list.iter().any(|x| x.from == e.from) {
                p.push(format!("{key}: duplicate edge {} -> {}", e.from, e.to));
            } else {
                list.push(InEdge {
                    from: e.from,
                    weight: e.weight,
                    link: e.link,
                    key: format!("{key} ({} -> {})", e.from, e.to),
                });
            }
        }
    }
    for list in &mut in_edges {
        list.sort_by_key(|x| x.from);
    }
    in_edges
}

/// The agents of a graph (given by its in-edge lists) not reachable from node 0.
fn unreachable_from_leader<'a>(
    n: usize,
    hears: impl Fn(usize) -> Box<dyn Iterator<Item = u32> + 'a>,
) -> Vec<u32> {
    let mut reached = vec![false; n + 1];
    reached[0] = true;
    let mut frontier = vec![0u32];
    while let Some(j) = frontier.pop() {
        for (i, seen) in reached.iter_mut().enumerate().skip(1) {
            if !*seen && hears(i).any(|k| k == j) {
                *seen = true;
                frontier.push(i as u32);
            }
        }
    }
    (1..=n as u32).filter(|&i| !reached[i as usize]).collect()
}

fn no_tree(unreachable: &[u32]) -> String {
    let names: Vec<String> = unreachable.iter().map(u32::to_string).collect();
    format!(
        "no directed spanning tree rooted at the leader (Assumption 2): agent(s) {} cannot be reached from node 0",
        names.join(", ")
    )
}

impl Topology {
    /// Parses and validates topology TOML; `file` names it in errors.
    pub fn from_toml(text: &str, file: &str) -> Result<Self, TopologyError> {
        let parsed: TopologyFile = toml::from_str(text).map_err(|e| TopologyError::Parse {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        Self::new(parsed, file)
    }

    /// Reads, parses and validates a topology file.
    pub fn load(path: &Path) -> Result<Self, TopologyError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| TopologyError::Read {
            file: file.clone(),
            source,
        })?;
        Self::from_toml(&text, &file)
    }

    /// Validates a parsed topology; `file` names it in errors.
    pub fn new(parsed: TopologyFile, file: &str) -> Result<Self, TopologyError> {
        let invalid = |problems| TopologyError::Invalid {
            file: file.to_string(),
            problems,
        };
        let n = parsed.agents;
        let mut p = Problems::default();
        if n == 0 || n > 10_000 {
            p.push(format!("agents must be in 1..=10000 (got {n})"));
            return Err(invalid(p.0));
        }
        let mut epochs = Vec::new();
        if parsed.epochs.is_empty() {
            let in_edges = check_edges(&parsed.edges, n, "edges", &mut p);
            epochs.push(Epoch {
                from_s: 0.0,
                key: "the graph".into(),
                in_edges,
            });
        } else {
            if !parsed.edges.is_empty() {
                p.push("give the edges either as [[edges]] or in [[epochs]], not both");
            }
            let mut last = f64::NEG_INFINITY;
            for (e, ep) in parsed.epochs.iter().enumerate() {
                let key = format!("epochs[{e}]");
                if e == 0 && ep.from_s != 0.0 {
                    p.push(format!(
                        "{key}.from_s must be 0: the first epoch starts the run (got {})",
                        ep.from_s
                    ));
                } else if !(ep.from_s > last && ep.from_s.is_finite()) {
                    p.push(format!(
                        "{key}.from_s must be finite and after epochs[{}].from_s = {last} (got {})",
                        e.saturating_sub(1),
                        ep.from_s
                    ));
                }
                last = ep.from_s;
                let in_edges = check_edges(&ep.edges, n, &format!("{key}.edges"), &mut p);
                epochs.push(Epoch {
                    from_s: ep.from_s,
                    key: format!("{key} (from_s = {})", ep.from_s),
                    in_edges,
                });
            }
        }
        if let Some(t) = parsed.jointly_connected_dwell_s {
            if parsed.epochs.is_empty() {
                p.push("jointly_connected_dwell_s is for a switching graph ([[epochs]])");
            }
            p.positive("jointly_connected_dwell_s", t);
        }
        if !p.0.is_empty() {
            return Err(invalid(p.0));
        }
        let nn = n as usize;
        for (e, ep) in epochs.iter().enumerate() {
            match parsed.jointly_connected_dwell_s {
                None => {
                    let u = unreachable_from_leader(nn, |i| {
                        Box::new(ep.in_edges[i].iter().map(|x| x.from))
                    });
                    if !u.is_empty() {
                        let what = if parsed.epochs.is_empty() {
                            no_tree(&u)
                        } else {
                            format!("{}: {}", ep.key, no_tree(&u))
                        };
                        p.push(what);
                    }
                }
                Some(t) => {
                    let window: Vec<&Epoch> = epochs[e..]
                        .iter()
                        .take_while(|f| f.from_s < ep.from_s + t)
                        .collect();
                    let u = unreachable_from_leader(nn, |i| {
                        Box::new(
                            window
                                .iter()
                                .flat_map(move |f| f.in_edges[i].iter().map(|x| x.from)),
                        )
                    });
                    if !u.is_empty() {
                        p.push(format!(
                            "{}: the union of the graphs in [{}, {}) s (jointly_connected_dwell_s = {t}) has {}",
                            ep.key,
                            ep.from_s,
                            ep.from_s + t,
                            no_tree(&u)
                        ));
                    }
                }
            }
        }
        if !p.0.is_empty() {
            return Err(invalid(p.0));
        }
        let mut in_neighbours: Vec<Vec<(u32, f64)>> = vec![Vec::new(); nn + 1];
        for ep in &epochs {
            for (i, list) in ep.in_edges.iter().enumerate() {
                for x in list {
                    if !in_neighbours[i].iter().any(|(j, _)| *j == x.from) {
                        in_neighbours[i].push((x.from, x.weight));
                    }
                }
            }
        }
        for list in &mut in_neighbours {
            list.sort_by_key(|(j, _)| *j);
        }
        Ok(Topology {
            file: parsed,
            epochs,
            in_neighbours,
        })
    }

    /// A directed ring of `n` agents with the leader feeding agent 1 (the default topology
    /// generalised): edges 0→1, i→i+1, n→1, weights 1.
    pub fn ring(n: u32) -> Self {
        let edge = |from, to| Edge {
            from,
            to,
            weight: 1.0,
            link: LinkParams::default(),
            unknown: Default::default(),
        };
        let mut edges = vec![edge(0, 1)];
        edges.extend(
            (1..=n)
                .map(|i| edge(i, i % n + 1))
                .filter(|e| e.from != e.to),
        );
        let file = TopologyFile {
            name: Some(format!("ring-{n}")),
            agents: n,
            jointly_connected_dwell_s: None,
            edges,
            epochs: Vec::new(),
        };
        Self::new(file, &format!("<generated ring of {n}>")).expect("a ring is a valid topology")
    }

    /// N, the number of agents.
    pub fn agents(&self) -> u32 {
        self.file.agents
    }

    /// The optional name given in the file.
    pub fn name(&self) -> Option<&str> {
        self.file.name.as_deref()
    }

    /// The topology as written (for `resolved.toml`).
    pub fn file(&self) -> &TopologyFile {
        &self.file
    }

    /// Whether the edge set switches ([[epochs]]).
    pub fn is_switching(&self) -> bool {
        self.epochs.len() > 1
    }

    /// The nodes agent `i` hears in some epoch, with weights aᵢⱼ (of the first epoch with
    /// the edge), in ascending j: for a static graph, its in-neighbours.
    pub fn in_neighbours(&self, i: u32) -> &[(u32, f64)] {
        &self.in_neighbours[i as usize]
    }

    /// The agents that hear node `j` in some epoch, in ascending order.
    pub fn out_neighbours(&self, j: u32) -> Vec<u32> {
        (1..=self.agents())
            .filter(|&i| self.in_neighbours(i).iter().any(|(k, _)| *k == j))
            .collect()
    }

    /// aᵢⱼ (0 where there is no edge) in the first epoch, for i, j in 0..=N.
    pub fn weight(&self, i: u32, j: u32) -> f64 {
        self.epochs[0].in_edges[i as usize]
            .iter()
            .find(|x| x.from == j)
            .map_or(0.0, |x| x.weight)
    }

    /// The links into agent `i` over every epoch, each with the scenario's `defaults`
    /// overridden by the edge's own keys, at step `dt` (the channel of [`crate::channel`]).
    /// Errors name the epoch or edge and the key.
    pub fn links_into(
        &self,
        i: u32,
        defaults: &LinkParams,
        dt: f64,
    ) -> Result<LinksInto, Vec<String>> {
        let mut problems = Vec::new();
        let nodes: Vec<u32> = self.in_neighbours(i).iter().map(|(j, _)| *j).collect();
        let mut epoch_starts = Vec::with_capacity(self.epochs.len());
        let mut edges = Vec::with_capacity(self.epochs.len());
        for ep in &self.epochs {
            let start = if ep.from_s == 0.0 {
                0
            } else {
                match whole_steps(ep.from_s, dt) {
                    Some(k) => k,
                    None => {
                        problems.push(format!(
                            "{}: from_s must be a whole number of steps of dt_s = {dt}",
                            ep.key
                        ));
                        0
                    }
                }
            };
            epoch_starts.push(start);
            let row = nodes
                .iter()
                .map(|&j| {
                    let x = ep.in_edges[i as usize].iter().find(|x| x.from == j)?;
                    match Link::resolve(j, i, &x.link.over(defaults), dt, &x.key) {
                        Ok(l) => Some((x.weight, l)),
                        Err(e) => {
                            problems.push(e);
                            None
                        }
                    }
                })
                .collect();
            edges.push(row);
        }
        if problems.is_empty() {
            Ok(LinksInto {
                nodes,
                epoch_starts,
                edges,
            })
        } else {
            Err(problems)
        }
    }

    /// H of eq. (laplacian) of the first epoch: the Laplacian restricted to the followers
    /// plus Ψ = diag(aᵢ₀), an N×N matrix (row i−1 for agent i).
    pub fn h_matrix(&self) -> nalgebra::DMatrix<f64> {
        let n = self.agents() as usize;
        let mut h = nalgebra::DMatrix::zeros(n, n);
        for i in 1..=n {
            for x in &self.epochs[0].in_edges[i] {
                h[(i - 1, i - 1)] += x.weight;
                if x.from > 0 {
                    h[(i - 1, x.from as usize - 1)] -= x.weight;
                }
            }
        }
        h
    }

    /// The smallest real part of H's eigenvalues: the slowest decay rate of the observer's
    /// consensus error per unit β (model-decisions §6).
    pub fn slowest_consensus_rate(&self) -> f64 {
        self.h_matrix()
            .complex_eigenvalues()
            .iter()
            .map(|l| l.re)
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn topo(text: &str) -> Result<Topology, TopologyError> {
        Topology::from_toml(text, "t.toml")
    }

    #[test]
    fn ring_in_and_out_neighbours() {
        let t = topo(include_str!("../topologies/ring.toml")).unwrap();
        assert_eq!(t.agents(), 5);
        assert_eq!(t.in_neighbours(1), &[(0, 1.0), (5, 1.0)]);
        assert_eq!(t.in_neighbours(3), &[(2, 1.0)]);
        assert_eq!(t.out_neighbours(0), vec![1]);
        assert_eq!(t.out_neighbours(5), vec![1]);
        assert_eq!(t.weight(2, 1), 1.0);
        assert_eq!(t.weight(1, 2), 0.0);
    }

    #[test]
    fn slowest_rates_match_model_decisions() {
        // Ring: the root of mu^5 + mu^4 = 1 gives lambda = 1 - mu ~ 0.143 (§6).
        let ring = topo(include_str!("../topologies/ring.toml")).unwrap();
        let lam = ring.slowest_consensus_rate();
        let mu = 1.0 - lam;
        assert!(
            (mu.powi(5) + mu.powi(4) - 1.0).abs() < 1e-9,
            "lambda = {lam}"
        );
        assert!((lam - 0.1433).abs() < 1e-3, "lambda = {lam}");
        // Chain: all eigenvalues are 1.
        let chain = topo(include_str!("../topologies/chain.toml")).unwrap();
        assert!((chain.slowest_consensus_rate() - 1.0).abs() < 1e-6);
        let star = topo(include_str!("../topologies/star.toml")).unwrap();
        assert!((star.slowest_consensus_rate() - 1.0).abs() < 1e-12);
        let und = topo(include_str!("../topologies/ring-undirected.toml")).unwrap();
        assert!(und.slowest_consensus_rate() > 0.0);
    }

    fn problems(r: Result<Topology, TopologyError>) -> Vec<String> {
        match r {
            Err(TopologyError::Invalid { file, problems }) => {
                assert_eq!(file, "t.toml");
                problems
            }
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    #[test]
    fn rejects_edge_into_leader_self_loop_and_bad_weight() {
        let p = problems(topo(
            "agents = 2\n[[edges]]\nfrom = 1\nto = 0\n[[edges]]\nfrom = 2\nto = 2\n\
             [[edges]]\nfrom = 0\nto = 1\nweight = -1\n[[edges]]\nfrom = 0\nto = 2\nweight = nan\n",
        ));
        assert!(
            p.iter()
                .any(|m| m.contains("edges[0]") && m.contains("enters the leader")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.contains("edges[1]") && m.contains("self-loop")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.contains("edges[2].weight") && m.contains("-1")),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|m| m.contains("edges[3].weight") && m.contains("NaN")),
            "{p:?}"
        );
    }

    #[test]
    fn rejects_out_of_range_and_duplicates() {
        let p = problems(topo(
            "agents = 2\n[[edges]]\nfrom = 0\nto = 3\n[[edges]]\nfrom = 0\nto = 1\n[[edges]]\nfrom = 0\nto = 1\n",
        ));
        assert!(p.iter().any(|m| m.contains("edges[0].to = 3")), "{p:?}");
        assert!(
            p.iter()
                .any(|m| m.contains("edges[2]") && m.contains("duplicate")),
            "{p:?}"
        );
    }

    #[test]
    fn names_unreachable_agents() {
        // 0 -> 1 -> 2, and 3 <-> 4 on their own.
        let p = problems(topo(
            "agents = 4\n[[edges]]\nfrom = 0\nto = 1\n[[edges]]\nfrom = 1\nto = 2\n\
             [[edges]]\nfrom = 3\nto = 4\n[[edges]]\nfrom = 4\nto = 3\n",
        ));
        assert_eq!(p.len(), 1);
        assert!(p[0].contains("agent(s) 3, 4 cannot be reached"), "{p:?}");
    }

    #[test]
    fn rejects_unknown_keys_with_file_name() {
        let e = topo("agents = 1\nnodes = 2\n").unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("t.toml: "), "{msg}");
        assert!(msg.contains("nodes"), "{msg}");
        let e = topo("agents = 1\n[[edges]]\nfrom = 0\nto = 1\nwieght = 2\n").unwrap_err();
        assert!(e.to_string().contains("wieght"), "{e}");
    }

    const SWITCHING: &str = "agents = 3\n\
        [[epochs]]\nfrom_s = 0.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }, { from = 2, to = 3 }]\n\
        [[epochs]]\nfrom_s = 10.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }]\n\
        [[epochs]]\nfrom_s = 12.0\nedges = [{ from = 0, to = 3 }, { from = 3, to = 2 }, { from = 2, to = 1 }]\n";

    #[test]
    fn every_epoch_must_be_connected_unless_a_dwell_window_is_given() {
        let p = problems(topo(SWITCHING));
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(
            p[0].starts_with("epochs[1] (from_s = 10): no directed spanning tree")
                && p[0].contains("agent(s) 3 cannot be reached"),
            "{p:?}"
        );
        // Jointly connected over 4 s: epoch 1's window [10, 14) holds epoch 2 too.
        let t = topo(&format!("jointly_connected_dwell_s = 4.0\n{SWITCHING}")).unwrap();
        assert!(t.is_switching());
        assert_eq!(t.in_neighbours(1), &[(0, 1.0), (2, 1.0)]);
        assert_eq!(t.out_neighbours(2), vec![1, 3]);
        // Over 1 s it is not.
        let p = problems(topo(&format!(
            "jointly_connected_dwell_s = 1.0\n{SWITCHING}"
        )));
        assert!(
            p.len() == 1
                && p[0].contains("epochs[1] (from_s = 10): the union of the graphs in [10, 11) s"),
            "{p:?}"
        );
    }

    #[test]
    fn epochs_must_start_at_zero_ascend_and_not_mix_with_edges() {
        let p = problems(topo(
            "agents = 1\n[[edges]]\nfrom = 0\nto = 1\n\
             [[epochs]]\nfrom_s = 1.0\nedges = [{ from = 0, to = 1 }]\n\
             [[epochs]]\nfrom_s = 0.5\nedges = [{ from = 0, to = 1 }]\n",
        ));
        assert!(
            p.iter()
                .any(|m| m.contains("either as [[edges]] or in [[epochs]]")),
            "{p:?}"
        );
        assert!(
            p.iter().any(|m| m.contains("epochs[0].from_s must be 0")),
            "{p:?}"
        );
        assert!(
            p.iter().any(|m| m.contains(
                "epochs[1].from_s must be finite and after epochs[0].from_s = 1 (got 0.5)"
            )),
            "{p:?}"
        );
        let p = problems(topo(
            "agents = 1\njointly_connected_dwell_s = 2.0\n[[edges]]\nfrom = 0\nto = 1\n",
        ));
        assert!(p[0].contains("is for a switching graph"), "{p:?}");
    }

    #[test]
    fn an_edge_takes_link_keys_and_they_resolve_over_the_defaults() {
        let t =
            topo("agents = 1\n[[edges]]\nfrom = 0\nto = 1\nloss = 0.25\ndelay_s = 0.5\n").unwrap();
        let defaults = LinkParams {
            loss: Some(0.1),
            period_s: Some(0.2),
            ..Default::default()
        };
        let into = t.links_into(1, &defaults, 0.1).unwrap();
        let (w, l) = into.edges[0][0].unwrap();
        assert_eq!(w, 1.0);
        assert_eq!((l.loss, l.period_steps), (0.25, 2));
        assert_eq!(l.delay_s(0.0), 0.5);
        // Written back as given.
        let text = toml::to_string(t.file()).unwrap();
        assert!(
            text.contains("loss = 0.25") && !text.contains("unknown"),
            "{text}"
        );
    }
}
