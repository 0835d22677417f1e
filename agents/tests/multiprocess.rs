//! The multi-process lockstep with real `agent` processes: the same bits as in-process,
//! and nothing left behind. Each test has its own iceoryx2 prefix and root.

use std::time::Duration;

use shoal::config::plan::Plan;
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::controller::Mode;
use shoal::world::topology::Topology;
use shoal_test_support::{
    Iox, learn_plan, learn_weights, paper_ring_plan, root, run_in_process, run_multi_process,
};

fn same_bits(topo: &str, substeps: u32, tag: &str) {
    // §16's lockstep, 1 ms substeps.
    let mut s = Scenario::paper();
    s.duration_s = 0.5;
    s.substeps = substeps;
    s.dt_s = 0.001 * f64::from(substeps);
    s.neighbour_hold = shoal::model::observer::NeighbourHold::Zoh;
    same_bits_of(s, topo, tag);
}

fn same_bits_of(s: Scenario, topo: &str, tag: &str) {
    let substeps = s.substeps;
    let p = learn_plan(s, topo);
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let iox = Iox::new(tag);
    let multi = run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap();
    assert_eq!(
        multi.final_state_sha256, inproc.final_state_sha256,
        "{topo}, {substeps} substeps"
    );
    assert_eq!(multi.agents, inproc.agents, "{topo}: metrics");
    // The same outputs, byte for byte (but the wall time in summary.json).
    for f in [
        "telemetry.csv",
        "weights/agent-1.wbar",
        "weights/agent-5.wbar",
    ] {
        let a = std::fs::read(dir.path().join("in").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("multi").join(f)).unwrap();
        assert!(a == b, "{topo}: {f} differs");
    }
    assert_eq!(
        iox.leftovers(),
        Vec::<String>::new(),
        "{topo}: iceoryx2 resources left behind"
    );
}

fn in_iox<T>(tag: &str, f: impl FnOnce(&Iox) -> T) -> T {
    let iox = Iox::new(tag);
    let r = f(&iox);
    assert_eq!(
        iox.leftovers(),
        Vec::<String>::new(),
        "{tag}: iceoryx2 resources left behind"
    );
    r
}

#[test]
fn an_agent_that_diverges_stops_the_run_with_exit_code_3() {
    let mut s = Scenario::load(&root().join("scenarios/paper-unguarded.toml")).unwrap();
    s.duration_s = 1.0;
    let p = learn_plan(s, "ring");
    let dir = tempfile::tempdir().unwrap();
    let err = in_iox("diverge", |iox| {
        run_multi_process(&p, dir.path(), &iox.mp()).unwrap_err()
    });
    let msg = err.to_string();
    // AUVs 3 and 4 (the cubic uncertainties) both leave the bounds in the first step; each
    // agent process finds its own, and the supervisor names one of them.
    assert!(
        (msg.contains("agent 3,") || msg.contains("agent 4,")) && msg.contains("diverged"),
        "{msg}"
    );
    assert_eq!(err.exit_code(), 3, "{msg}");
    assert!(dir.path().join("telemetry.csv").is_file());
    assert!(!dir.path().join("summary.json").exists());
}

