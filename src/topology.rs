//! The communication graph G (section 2.1, Assumption 2, eq. laplacian).
//!
//! Nodes are 0..=N: node 0 is the virtual leader, nodes 1..=N are the agents. A directed
//! weighted edge j → i with weight aᵢⱼ > 0 means *agent i hears node j*: j's observer
//! estimate enters i's observer (eqs. DAO and adaptation law). This is the only
//! communication in the system.
//!
//! Contract of [`Topology::new`] (run by [`Topology::from_toml`]): every node index is in
//! 0..=N, no edge enters the leader, no self-loops or duplicate edges, weights finite and
//! positive, and G has a directed spanning tree rooted at 0 (Assumption 2); an error names the
//! unreachable agents.
//!
//! File format (TOML, unknown keys rejected):
//! ```toml
//! agents = 5                  # N
//! [[edges]]
//! from = 0                    # j
//! to = 1                      # i (i hears j)
//! weight = 1.0                # a_ij > 0, default 1
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::scenario::bullet_list;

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
    /// Directed edges j → i (i hears j).
    #[serde(default)]
    pub edges: Vec<Edge>,
}

/// A directed edge `from` → `to`: agent `to` hears node `from` with weight a_to,from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Edge {
    /// The node heard, j (0 = the leader).
    pub from: u32,
    /// The hearing agent, i (never 0).
    pub to: u32,
    /// aᵢⱼ > 0. Default 1.
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

/// A validated communication graph.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    file: TopologyFile,
    /// in_neighbours[i] = [(j, aᵢⱼ)] sorted by j, for i in 0..=N (empty for 0).
    in_neighbours: Vec<Vec<(u32, f64)>>,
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
        let mut problems = Vec::new();
        if n == 0 || n > 10_000 {
            problems.push(format!("agents must be in 1..=10000 (got {n})"));
            return Err(invalid(problems));
        }
        let mut in_neighbours: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n as usize + 1];
        for (k, e) in parsed.edges.iter().enumerate() {
            let key = format!("edges[{k}]");
            let mut ok = true;
            if e.from > n {
                problems.push(format!(
                    "{key}.from = {} is not a node (nodes are 0..={n})",
                    e.from
                ));
                ok = false;
            }
            if e.to > n {
                problems.push(format!(
                    "{key}.to = {} is not a node (nodes are 0..={n})",
                    e.to
                ));
                ok = false;
            }
            if e.to == 0 {
                problems.push(format!(
                    "{key}: edge {} -> 0 enters the leader; node 0 hears no one",
                    e.from
                ));
                ok = false;
            }
            if e.from == e.to {
                problems.push(format!("{key}: self-loop {} -> {}", e.from, e.to));
                ok = false;
            }
            if !(e.weight > 0.0 && e.weight.is_finite()) {
                problems.push(format!(
                    "{key}.weight must be > 0 and finite (got {})",
                    e.weight
                ));
                ok = false;
            }
            if ok {
                let list = &mut in_neighbours[e.to as usize];
                if list.iter().any(|(j, _)| *j == e.from) {
                    problems.push(format!("{key}: duplicate edge {} -> {}", e.from, e.to));
                } else {
                    list.push((e.from, e.weight));
                }
            }
        }
        if !problems.is_empty() {
            return Err(invalid(problems));
        }
        for list in &mut in_neighbours {
            list.sort_by_key(|(j, _)| *j);
        }
        let topo = Topology {
            file: parsed,
            in_neighbours,
        };
        let unreachable = topo.unreachable_from_leader();
        if !unreachable.is_empty() {
            let names: Vec<String> = unreachable.iter().map(u32::to_string).collect();
            return Err(invalid(vec![format!(
                "no directed spanning tree rooted at the leader (Assumption 2): agent(s) {} cannot be reached from node 0",
                names.join(", ")
            )]));
        }
        Ok(topo)
    }

    /// A directed ring of `n` agents with the leader feeding agent 1 (the default topology
    /// generalised): edges 0→1, i→i+1, n→1, weights 1.
    pub fn ring(n: u32) -> Self {
        let mut edges = vec![Edge {
            from: 0,
            to: 1,
            weight: 1.0,
        }];
        edges.extend(
            (1..=n)
                .map(|i| Edge {
                    from: i,
                    to: i % n + 1,
                    weight: 1.0,
                })
                .filter(|e| e.from != e.to),
        );
        let file = TopologyFile {
            name: Some(format!("ring-{n}")),
            agents: n,
            edges,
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

    /// The nodes agent `i` hears, with weights aᵢⱼ, in ascending j.
    pub fn in_neighbours(&self, i: u32) -> &[(u32, f64)] {
        &self.in_neighbours[i as usize]
    }

    /// The agents that hear node `j`, in ascending order.
    pub fn out_neighbours(&self, j: u32) -> Vec<u32> {
        (1..=self.agents())
            .filter(|&i| self.in_neighbours(i).iter().any(|(k, _)| *k == j))
            .collect()
    }

    /// aᵢⱼ (0 where there is no edge), for i, j in 0..=N.
    pub fn weight(&self, i: u32, j: u32) -> f64 {
        self.in_neighbours[i as usize]
            .iter()
            .find(|(k, _)| *k == j)
            .map_or(0.0, |(_, w)| *w)
    }

    /// H of eq. (laplacian): the Laplacian restricted to the followers plus Ψ = diag(aᵢ₀),
    /// an N×N matrix (row i−1 for agent i).
    pub fn h_matrix(&self) -> nalgebra::DMatrix<f64> {
        let n = self.agents() as usize;
        let mut h = nalgebra::DMatrix::zeros(n, n);
        for i in 1..=n {
            for &(j, w) in &self.in_neighbours[i] {
                h[(i - 1, i - 1)] += w;
                if j > 0 {
                    h[(i - 1, j as usize - 1)] -= w;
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

    fn unreachable_from_leader(&self) -> Vec<u32> {
        let n = self.agents() as usize;
        let mut reached = vec![false; n + 1];
        reached[0] = true;
        let mut frontier = vec![0u32];
        while let Some(j) = frontier.pop() {
            for (i, seen) in reached.iter_mut().enumerate().skip(1) {
                if !*seen && self.in_neighbours[i].iter().any(|(k, _)| *k == j) {
                    *seen = true;
                    frontier.push(i as u32);
                }
            }
        }
        (1..=n as u32).filter(|&i| !reached[i as usize]).collect()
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
}
