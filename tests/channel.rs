//! The underwater world in whole runs (in-process): the channel's delays, losses, periods
//! and switching graphs, the seed, and the environment. The multi-process equality is in
//! `agents/tests/multiprocess.rs`, bad input in `supervisor/tests/cli.rs`.

use shoal::config::plan::Plan;
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::agent::Agent;
use shoal::model::agent::Message;
use shoal::model::controller::Mode;
use shoal::model::leader::{LeaderTrajectory, a0_matrix};
use shoal::model::observer::NeighbourHold;
use shoal::model::observer::{self, Coupling, Estimate, ObserverGains};
use shoal::run::in_process::Lockstep;
use shoal::world::channel::{LinkParams, LinksInto};
use shoal::world::topology::Topology;
use shoal::{Vec3, Vec6};
use shoal_test_support::{plan_on, run_in_process, topology, zero_knowledge, zoh_1ms};

fn short(seconds: f64) -> Scenario {
    let mut s = Scenario::paper();
    s.duration_s = seconds;
    s
}

fn run(s: Scenario, topo: &str) -> shoal::output::metrics::Summary {
    let p = plan_on(s, topo, Mode::Learn, None);
    let dir = tempfile::tempdir().unwrap();
    run_in_process(&p, dir.path()).unwrap()
}

/// A scenario that uses every random draw: loss on every link, noise on every sensor.
fn noisy_lossy(seed: u64) -> Scenario {
    let mut s = short(1.0);
    s.seed = seed;
    s.channel.link.loss = Some(0.3);
    s.channel.link.delay_s = Some(0.05);
    s.environment.eta_noise_std = [0.01, 0.01, 0.001];
    s.environment.nu_noise_std = [0.01, 0.01, 0.001];
    s
}

#[test]
fn the_defaults_written_out_and_any_seed_keep_the_ideal_runs_bits() {
    let base = run(short(1.0), "ring");
    let mut s = short(1.0);
    s.seed = 987_654_321;
    s.channel.link = LinkParams {
        model: Some(shoal::world::channel::LinkModel::Fixed),
        delay_s: Some(0.0),
        period_s: Some(s.dt_s),
        loss: Some(0.0),
        ..Default::default()
    };
    s.environment.current_m_s = [0.0, 0.0];
    s.environment.eta_noise_std = [0.0; 3];
    let explicit = run(s, "ring");
    assert_eq!(explicit.final_state_sha256, base.final_state_sha256);
    // Every link delivered every message at once.
    assert_eq!(base.links.len(), 6);
    for l in &base.links {
        assert_eq!((l.sent, l.delivered, l.lost), (50, 50, 0), "{l:?}");
        assert_eq!((l.mean_age_s, l.max_age_s), (Some(0.0), Some(0.0)));
    }
    assert!(base.agents.iter().all(|a| a.unheard_steps == 0));
}

#[test]
fn the_same_seed_gives_the_same_bits_and_another_seed_others() {
    let a = run(noisy_lossy(11), "ring");
    let b = run(noisy_lossy(11), "ring");
    let c = run(noisy_lossy(12), "ring");
    assert_eq!(a.final_state_sha256, b.final_state_sha256);
    assert_eq!(a.links, b.links);
    assert_ne!(a.final_state_sha256, c.final_state_sha256);
    assert_ne!(a.links, c.links, "another seed loses other messages");
    // About 30 % of the messages are lost.
    let (sent, lost) = a
        .links
        .iter()
        .fold((0, 0), |(s, l), x| (s + x.sent, l + x.lost));
    let share = lost as f64 / sent as f64;
    assert!((0.2..0.4).contains(&share), "lost {lost} of {sent}");
}

#[test]
fn noise_alone_changes_the_bits_and_the_seed_matters_for_it() {
    let mut s = short(1.0);
    s.environment.nu_noise_std = [0.01, 0.0, 0.0];
    let a = run(s.clone(), "chain");
    s.seed = 1;
    let b = run(s, "chain");
    let base = run(short(1.0), "chain");
    assert_ne!(a.final_state_sha256, base.final_state_sha256);
    assert_ne!(a.final_state_sha256, b.final_state_sha256);
}