#[test]
fn a_stalled_agent_is_named_after_the_step_timeout() {
    let mut s = Scenario::paper();
    s.duration_s = 60.0;
    let p = learn_plan(s, "chain");
    let dir = tempfile::tempdir().unwrap();
    let err = in_iox("stall", |iox| {
        let mut mp = iox.mp();
        mp.step_timeout = Duration::from_millis(700);
        let out = dir.path().to_path_buf();
        let run = std::thread::spawn(move || run_multi_process(&p, &out, &mp));
        // Stop agent 2 (SIGSTOP) once the agents run: the lockstep stalls at that step.
        let t0 = std::time::Instant::now();
        let pid = loop {
            if run.is_finished() {
                panic!(
                    "the run ended before agent 2 was seen: {:?}",
                    run.join().unwrap().err()
                );
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "agent 2 of run {} not seen within 30 s",
                iox.opts.run_id
            );
            let found = std::process::Command::new("pgrep")
                .args([
                    "-f",
                    &format!("agent --id 2 .*--run-id {}", iox.opts.run_id),
                ])
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&found.stdout).trim().to_string();
            if let Some(pid) = text.lines().next().and_then(|l| l.parse::<i32>().ok()) {
                break pid;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        std::thread::sleep(Duration::from_millis(300));
        std::process::Command::new("kill")
            .args(["-STOP", &pid.to_string()])
            .status()
            .unwrap();
        let r = run.join().unwrap();
        let _ = std::process::Command::new("kill")
            .args(["-CONT", &pid.to_string()])
            .status();
        r.unwrap_err()
    });
    let msg = err.to_string();
    assert!(
        msg.contains("agent 2, step ") && msg.contains("step timeout"),
        "{msg}"
    );
    assert_eq!(err.exit_code(), 1);
    assert!(dir.path().join("telemetry.csv").is_file());
}

#[test]
fn each_estimate_service_is_heard_exactly_by_the_out_neighbours() {
    let mut s = Scenario::paper();
    s.duration_s = 3.0;
    for topo in ["ring", "star"] {
        let p = learn_plan(s.clone(), topo);
        let dir = tempfile::tempdir().unwrap();
        in_iox(&format!("subs-{topo}"), |iox| {
            let mp = iox.mp();
            let cfg = iox.opts.config().unwrap();
            let (p2, out) = (p.clone(), dir.path().to_path_buf());
            let run = std::thread::spawn(move || run_multi_process(&p2, &out, &mp));
            // iceoryx2's own view of the running services, from an outside node.
            let node = iceoryx2::prelude::NodeBuilder::new()
                .config(&cfg)
                .create::<iceoryx2::prelude::ipc::Service>()
                .unwrap();
            let n = p.topology.agents();
            let counts = |node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>| -> Option<Vec<usize>> {
                (0..=n)
                    .map(|j| {
                        let name = iox.opts.estimate_service(j);
                        let svc = node
                            .service_builder(&name.as_str().try_into().ok()?)
                            .publish_subscribe::<shoal::wire::EstimateMsg>()
                            .open()
                            .ok()?;
                        use iceoryx2::prelude::PortFactory;
                        Some(svc.dynamic_config().number_of_subscribers())
                    })
                    .collect()
            };
            let want: Vec<usize> = (0..=n)
                .map(|j| p.topology.out_neighbours(j).len())
                .collect();
            let mut seen = None;
            for _ in 0..200 {
                if let Some(c) = counts(&node)
                    && c == want
                {
                    seen = Some(c);
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            drop(node);
            run.join().unwrap().unwrap();
            assert_eq!(
                seen,
                Some(want),
                "{topo}: subscribers per node's estimate service"
            );
        });
    }
}

#[test]
fn a_generated_20_agent_ring_runs() {
    let mut s = Scenario::paper_fleet(20);
    s.duration_s = 0.3;
    let t = Topology::ring(20);
    let p = Plan::new(s, "20 vehicles", t, "ring20", Mode::Learn, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("ring20", |iox| {
        run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap()
    });
    assert_eq!(multi.agents.len(), 20);
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
}

#[test]
fn a_spread_start_is_drawn_once_by_the_plan_and_gives_the_same_bits_in_both_backends() {
    use shoal::config::start::StartSpread;
    let spread = |seed: u64| {
        let mut s = Scenario::paper();
        s.duration_s = 0.3;
        s.seed = seed;
        s.start = Some(StartSpread {
            position_spread_m: 2.0,
            heading_spread_rad: 0.1,
            surge_spread_m_s: 0.5,
            sway_spread_m_s: 0.5,
            yaw_rate_spread_rad_s: 0.05,
            seed: None,
        });
        Plan::new(s, "spread", Topology::ring(5), "ring", Mode::Learn, None).unwrap()
    };
    let p = spread(4);
    let given = Scenario::paper().vehicles;
    for (v, g) in p.scenario.vehicles.iter().zip(&given) {
        assert_ne!(v.eta0, g.eta0, "agent {} starts where listed", v.id);
        assert_ne!(
            v.nu0, g.nu0,
            "agent {} starts with the listed velocity",
            v.id
        );
    }
    assert!(p.scenario.start.is_none() && p.start.is_some());
    assert_ne!(spread(5).scenario.vehicles, p.scenario.vehicles);
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("spread", |iox| {
        run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap()
    });
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    let mut plain = Scenario::paper();
    plain.duration_s = 0.3;
    plain.seed = 4;
    let plain = Plan::new(plain, "plain", Topology::ring(5), "ring", Mode::Learn, None).unwrap();
    let plain = run_in_process(&plain, &dir.path().join("plain")).unwrap();
    assert_ne!(plain.final_state_sha256, inproc.final_state_sha256);
    // resolved.toml records the drawn starts and the table they came from.
    let resolved = std::fs::read_to_string(dir.path().join("in/resolved.toml")).unwrap();
    assert!(resolved.contains("[start]"), "{resolved}");
    let (r, _) = shoal::config::plan::Resolved::parse(&resolved, "resolved.toml").unwrap();
    assert_eq!(r.scenario.vehicles, p.scenario.vehicles);
}

#[test]
fn ring_gives_the_same_bits_as_in_process() {
    same_bits("ring", 1, "ring");
}

#[test]
fn chain_gives_the_same_bits_as_in_process() {
    same_bits("chain", 1, "chain");
}

#[test]
fn star_with_substeps_gives_the_same_bits_as_in_process() {
    same_bits("star", 4, "star");
}

#[test]
fn the_model_hold_with_a_long_communication_step_gives_the_same_bits_as_in_process() {
    let mut s = Scenario::paper();
    s.duration_s = 0.5;
    s.dt_s = 0.005;
    s.substeps = 5;
    s.neighbour_hold = shoal::model::observer::NeighbourHold::Model;
    same_bits_of(s, "ring", "model");
}

#[test]
fn the_default_scenario_gives_the_same_bits_as_in_process() {
    // Model hold, 20 ms communication steps of 20 substeps.
    let mut s = Scenario::paper();
    s.duration_s = 0.5;
    same_bits_of(s, "chain", "default");
}

#[test]
fn recall_with_learned_weights_gives_the_same_bits_as_in_process() {
    let dir = tempfile::tempdir().unwrap();
    // Learn once (in-process), then recall both ways from those weights.
    let weights = learn_weights(dir.path(), 0.5);
    let p = paper_ring_plan(Mode::Recall, 0.5, Some(&weights));
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("recall", |iox| {
        let mut mp = iox.mp();
        mp.weights_dir = Some(weights.clone());
        run_multi_process(&p, &dir.path().join("multi"), &mp).unwrap()
    });
    assert_eq!(multi.mode, "recall");
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    assert_eq!(multi.agents, inproc.agents);
}

#[test]
fn loss_delay_noise_current_and_a_switching_graph_give_the_same_bits_in_every_runner() {
    let mut s = Scenario::paper();
    s.duration_s = 1.0;
    s.seed = 42;
    s.channel.link.delay_s = Some(0.05);
    s.channel.link.loss = Some(0.25);
    s.channel.link.period_s = Some(0.04);
    s.environment.current_m_s = [0.2, -0.1];
    s.environment.eta_noise_std = [0.01, 0.01, 0.001];
    s.environment.nu_noise_std = [0.005, 0.005, 0.0005];
    s.vehicles[2].tau_limit = Some([3e5, 3e5, 3e5]);
    // The ring, then a graph where 4 and 5 hear only the leader's side for a while, then a
    // ring the other way round; the acoustic model on one edge.
    let text = "agents = 5\n\
        [[epochs]]\nfrom_s = 0.0\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }, \
        { from = 2, to = 3 }, { from = 3, to = 4 }, { from = 4, to = 5 }, { from = 5, to = 1 }]\n\
        [[epochs]]\nfrom_s = 0.3\nedges = [{ from = 0, to = 1 }, { from = 1, to = 2 }, \
        { from = 1, to = 3 }, { from = 0, to = 4 }, { from = 4, to = 5 }]\n\
        [[epochs]]\nfrom_s = 0.6\nedges = [{ from = 0, to = 5 }, { from = 5, to = 4 }, \
        { from = 4, to = 3 }, { from = 3, to = 2 }, { from = 2, to = 1, model = \"acoustic\", \
        bitrate_bps = 100000.0, loss = 0.5 }]\n";
    let t = Topology::from_toml(text, "switching.toml").unwrap();
    let p = Plan::new(s, PAPER_SOURCE, t, "switching.toml", Mode::Learn, None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("world", |iox| {
        run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap()
    });
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    assert_eq!(multi.agents, inproc.agents);
    assert_eq!(multi.links, inproc.links);
    assert!(inproc.links.iter().any(|l| l.lost > 0));
    for f in ["telemetry.csv", "links.csv", "weights/agent-3.wbar"] {
        let a = std::fs::read(dir.path().join("in").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("multi").join(f)).unwrap();
        assert!(a == b, "{f} differs");
    }
}

/// The paper's ring on one shared medium (issue 35): a 200 kbit/s modem every 0.1 s, q16
/// messages, and `mac`.
fn shared_paper(mac: shoal::world::modem::Mac, duration_s: f64) -> Scenario {
    use shoal::world::modem::{Encoding, Medium};
    let mut s = Scenario::paper();
    s.duration_s = duration_s;
    s.channel.link.bitrate_bps = Some(200_000.0);
    s.channel.link.period_s = Some(0.1);
    let m = &mut s.channel.modem;
    m.medium = Some(Medium::Shared);
    m.mac = Some(mac);
    m.encoding = Some(Encoding::Q16);
    m.guard_s = Some(0.005);
    s
}

#[test]
fn the_shared_medium_gives_the_same_bits_in_process_and_multi_process() {
    use shoal::world::modem::Mac;
    // ALOHA with the event trigger: the fates depend on every vehicle's position and on who
    // sent, which the agent processes learn only from the supervisor.
    let mut s = shared_paper(Mac::Aloha, 1.0);
    s.channel.modem.event_threshold = Some(1e-3);
    s.channel.modem.max_silence_s = Some(0.4);
    let p = learn_plan(s, "ring");
    let dir = tempfile::tempdir().unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("medium", |iox| {
        run_multi_process(&p, &dir.path().join("multi"), &iox.mp()).unwrap()
    });
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    assert_eq!(multi.medium, inproc.medium);
    assert_eq!(multi.links, inproc.links);
    let t = inproc.medium.as_ref().unwrap().totals();
    assert!(t.sent > 0 && t.received > 0, "{t:?}");
    for f in ["telemetry.csv", "links.csv"] {
        let a = std::fs::read(dir.path().join("in").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("multi").join(f)).unwrap();
        assert!(a == b, "{f} differs");
    }
}

#[test]
fn a_restart_on_the_shared_medium_gives_the_same_bits_in_process_and_multi_process() {
    use shoal::config::faults::Faults;
    use shoal::world::modem::Mac;
    let dir = tempfile::tempdir().unwrap();
    let weights = learn_weights(dir.path(), 0.5);
    let s = shared_paper(Mac::Tdma, 1.0);
    let p = shoal_test_support::plan_on(s, "ring", Mode::Recall, Some(&weights))
        .with_faults(Faults {
            kills: vec!["3@0.3".parse().unwrap()],
            ..Faults::default()
        })
        .unwrap();
    let inproc = run_in_process(&p, &dir.path().join("in")).unwrap();
    let multi = in_iox("medium-restart", |iox| {
        let mut mp = iox.mp();
        mp.weights_dir = Some(weights.clone());
        run_multi_process(&p, &dir.path().join("multi"), &mp).unwrap()
    });
    assert_eq!(inproc.restarts.len(), 1);
    assert_eq!(multi.final_state_sha256, inproc.final_state_sha256);
    assert_eq!(multi.medium, inproc.medium);
    assert_eq!(multi.links, inproc.links);
}
