//! Which host runs which agent when a run spans several machines: hosts that name their
//! agents get those, and the other agents are spread over the other hosts so that few of
//! the graph's edges cross between hosts (every crossing edge carries an estimate over the
//! network each step).
//!
//! **How.** The edges counted are the union over epochs of the agents' edges j → i (i, j ≥ 1;
//! the leader, node 0, is the supervisor's, so its edges cross to whichever host holds the
//! agent), taken as undirected weights (two opposite edges weigh 2). The free agents (those
//! no host names) are split as evenly as possible over the free hosts, the first hosts in
//! file order taking one more where it does not divide (a host can get none: a spare for
//! failover). They are first laid out in depth-first order over the graph from the lowest
//! free agent (preorder, the lowest unvisited neighbour next, the next component from its
//! lowest agent), and cut into consecutive runs of those sizes: a ring or chain gets arcs, a
//! star's hub goes with its first spokes. Then pairs of free agents on different free hosts are swapped
//! while a swap lowers the number of crossing edges, the best swap first (ties to the lowest
//! ids), so a layout that the depth-first order cut badly is repaired (at most
//! [`SWAP_BUDGET`] candidate swaps are weighed: large dense graphs stop early). Everything
//! is deterministic: the same graph and hosts give the same partition.

use std::fmt::Write as _;

use super::Topology;

/// Why the hosts' agent lists do not make a partition.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PartitionError {
    /// No host.
    #[error("no hosts: list at least one [[hosts]] table")]
    NoHosts,
    /// A listed agent that the graph does not have.
    #[error("hosts[{host}].agents: {agent} is not an agent of the topology (agents are 1..={n})")]
    NotAnAgent {
        /// The host's index in the file.
        host: usize,
        /// The agent.
        agent: u32,
        /// N.
        n: u32,
    },
    /// An agent listed by two hosts (or twice by one).
    #[error("hosts[{second}].agents: agent {agent} is already listed by hosts[{first}]")]
    Twice {
        /// The agent.
        agent: u32,
        /// The first host to list it.
        first: usize,
        /// The host that lists it again.
        second: usize,
    },
    /// Every host lists its agents, and some agents are on none.
    #[error(
        "agents {agents:?} are on no host: list them in a host's `agents`, or leave a host's `agents` out so that it takes the rest"
    )]
    Unassigned {
        /// The agents.
        agents: Vec<u32>,
    },
}

/// Agents by host: `hosts[h]` are host h's agents, ascending.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    /// Host h's agents, ascending.
    pub hosts: Vec<Vec<u32>>,
}

impl Partition {
    /// The host of agent `i`.
    pub fn host_of(&self, i: u32) -> Option<usize> {
        self.hosts.iter().position(|a| a.binary_search(&i).is_ok())
    }

    /// The edges j → i between agents on different hosts (union over epochs), by (i, j).
    pub fn cut(&self, t: &Topology) -> Vec<(u32, u32)> {
        let host = self.hosts_by_agent(t.agents());
        let mut cut = Vec::new();
        for i in 1..=t.agents() {
            for &(j, _) in t.in_neighbours(i) {
                if j > 0 && host[j as usize] != host[i as usize] {
                    cut.push((j, i));
                }
            }
        }
        cut
    }

    /// Host index by agent id (index 0 unused).
    fn hosts_by_agent(&self, n: u32) -> Vec<usize> {
        let mut host = vec![usize::MAX; n as usize + 1];
        for (h, agents) in self.hosts.iter().enumerate() {
            for &i in agents {
                host[i as usize] = h;
            }
        }
        host
    }

    /// What the supervisor prints: each host's agents, then the crossing edges.
    pub fn describe(&self, t: &Topology, names: &[&str]) -> String {
        let mut s = String::new();
        for (h, agents) in self.hosts.iter().enumerate() {
            let name = names.get(h).copied().unwrap_or("?");
            let _ = writeln!(s, "host {name}: agents {}", ranges(agents));
        }
        let cut = self.cut(t);
        let edges: usize = (1..=t.agents())
            .map(|i| t.in_neighbours(i).iter().filter(|(j, _)| *j > 0).count())
            .sum();
        let list: Vec<String> = cut.iter().map(|(j, i)| format!("{j}->{i}")).collect();
        let _ = write!(
            s,
            "{} of {edges} edges between agents cross hosts{}",
            cut.len(),
            match list.is_empty() {
                true => String::new(),
                false => format!(": {}", list.join(", ")),
            }
        );
        s
    }
}

