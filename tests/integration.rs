//! The low-rank RK4 of `shoal::model::integration` against the plain dense RK4.

use shoal::config::scenario::Scenario;
use shoal::model::controller::Gains;
use shoal::model::controller::Mode;
use shoal::model::integration::{
    Dynamics, Moment, PassExtras, Scratch, Small, reference_substep, substep,
};
use shoal::model::leader::{LeaderTrajectory, a0_matrix};
use shoal::model::observer::{Coupling, Estimate, ObserverGains};
use shoal::model::plant::Plant;
use shoal::model::rbf::Lattice;
use shoal::world::environment::Environment;
use shoal::{Vec3, Vec6};
use shoal_test_support::zoh_1ms;

fn dynamics(s: &Scenario, id: usize, mode: Mode) -> Dynamics {
    let v = &s.vehicles[id];
    Dynamics {
        plant: Plant::new(v),
        observer: ObserverGains {
            beta1: s.observer.beta1,
            beta2: s.observer.beta2,
        },
        gains: Gains::from(&s.controller),
        offset: Vec3::from(v.offset),
        lattice: Lattice::new(s.lattice),
        mode,
        env: Environment::of(&s.environment, v.tau_limit, s.seed),
    }
}

fn rel(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(1e-300)).sqrt()
}

/// Both forms from the same state for 3 s of agent 3 (the cubic-uncertainty vehicle) with
/// the leader as its only neighbour: the states agree to floating-point accuracy.
fn compare(mode: Mode, substeps: usize) {
    let mut s = zoh_1ms(Scenario::paper());
    s.dt_s = 0.001 * substeps as f64;
    let d = dynamics(&s, 2, mode);
    let a0 = a0_matrix(&s.leader.a0);
    let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
    let v = &s.vehicles[2];
    let x0 = Small {
        eta: Vec3::from(v.eta0),
        nu: Vec3::from(v.nu0),
        est: Estimate::zero(),
    };
    let n = 3 * d.lattice.neurons();
    // Recall uses fixed non-trivial weights; learning starts from zero as in the paper.
    let w0: Vec<f64> = match mode {
        Mode::Learn => vec![0.0; n],
        Mode::Recall => (0..n).map(|i| 5.0 * libm::sin(i as f64 * 0.013)).collect(),
    };
    let (mut xa, mut wa, mut xb, mut wb) = (x0, w0.clone(), x0, w0);
    let mut scratch = Scratch::new(&d.lattice);
    let mut acc = vec![0.0; n];
    let h = s.dt_s / substeps as f64;
    for _ in 0..3000 {
        let e = Estimate {
            chi: *leader.state(),
            a: a0,
        };
        let c = Coupling::zoh([(1.0, &e)]);
        for sub in 0..substeps {
            let acc_slot = if mode == Mode::Learn {
                Some(acc.as_mut_slice())
            } else {
                None
            };
            // Σ|Ŵ| on every other substep: asking for it must not change anything else.
            let abs_sum = sub % 2 == 1 || substeps == 1;
            let extras = PassExtras {
                accumulate: acc_slot,
                abs_sum,
            };
            let at = Moment {
                t: 0.0,
                noise: None,
                tau: None,
            };
            let (fa, abs) = substep(&d, &mut xa, &mut wa, [&c; 3], h, at, &mut scratch, extras);
            assert_eq!(abs.is_some(), abs_sum && mode == Mode::Learn);
            let fb = reference_substep(&d, &mut xb, &mut wb, [&c; 3], h, at);
            assert!((fa.tau - fb.tau).norm() <= 1e-9 * (1.0 + fb.tau.norm()));
            if let Some(abs) = abs {
                let want: f64 = wa[..n / 3].iter().map(|x| x.abs()).sum();
                assert!((abs[0] - want).abs() <= 1e-12 * (1.0 + want));
            }
        }
        leader.advance();
    }
    let flat = |x: &Small| -> Vec<f64> {
        x.eta
            .iter()
            .chain(x.nu.iter())
            .chain(x.est.chi.iter())
            .chain(x.est.a.iter())
            .copied()
            .collect()
    };
    let dx = rel(&flat(&xa), &flat(&xb));
    let dw = rel(&wa, &wb);
    assert!(dx < 1e-10, "small state differs by {dx:e}");
    assert!(dw < 1e-9, "weights differ by {dw:e}");
    if mode == Mode::Learn {
        assert!(
            wb.iter().any(|w| w.abs() > 1e-3),
            "weights learned something"
        );
    } else {
        assert_eq!(wa, wb, "recall leaves the weights alone");
    }
}

#[test]
fn low_rank_matches_dense_rk4_learning() {
    compare(Mode::Learn, 1);
}

#[test]
fn low_rank_matches_dense_rk4_learning_with_substeps() {
    compare(Mode::Learn, 3);
}

#[test]
fn low_rank_matches_dense_rk4_recall() {
    compare(Mode::Recall, 1);
}
