//! Generated graphs: a topology named on the command line or in a sweep instead of a file.
//!
//! | name | edges (j → i: agent i hears node j), every weight 1 |
//! |---|---|
//! | `ring:N` | 0 → 1, i → i + 1, N → 1 (`topologies/ring.toml` for N = 5) |
//! | `chain:N` | 0 → 1, i → i + 1 (`topologies/chain.toml` for N = 5) |
//! | `star:N` | 0 → i for every agent (`topologies/star.toml` for N = 5) |
//! | `complete:N` | every node to every agent: 0 → i and j → i for all j ≠ i |
//! | `random:N:P:SEED` | 0 → 1, and each of the N(N − 1) directed edges j → i between agents with probability P (Erdős–Rényi), drawn from the seeded generator ([`crate::world::random`], keyed by SEED and the edge) |
//!
//! A generated graph goes through the same validation as a file ([`Topology::new`]): a random
//! graph without a spanning tree rooted at 0 is refused, naming the agents node 0 cannot
//! reach. Its `name` (and the run's topology source) is the canonical spec, e.g. `ring:10`,
//! and it is written out to `resolved.toml` edge by edge, like a file.

use std::fmt;

use super::{Edge, Topology, TopologyError, TopologyFile};
use crate::world::channel::LinkParams;
use crate::world::random::{Purpose, draws, edge_id};

/// The generators' names, as a spec begins (`ring:…`).
pub const GENERATORS: [&str; 5] = ["ring", "chain", "star", "complete", "random"];

/// A generated topology (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Generated {
    /// `ring:N`.
    Ring(u32),
    /// `chain:N`.
    Chain(u32),
    /// `star:N`.
    Star(u32),
    /// `complete:N`.
    Complete(u32),
    /// `random:N:P:SEED`.
    Random {
        /// N.
        agents: u32,
        /// The probability of each edge between agents.
        p: f64,
        /// The seed of the draws.
        seed: u64,
    },
}

fn bad(spec: &str, why: String) -> TopologyError {
    TopologyError::Invalid {
        file: spec.to_string(),
        problems: vec![why],
    }
}

fn agents_of(spec: &str, s: &str) -> Result<u32, TopologyError> {
    match s.parse::<u32>() {
        Ok(n) if (1..=super::MAX_AGENTS).contains(&n) => Ok(n),
        _ => Err(bad(
            spec,
            format!(
                "the number of agents N must be a whole number in 1..={} (got {s:?})",
                super::MAX_AGENTS
            ),
        )),
    }
}

impl Generated {
    /// `None` if `spec` does not begin with a generator's name and a colon (then it is a
    /// file path); otherwise the generator, or an error naming the spec and the bad part.
    pub fn parse(spec: &str) -> Option<Result<Self, TopologyError>> {
        let (name, rest) = spec.split_once(':')?;
        if !GENERATORS.contains(&name) {
            return None;
        }
        let parts: Vec<&str> = rest.split(':').collect();
        let usage = |what: &str| {
            Err(bad(
                spec,
                format!("a generated topology is {what} (got {spec:?})"),
            ))
        };
        Some(match (name, parts.as_slice()) {
            ("random", [n, p, seed]) => (|| {
                let agents = agents_of(spec, n)?;
                let p = match p.parse::<f64>() {
                    Ok(x) if (0.0..=1.0).contains(&x) => x,
                    _ => {
                        return Err(bad(
                            spec,
                            format!("the edge probability P must be in [0, 1] (got {p:?})"),
                        ));
                    }
                };
                let seed = seed.parse::<u64>().map_err(|_| {
                    bad(
                        spec,
                        format!("SEED must be a whole number >= 0 (got {seed:?})"),
                    )
                })?;
                Ok(Generated::Random { agents, p, seed })
            })(),
            ("random", _) => usage("random:N:P:SEED"),
            (_, [n]) => agents_of(spec, n).map(|n| match name {
                "ring" => Generated::Ring(n),
                "chain" => Generated::Chain(n),
                "star" => Generated::Star(n),
                _ => Generated::Complete(n),
            }),
            _ => usage(&format!("{name}:N")),
        })
    }

    /// N.
    pub fn agents(&self) -> u32 {
        match *self {
            Generated::Ring(n)
            | Generated::Chain(n)
            | Generated::Star(n)
            | Generated::Complete(n) => n,
            Generated::Random { agents, .. } => agents,
        }
    }

    /// The directed edges (from, to), in a fixed order.
    fn edges(&self) -> Vec<(u32, u32)> {
        let n = self.agents();
        match *self {
            Generated::Ring(_) => std::iter::once((0, 1))
                .chain((1..=n).map(|i| (i, i % n + 1)).filter(|(j, i)| j != i))
                .collect(),
            Generated::Chain(_) => (0..n).map(|j| (j, j + 1)).collect(),
            Generated::Star(_) => (1..=n).map(|i| (0, i)).collect(),
            Generated::Complete(_) => (1..=n)
                .flat_map(|i| (0..=n).filter(move |&j| j != i).map(move |j| (j, i)))
                .collect(),
            Generated::Random { p, seed, .. } => {
                let mut e = vec![(0, 1)];
                for i in 1..=n {
                    for j in (1..=n).filter(|&j| j != i) {
                        if draws(seed, Purpose::Graph, edge_id(j, i), 0).uniform() < p {
                            e.push((j, i));
                        }
                    }
                }
                e
            }
        }
    }