/// `1-3, 5, 7-9`.
fn ranges(v: &[u32]) -> String {
    if v.is_empty() {
        return "none".into();
    }
    let mut parts = Vec::new();
    let mut start = v[0];
    for w in v
        .windows(2)
        .map(|w| (w[0], w[1]))
        .chain([(v[v.len() - 1], u32::MAX)])
    {
        if w.1 != w.0 + 1 {
            parts.push(match start == w.0 {
                true => format!("{start}"),
                false => format!("{start}-{}", w.0),
            });
            start = w.1;
        }
    }
    parts.join(", ")
}

/// How many candidate swaps [`partition`] weighs at most (a count, not a time, so the result
/// stays deterministic): a fraction of a second; graphs of a few hundred agents never reach it.
pub const SWAP_BUDGET: u64 = 20_000_000;

/// The partition of `t`'s agents over hosts whose lists are `pinned` (`None`: the host takes
/// a share of the agents no host lists), as the module docs describe.
pub fn partition(t: &Topology, pinned: &[Option<Vec<u32>>]) -> Result<Partition, PartitionError> {
    let n = t.agents();
    if pinned.is_empty() {
        return Err(PartitionError::NoHosts);
    }
    let mut owner = pinned_owners(n, pinned)?;
    let free: Vec<u32> = (1..=n).filter(|&i| owner[i as usize].is_none()).collect();
    let free_hosts: Vec<usize> = (0..pinned.len()).filter(|&h| pinned[h].is_none()).collect();
    if free_hosts.is_empty() && !free.is_empty() {
        return Err(PartitionError::Unassigned { agents: free });
    }
    let w = undirected_weights(t);
    // Depth-first order of the free agents, cut into the free hosts' shares.
    let order = depth_first(&free, &w, &owner);
    deal(&order, &free_hosts, &mut owner);
    swap_while_the_cut_shrinks(&w, &free, pinned, &mut owner);
    let mut out = vec![Vec::new(); pinned.len()];
    for i in 1..=n {
        out[placed(&owner, i)].push(i);
    }
    Ok(Partition { hosts: out })
}

/// The host of every agent the lists `pinned` name, by agent id (index 0 unused; `None`:
/// free), checking that each names agents of the graph, none twice.
fn pinned_owners(
    n: u32,
    pinned: &[Option<Vec<u32>>],
) -> Result<Vec<Option<usize>>, PartitionError> {
    let mut owner: Vec<Option<usize>> = vec![None; n as usize + 1];
    for (h, list) in pinned.iter().enumerate() {
        for &i in list.iter().flatten() {
            if i == 0 || i > n {
                return Err(PartitionError::NotAnAgent {
                    host: h,
                    agent: i,
                    n,
                });
            }
            if let Some(first) = owner[i as usize] {
                return Err(PartitionError::Twice {
                    agent: i,
                    first,
                    second: h,
                });
            }
            owner[i as usize] = Some(h);
        }
    }
    Ok(owner)
}

/// Undirected weights between agents over the union of the epochs' edges j → i (i, j ≥ 1):
/// `w[i] = [(j, count)]`, ascending in j.
fn undirected_weights(t: &Topology) -> Vec<Vec<(u32, u32)>> {
    let n = t.agents();
    let mut w: Vec<Vec<(u32, u32)>> = vec![Vec::new(); n as usize + 1];
    let mut add = |a: u32, b: u32| match w[a as usize].iter_mut().find(|(k, _)| *k == b) {
        Some(e) => e.1 += 1,
        None => w[a as usize].push((b, 1)),
    };
    for i in 1..=n {
        for &(j, _) in t.in_neighbours(i) {
            if j > 0 {
                add(i, j);
                add(j, i);
            }
        }
    }
    for l in &mut w {
        l.sort_unstable();
    }
    w
}

/// The free agents (`owner` `None`) in depth-first preorder over `w`, the lowest unvisited
/// neighbour next, each component from its lowest agent.
fn depth_first(free: &[u32], w: &[Vec<(u32, u32)>], owner: &[Option<usize>]) -> Vec<u32> {
    let mut order = Vec::with_capacity(free.len());
    let mut seen = vec![false; owner.len()];
    for &start in free {
        if seen[start as usize] {
            continue;
        }
        let mut stack = vec![start];
        while let Some(a) = stack.pop() {
            if std::mem::replace(&mut seen[a as usize], true) {
                continue;
            }
            order.push(a);
            // Pushed in descending order: the lowest neighbour is visited next.
            for &(b, _) in w[a as usize].iter().rev() {
                if owner[b as usize].is_none() && !seen[b as usize] {
                    stack.push(b);
                }
            }
        }
    }
    order
}