/// Agent 2 of the chain 0 → 1 → 2 with a fixed delay of `d` steps, zero-order hold: its
/// observer must be, step by step, the RK4 of the observer equations on agent 1's estimate
/// published d steps earlier (nothing before its first arrival).
fn chain_observer_miss(d: u64, assume: u64) -> f64 {
    let mut s = zoh_1ms(short(0.2));
    s.channel.link.delay_s = Some(d as f64 * s.dt_s);
    let (t, src) = topology("chain");
    let p = Plan::new(s.clone(), PAPER_SOURCE, t, &src, Mode::Learn, None).unwrap();
    let mut ls = Lockstep::new(&p);
    let gains = ObserverGains {
        beta1: s.observer.beta1,
        beta2: s.observer.beta2,
    };
    let h = s.dt_s;
    let mut published1: Vec<Estimate> = Vec::new();
    let mut mine = Estimate::zero();
    let mut worst = 0.0f64;
    for k in 0..200u64 {
        published1.push(ls.agents()[0].estimate());
        ls.step(|_, _| {}).unwrap();
        // By hand: agent 2 holds agent 1's estimate of step k − assume, if it has arrived.
        let c = match k.checked_sub(assume) {
            Some(s) => Coupling::zoh([(1.0, &published1[s as usize])]),
            None => Coupling::zoh(std::iter::empty()),
        };
        mine = rk4(&gains, &mine, &c, h);
        let got = ls.agents()[1].estimate();
        worst = worst
            .max((got.chi - mine.chi).amax())
            .max((got.a - mine.a).amax());
    }
    worst
}

/// One classical RK4 step of the observer alone (its equations do not involve the vehicle).
fn rk4(g: &ObserverGains, x: &Estimate, c: &Coupling, h: f64) -> Estimate {
    let add = |x: &Estimate, d: &Estimate, f: f64| Estimate {
        chi: x.chi + d.chi * f,
        a: x.a + d.a * f,
    };
    let k1 = observer::derivative(g, x, c);
    let k2 = observer::derivative(g, &add(x, &k1, h / 2.0), c);
    let k3 = observer::derivative(g, &add(x, &k2, h / 2.0), c);
    let k4 = observer::derivative(g, &add(x, &k3, h), c);
    let mut sum = add(&k1, &k2, 2.0);
    sum = add(&sum, &k3, 2.0);
    sum = add(&sum, &k4, 1.0);
    add(x, &sum, h / 6.0)
}

#[test]
fn with_a_delay_of_d_steps_the_observer_sees_the_estimates_of_d_steps_before() {
    for d in [0u64, 1, 3, 7] {
        let miss = chain_observer_miss(d, d);
        assert!(
            miss < 1e-9,
            "delay {d}: misses the hand computation by {miss:e}"
        );
    }
    // The hand computation can tell: assuming one step more or less fails.
    assert!(chain_observer_miss(3, 2) > 1e-6);
    assert!(chain_observer_miss(3, 4) > 1e-6);
}

#[test]
fn the_model_hold_compensates_a_delay_exactly_at_consensus() {
    // Agent 1 at consensus hears the leader over a link of 1 s: with the model hold, every
    // step stays on the leader's trajectory; the zero-order hold does not.
    let mut s = Scenario::paper();
    let a0 = a0_matrix(&s.leader.a0);
    let mut miss = Vec::new();
    for hold in [NeighbourHold::Model, NeighbourHold::Zoh] {
        s.neighbour_hold = hold;
        s.channel.link.delay_s = Some(1.0);
        let mut leader = LeaderTrajectory::new(a0, Vec6::from(s.leader.chi0), s.dt_s);
        let (t, src) = topology("chain");
        let p = Plan::new(s.clone(), PAPER_SOURCE, t, &src, Mode::Learn, None).unwrap();
        let links: &LinksInto = &p.links[0];
        let k = zero_knowledge(&s);
        let v = s.vehicle(1).unwrap();
        let start = Estimate {
            chi: *leader.state(),
            a: a0,
        };
        let mut agent = Agent::rejoin(
            &s.agent(1).unwrap(),
            links,
            Some(&k),
            0,
            (v.eta0.into(), v.nu0.into()),
            start,
        );
        let mut worst = 0.0f64;
        // 1 s until the first arrival, then 1 s on delayed estimates.
        for _ in 0..100 {
            let m = Message::of_leader(Estimate {
                chi: *leader.state(),
                a: a0,
            });
            agent.step([&m]).unwrap();
            leader.advance();
            worst = worst.max((agent.estimate().chi - leader.state()).amax());
        }
        assert_eq!(agent.links().stalest(), Some(50));
        miss.push(worst);
    }
    assert!(miss[0] < 1e-9, "model hold misses by {:e}", miss[0]);
    assert!(
        miss[1] > 1e-2,
        "zero-order hold misses by only {:e}",
        miss[1]
    );
}

