//! Layer 1 (eqs. DAO and adaptation law) against Theorem 1 and model-decisions §6.

use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::model::leader::{LeaderTrajectory, a0_matrix, exact_state};
use shoal::model::observer::{Coupling, Estimate, ObserverGains, derivative};
use shoal::run::in_process::Lockstep;
use shoal::world::topology::Topology;
use shoal::{Mat6, Vec6};
use shoal_test_support::{plan_on, topology, zero_knowledge, zoh_1ms};

/// The observer network as one continuous-time system (every node's current value feeds
/// its out-neighbours at every RK4 stage, the leader exact), integrated to `t_end`.
fn continuous_network(topo: &Topology, s: &Scenario, t_end: f64, h: f64) -> (Vec<Estimate>, Vec6) {
    let a0 = a0_matrix(&s.leader.a0);
    let chi0 = Vec6::from(s.leader.chi0);
    let gains = ObserverGains {
        beta1: s.observer.beta1,
        beta2: s.observer.beta2,
    };
    let n = topo.agents() as usize;
    let rhs = |t: f64, x: &[Estimate]| -> Vec<Estimate> {
        let leader = Estimate {
            chi: exact_state(&a0, &chi0, t),
            a: a0,
        };
        (1..=n)
            .map(|i| {
                let c = Coupling::zoh(
                    topo.in_neighbours(i as u32)
                        .iter()
                        .map(|&(j, w)| (w, if j == 0 { &leader } else { &x[j as usize - 1] })),
                );
                derivative(&gains, &x[i - 1], &c)
            })
            .collect()
    };
    let axpy = |x: &[Estimate], k: &[Estimate], a: f64| -> Vec<Estimate> {
        x.iter()
            .zip(k)
            .map(|(x, k)| Estimate {
                chi: x.chi + k.chi * a,
                a: x.a + k.a * a,
            })
            .collect()
    };
    let mut x = vec![Estimate::zero(); n];
    let steps = (t_end / h).round() as usize;
    for k in 0..steps {
        let t = k as f64 * h;
        let k1 = rhs(t, &x);
        let k2 = rhs(t + h / 2.0, &axpy(&x, &k1, h / 2.0));
        let k3 = rhs(t + h / 2.0, &axpy(&x, &k2, h / 2.0));
        let k4 = rhs(t + h, &axpy(&x, &k3, h));
        for i in 0..n {
            x[i].chi += (k1[i].chi + k2[i].chi * 2.0 + k3[i].chi * 2.0 + k4[i].chi) * (h / 6.0);
            x[i].a += (k1[i].a + k2[i].a * 2.0 + k3[i].a * 2.0 + k4[i].a) * (h / 6.0);
        }
    }
    (x, exact_state(&a0, &chi0, steps as f64 * h))
}

#[test]
fn chain_observer_converges_by_ten_seconds() {
    let (topo, _) = topology("chain");
    let s = Scenario::paper();
    let a0 = a0_matrix(&s.leader.a0);
    let (x, chi0) = continuous_network(&topo, &s, 10.0, 1e-3);
    for (i, e) in x.iter().enumerate() {
        let da = (e.a - a0).norm();
        let dchi = (e.chi - chi0).norm();
        assert!(da < 1e-9, "agent {}: |A_hat - A0| = {da:e}", i + 1);
        assert!(dchi < 1e-6, "agent {}: |chi_hat - chi0| = {dchi:e}", i + 1);
    }
}

/// Â's error in the simulator's own lockstep, all agents stacked.
fn lockstep_a_errors(topo: &str, times_s: &[f64]) -> Vec<f64> {
    let mut s = zoh_1ms(Scenario::paper());
    s.duration_s = *times_s.last().unwrap();
    let plan = plan_on(s.clone(), topo, Mode::Learn, None);
    let a0: Mat6 = a0_matrix(&s.leader.a0);
    let mut ls = Lockstep::new(&plan);
    let mut out = Vec::new();
    let mut k = 0u64;
    for &t in times_s {
        let target = (t / s.dt_s).round() as u64;
        while k < target {
            ls.step(|_, _| {}).expect("no divergence");
            k += 1;
        }
        let e2: f64 = ls
            .agents()
            .iter()
            .map(|a| (a.estimate().a - a0).norm_squared())
            .sum();
        out.push(e2.sqrt());
    }
    out
}