/// Gives the free hosts consecutive runs of `order`, as even as can be, the first hosts one
/// more where it does not divide.
fn deal(order: &[u32], free_hosts: &[usize], owner: &mut [Option<usize>]) {
    let (share, extra) = match free_hosts.len() {
        0 => (0, 0),
        k => (order.len() / k, order.len() % k),
    };
    let mut at = 0;
    for (r, &h) in free_hosts.iter().enumerate() {
        let size = share + usize::from(r < extra);
        for &a in &order[at..at + size] {
            owner[a as usize] = Some(h);
        }
        at += size;
    }
}

/// The host of agent `a`, which has one by now.
fn placed(owner: &[Option<usize>], a: u32) -> usize {
    owner[a as usize].expect("every agent placed")
}

/// Swaps pairs of free agents on different free hosts while a swap lowers the cut, the best
/// swap first (ties to the lowest ids), weighing at most [`SWAP_BUDGET`] candidates.
fn swap_while_the_cut_shrinks(
    w: &[Vec<(u32, u32)>],
    free: &[u32],
    pinned: &[Option<Vec<u32>>],
    owner: &mut [Option<usize>],
) {
    // conn[a][h]: a's weight to host h's agents.
    let hosts = pinned.len();
    let mut conn = vec![vec![0i64; hosts]; w.len()];
    for (a, l) in w.iter().enumerate().skip(1) {
        for &(b, c) in l {
            conn[a][placed(owner, b)] += i64::from(c);
        }
    }
    let movable = |h: usize| pinned[h].is_none();
    let mut evaluated = 0u64;
    'swaps: for _ in 0..4 * free.len() {
        let mut best: Option<(i64, u32, u32)> = None;
        'search: for &a in free {
            let p = placed(owner, a);
            for q in (0..hosts).filter(|&q| q != p && movable(q) && conn[a as usize][q] > 0) {
                for &b in free.iter().filter(|&&b| placed(owner, b) == q) {
                    let wab = w[a as usize]
                        .binary_search_by_key(&b, |e| e.0)
                        .map_or(0, |k| i64::from(w[a as usize][k].1));
                    let gain = conn[a as usize][q] - conn[a as usize][p] + conn[b as usize][p]
                        - conn[b as usize][q]
                        - 2 * wab;
                    // The first of the largest gains (a, q, b ascending).
                    if gain > 0 && best.is_none_or(|(g, _, _)| gain > g) {
                        best = Some((gain, a, b));
                    }
                    evaluated += 1;
                    if evaluated >= SWAP_BUDGET {
                        break 'search;
                    }
                }
            }
        }
        let Some((_, a, b)) = best else {
            break 'swaps;
        };
        let (p, q) = (placed(owner, a), placed(owner, b));
        owner[a as usize] = Some(q);
        owner[b as usize] = Some(p);
        for (x, from, to) in [(a, p, q), (b, q, p)] {
            for &(y, c) in &w[x as usize] {
                conn[y as usize][from] -= i64::from(c);
                conn[y as usize][to] += i64::from(c);
            }
        }
        if evaluated >= SWAP_BUDGET {
            break 'swaps;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn topo(spec: &str) -> Topology {
        Topology::from_arg(spec).unwrap()
    }

    fn free(k: usize) -> Vec<Option<Vec<u32>>> {
        vec![None; k]
    }

    #[test]
    fn a_ring_is_cut_into_arcs() {
        let t = topo("ring:20");
        // An arc: going round the ring, the host changes only where an arc ends.
        let arcs = |p: &Partition| {
            (1..=20u32)
                .filter(|&i| p.host_of(i) != p.host_of(i % 20 + 1))
                .count()
        };
        let p = partition(&t, &free(2)).unwrap();
        assert_eq!(p.hosts.iter().map(Vec::len).collect::<Vec<_>>(), [10, 10]);
        assert_eq!(arcs(&p), 2, "{:?}", p.hosts);
        assert_eq!(p.hosts, [(1..=10).collect::<Vec<_>>(), (11..=20).collect()]);
        // A directed ring cut into two arcs: an edge into each.
        assert_eq!(p.cut(&t), [(20, 1), (10, 11)]);
        let p = partition(&t, &free(3)).unwrap();
        assert_eq!(p.hosts.iter().map(Vec::len).collect::<Vec<_>>(), [7, 7, 6]);
        assert_eq!(arcs(&p), 3, "{:?}", p.hosts);
        assert_eq!(p.cut(&t).len(), 3);
        assert_eq!(p.host_of(1), Some(0));
    }

    #[test]
    fn pinned_agents_stay_and_the_rest_is_shared() {
        let t = topo("ring:10");
        let p = partition(&t, &[Some(vec![5, 1]), None, None]).unwrap();
        assert_eq!(p.hosts[0], [1, 5]);
        assert_eq!(p.hosts[1].len() + p.hosts[2].len(), 8);
        assert_eq!(p.hosts[1].len(), 4);
        // Every agent exactly once.
        let mut all: Vec<u32> = p.hosts.concat();
        all.sort_unstable();
        assert_eq!(all, (1..=10).collect::<Vec<_>>());
        // More hosts than agents: spares with none.
        let p = partition(&topo("chain:2"), &free(3)).unwrap();
        assert_eq!(p.hosts, [vec![1], vec![2], vec![]]);
    }

    #[test]
    fn swaps_repair_a_bad_depth_first_cut() {
        // Two cliques of 4 joined by one edge, numbered so that the order from 1 interleaves them.
        let text = r#"
            agents = 8
            edges = [
              { from = 0, to = 1 },
              { from = 1, to = 3 }, { from = 3, to = 1 }, { from = 1, to = 5 }, { from = 5, to = 1 },
              { from = 1, to = 7 }, { from = 7, to = 1 }, { from = 3, to = 5 }, { from = 5, to = 3 },
              { from = 3, to = 7 }, { from = 7, to = 3 }, { from = 5, to = 7 }, { from = 7, to = 5 },
              { from = 2, to = 4 }, { from = 4, to = 2 }, { from = 2, to = 6 }, { from = 6, to = 2 },
              { from = 2, to = 8 }, { from = 8, to = 2 }, { from = 4, to = 6 }, { from = 6, to = 4 },
              { from = 4, to = 8 }, { from = 8, to = 4 }, { from = 6, to = 8 }, { from = 8, to = 6 },
              { from = 1, to = 2 },
            ]
        "#;
        let t = Topology::from_toml(text, "two-cliques.toml").unwrap();
        let p = partition(&t, &free(2)).unwrap();
        // Depth-first from 1 lays out 1, 2, 4, 6 | 8, 3, 5, 7 (12 edges cross); one swap of 1 and 8.
        assert_eq!(p.hosts, [vec![2, 4, 6, 8], vec![1, 3, 5, 7]]);
        assert_eq!(p.cut(&t), [(1, 2)]);
        let said = p.describe(&t, &["a", "b"]);
        assert!(said.contains("host a: agents 2, 4, 6, 8"), "{said}");
        assert!(
            said.ends_with("1 of 25 edges between agents cross hosts: 1->2"),
            "{said}"
        );
        assert_eq!(ranges(&[1, 2, 3, 5, 7, 8]), "1-3, 5, 7-8");
    }

    #[test]
    fn bad_lists_are_refused_naming_the_host() {
        let t = topo("ring:5");
        assert_eq!(partition(&t, &[]), Err(PartitionError::NoHosts));
        let e = partition(&t, &[Some(vec![1, 6]), None]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "hosts[0].agents: 6 is not an agent of the topology (agents are 1..=5)"
        );
        let e = partition(&t, &[Some(vec![1, 2]), Some(vec![2])]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "hosts[1].agents: agent 2 is already listed by hosts[0]"
        );
        let e = partition(&t, &[Some(vec![1, 2]), Some(vec![3])]).unwrap_err();
        assert_eq!(e, PartitionError::Unassigned { agents: vec![4, 5] });
    }

    #[test]
    fn the_same_graph_gives_the_same_partition() {
        let t = topo("random:30:0.3:7");
        let a = partition(&t, &free(3)).unwrap();
        assert_eq!(a, partition(&t, &free(3)).unwrap());
        // Balanced.
        assert!(a.hosts.iter().all(|h| h.len() == 10), "{:?}", a.hosts);
    }
}