    /// The agents node 0 cannot reach in this graph (none: it has a directed spanning tree
    /// rooted at the leader, Assumption 2), ascending.
    pub fn unreachable(&self) -> Vec<u32> {
        let n = self.agents() as usize;
        let edges = self.edges();
        super::unreachable_from_leader(n, |i| {
            Box::new(
                edges
                    .clone()
                    .into_iter()
                    .filter(move |&(_, to)| to as usize == i)
                    .map(|(from, _)| from),
            )
        })
    }

    /// The graph, validated like a file (named by its spec in errors).
    pub fn topology(&self) -> Result<Topology, TopologyError> {
        let name = self.to_string();
        let file = TopologyFile {
            name: Some(name.clone()),
            agents: self.agents(),
            jointly_connected_dwell_s: None,
            edges: self
                .edges()
                .into_iter()
                .map(|(from, to)| Edge {
                    from,
                    to,
                    weight: 1.0,
                    link: LinkParams::default(),
                    unknown: Default::default(),
                })
                .collect(),
            epochs: Vec::new(),
        };
        Topology::new(file, &name)
    }
}

impl fmt::Display for Generated {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Generated::Ring(n) => write!(f, "ring:{n}"),
            Generated::Chain(n) => write!(f, "chain:{n}"),
            Generated::Star(n) => write!(f, "star:{n}"),
            Generated::Complete(n) => write!(f, "complete:{n}"),
            Generated::Random { agents, p, seed } => write!(f, "random:{agents}:{p}:{seed}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> Topology {
        Topology::from_toml(text, "t.toml").unwrap()
    }

    fn same_graph(a: &Topology, b: &Topology) {
        assert_eq!(a.agents(), b.agents());
        for i in 0..=a.agents() {
            assert_eq!(a.in_neighbours(i), b.in_neighbours(i), "agent {i}");
        }
    }

    #[test]
    fn ring_chain_and_star_of_five_are_the_shipped_files() {
        let g = |s: &str| Topology::from_arg(s).unwrap();
        same_graph(
            &g("ring:5"),
            &file(include_str!("../../../topologies/ring.toml")),
        );
        same_graph(
            &g("chain:5"),
            &file(include_str!("../../../topologies/chain.toml")),
        );
        same_graph(
            &g("star:5"),
            &file(include_str!("../../../topologies/star.toml")),
        );
        assert_eq!(g("ring:5").name(), Some("ring:5"));
    }

    #[test]
    fn complete_has_every_edge_into_every_agent() {
        let t = Topology::from_arg("complete:4").unwrap();
        for i in 1..=4 {
            let heard: Vec<u32> = t.in_neighbours(i).iter().map(|(j, _)| *j).collect();
            let want: Vec<u32> = (0..=4).filter(|&j| j != i).collect();
            assert_eq!(heard, want);
        }
    }

    #[test]
    fn random_graphs_follow_their_seed_and_probability() {
        let g = |s: &str| Generated::parse(s).unwrap().unwrap();
        let a = g("random:30:0.2:7").edges();
        assert_eq!(a, g("random:30:0.2:7").edges());
        assert_ne!(a, g("random:30:0.2:8").edges());
        assert_eq!(a[0], (0, 1));
        // 870 possible edges between agents at P = 0.2: 174 expected, sd 11.8.
        let between = a.len() - 1;
        assert!((130..=220).contains(&between), "{between} edges");
        assert_eq!(g("random:6:0:1").edges(), vec![(0, 1)]);
        assert_eq!(g("random:6:1:1").edges().len(), 1 + 30);
    }

    #[test]
    fn a_random_graph_without_spanning_tree_is_refused_naming_the_agents() {
        // With P = 0 only agent 1 is reached.
        let e = Topology::from_arg("random:4:0:3").unwrap_err().to_string();
        assert!(
            e.starts_with("random:4:0:3: invalid topology")
                && e.contains("agent(s) 2, 3, 4 cannot be reached from node 0"),
            "{e}"
        );
    }

    #[test]
    fn bad_specs_name_the_part_and_files_stay_files() {
        let e = |s: &str| Topology::from_arg(s).unwrap_err().to_string();
        assert!(e("ring:0").contains("N must be a whole number in 1..=10000 (got \"0\")"));
        assert!(e("ring:x").contains("(got \"x\")"));
        assert!(e("ring:3:4").contains("is ring:N"), "{}", e("ring:3:4"));
        assert!(e("random:5:1.5:1").contains("P must be in [0, 1] (got \"1.5\")"));
        assert!(e("random:5:0.5").contains("random:N:P:SEED"));
        assert!(e("random:5:0.5:-1").contains("SEED must be a whole number"));
        // Not a generator's name: a path.
        assert!(e("rings:5").contains("rings:5: cannot read topology"));
    }
}