#[test]
fn losing_every_message_of_the_leader_leaves_a_defined_reported_run() {
    let text = "agents = 5\n\
        [[edges]]\nfrom = 0\nto = 1\nloss = 1.0\n\
        [[edges]]\nfrom = 1\nto = 2\n[[edges]]\nfrom = 2\nto = 3\n\
        [[edges]]\nfrom = 3\nto = 4\n[[edges]]\nfrom = 4\nto = 5\n[[edges]]\nfrom = 5\nto = 1\n";
    let t = Topology::from_toml(text, "lossy-ring.toml").unwrap();
    let p = Plan::new(
        short(2.0),
        PAPER_SOURCE,
        t,
        "lossy-ring.toml",
        Mode::Learn,
        None,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let sum = run_in_process(&p, dir.path()).unwrap();
    let leader = sum.links.iter().find(|l| l.from == 0).unwrap();
    assert_eq!((leader.sent, leader.delivered, leader.lost), (100, 0, 100));
    assert_eq!((leader.mean_age_s, leader.max_age_s), (None, None));
    // Agent 1 never hears the leader: its stalest age is never defined.
    assert_eq!(sum.agents[0].unheard_steps, 100);
    assert_eq!(sum.agents[0].stalest_age_mean_s, None);
    // Nobody learns anything of the leader: the observers stay at zero, the run is finite.
    for a in &sum.agents {
        assert!(
            a.tracking_rms_m.is_finite() && a.tracking_rms_m > 1.0,
            "{a:?}"
        );
    }
    let links = std::fs::read_to_string(dir.path().join("links.csv")).unwrap();
    assert!(
        links
            .lines()
            .nth(1)
            .unwrap()
            .starts_with("0.0,1,0,inf,1,0,1"),
        "{links}"
    );
}

#[test]
fn a_sending_period_spaces_the_messages_and_ages_them() {
    let mut s = short(1.0);
    s.channel.link.period_s = Some(0.1); // every 5th step
    let sum = run(s, "chain");
    for l in &sum.links {
        assert_eq!((l.sent, l.delivered, l.lost), (10, 10, 0), "{l:?}");
        // Ages 0, 1, 2, 3, 4 steps in turn: mean 2 steps = 0.04 s, max 0.08 s.
        assert!((l.mean_age_s.unwrap() - 0.04).abs() < 1e-12, "{l:?}");
        assert!((l.max_age_s.unwrap() - 0.08).abs() < 1e-12, "{l:?}");
    }
}

#[test]
fn a_switching_graph_uses_each_epochs_edges() {
    let text = "agents = 2\n\
        [[epochs]]\nfrom_s = 0.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }]\n\
        [[epochs]]\nfrom_s = 0.5\nedges = [{ from = 0, to = 2 }, { from = 2, to = 1 }]\n";
    let t = Topology::from_toml(text, "switch.toml").unwrap();
    let mut s = short(1.0);
    s.vehicles.truncate(2);
    let p = Plan::new(s, PAPER_SOURCE, t, "switch.toml", Mode::Learn, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let sum = run_in_process(&p, dir.path()).unwrap();
    let get = |from, to| {
        sum.links
            .iter()
            .find(|l| l.from == from && l.to == to)
            .unwrap()
            .sent
    };
    assert_eq!((get(0, 1), get(1, 2)), (25, 25));
    assert_eq!((get(0, 2), get(2, 1)), (25, 25));
}

#[test]
fn a_current_pushes_the_formation_and_saturation_caps_the_thrust() {
    let mut s = short(2.0);
    s.environment.current_m_s = [0.5, 0.0];
    let drift = run(s.clone(), "ring");
    let still = run(short(2.0), "ring");
    assert_ne!(drift.final_state_sha256, still.final_state_sha256);
    s.environment.current_m_s = [0.0, 0.0];
    for v in &mut s.vehicles {
        v.tau_limit = Some([2e5, 2e5, 2e5]);
    }
    let p = plan_on(s, "ring", Mode::Learn, None);
    let dir = tempfile::tempdir().unwrap();
    run_in_process(&p, dir.path()).unwrap();
    let csv = shoal::output::figures::csv::CsvTable::parse(
        &std::fs::read_to_string(dir.path().join("telemetry.csv")).unwrap(),
        &dir.path().join("telemetry.csv"),
    )
    .unwrap();
    let applied = csv.col(3, "tau_applied_u_n");
    let cmd = csv.col(3, "tau_u_n");
    assert!(!applied.is_empty());
    assert!(applied.iter().all(|t| t.abs() <= 2e5));
    assert!(cmd.iter().any(|t| t.abs() > 2e5), "the limit never bites");
    let _ = Vec3::zeros();
}