#[test]
fn chain_matrix_estimate_in_the_lockstep() {
    // A constant is held exactly by the zero-order hold, so Â converges in the lockstep too.
    let e = lockstep_a_errors("chain", &[10.0]);
    assert!(
        e[0] < 1e-9 * 5f64.sqrt(),
        "stacked |A_hat - A0| = {:e}",
        e[0]
    );
}

#[test]
fn ring_converges_at_the_rate_of_h_slowest_eigenvalue() {
    let (topo, _) = topology("ring");
    let s = Scenario::paper();
    let predicted = s.observer.beta2 * topo.slowest_consensus_rate();
    assert!(
        (predicted - 0.7165).abs() < 0.01,
        "beta2 * lambda_min(H) = {predicted}"
    );
    let e = lockstep_a_errors("ring", &[10.0, 20.0]);
    let observed = libm::log(e[0] / e[1]) / 10.0;
    assert!(
        (observed - predicted).abs() < 0.02 * predicted,
        "observed decay rate {observed}, predicted {predicted} (errors {e:?})"
    );
    // model-decisions §6: about 1e-3 at 10 s.
    assert!(e[0] > 1e-5 && e[0] < 1e-2, "error at 10 s: {:e}", e[0]);
}

#[test]
fn lockstep_state_lag_is_the_zero_order_hold_and_shrinks_with_h() {
    // Holding neighbours' χ̂ over a step delays them by about h/2 on average: the lockstep's
    // χ̂ settles at an O(h) distance from χ₀ (docs/model-decisions.md, "sampled-data lag").
    let err_at = |dt: f64| {
        let mut s = zoh_1ms(Scenario::paper());
        s.dt_s = dt;
        s.duration_s = 12.0;
        let plan = plan_on(s, "chain", Mode::Learn, None);
        let mut ls = Lockstep::new(&plan);
        let steps = (12.0 / dt).round() as usize;
        for _ in 0..steps {
            ls.step(|_, _| {}).unwrap();
        }
        let chi0 = *ls.leader().state();
        (ls.agents()[0].estimate().chi - chi0).norm()
    };
    let (e1, e2) = (err_at(1e-3), err_at(5e-4));
    let ratio = e1 / e2;
    assert!(
        (ratio - 2.0).abs() < 0.1,
        "lag {e1:e} at h = 1 ms, {e2:e} at 0.5 ms"
    );
    // About (h/2)·|χ̇₀| for the agent that hears the leader.
    let chi_dot = libm::hypot(libm::hypot(80.0, 80.0), 80f64.to_radians());
    assert!(
        e1 > 0.3 * 0.5e-3 * chi_dot && e1 < 1.5 * 0.5e-3 * chi_dot,
        "lag {e1:e}"
    );
}

/// At consensus (an agent whose observer already equals the leader's χ₀, A₀, hearing only
/// the leader), the model hold is exact: one 20 ms step of 20 substeps keeps χ̂ on the
/// leader's trajectory to rounding, where the zero-order hold falls ≈ h·|χ̇₀|/2 behind.
#[test]
fn the_model_hold_is_exact_at_consensus() {
    use shoal::model::agent::Agent;
    use shoal::model::observer::NeighbourHold;
    let mut s = Scenario::paper();
    s.dt_s = 0.02;
    s.substeps = 20;
    let a0 = a0_matrix(&s.leader.a0);
    let leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    let k = zero_knowledge(&s);
    let mut miss = Vec::new();
    for hold in [NeighbourHold::Model, NeighbourHold::Zoh] {
        s.neighbour_hold = hold;
        let start = Estimate {
            chi: *leader.state(),
            a: a0,
        };
        let v = s.vehicle(1).unwrap();
        let vehicle = (v.eta0.into(), v.nu0.into());
        let links = shoal::world::channel::LinksInto::ideal(1, &[(0, 1.0)], s.dt_s);
        let mut agent = Agent::rejoin(&s.agent(1).unwrap(), &links, Some(&k), 0, vehicle, start);
        agent
            .step([&shoal::model::agent::Message::of_leader(start)])
            .unwrap();
        let mut next = leader.clone();
        next.advance();
        miss.push((agent.estimate().chi - next.state()).amax());
    }
    assert!(miss[0] < 1e-9, "model hold misses by {:e}", miss[0]);
    assert!(
        miss[1] > 1e-2,
        "zero-order hold misses by only {:e}",
        miss[1]
    );
}
