//! Genuine inputs of every target, from which the fuzzer starts (`examples/seeds.rs` writes
//! them into the corpora; the replay checks that each is still accepted).

use shoal::config::plan::{Plan, Resolved};
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::controller::Mode;
use shoal::model::observer::Estimate;
use shoal::model::rbf::LatticeSpec;
use shoal::model::weights::Knowledge;
use shoal::wire::net::{Encode, Writer};
use shoal::wire::{AgentCommand, Control, EstimateMsg, Record, Rejoin};
use shoal::world::topology::Topology;
use shoal::{Mat6, Vec6};

fn frame<T: Encode>(kind: u8, t: &T) -> Vec<u8> {
    let mut w = Writer::message(kind);
    w.put(t);
    w.into_bytes()
}

fn estimate(node: u32) -> EstimateMsg {
    let mut a = [0.0; 36];
    for (k, v) in a.iter_mut().enumerate() {
        *v = k as f64 * 0.25 - 3.0;
    }
    EstimateMsg {
        step: 42,
        node,
        incarnation: 1,
        sent: 1,
        _pad: 0,
        chi: [1.0, -2.0, 0.5, 3.0, -0.0, f64::from_bits(1)],
        a,
        position: [10.0, -20.0],
    }
}

fn record() -> Record {
    let mut r = Record::signal(1, 0, 7);
    r.t_s = 0.7;
    r.eta = [1.0, 2.0, 0.1];
    r.tau = [5.0, -1.0, 0.25];
    r
}

fn rejoin() -> Rejoin {
    Rejoin {
        step: 12,
        eta: [1.0, 2.0, 0.5],
        nu: [0.1, 0.0, -0.1],
        estimate: Estimate {
            chi: Vec6::from([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
            a: Mat6::identity(),
        },
    }
}

fn command(rejoin: Option<Rejoin>) -> Vec<u8> {
    let c = AgentCommand {
        id: 3,
        resolved: "run/resolved.toml".into(),
        out: "run".into(),
        weights: Some("weights".into()),
        run_id: "ring-1".into(),
        iox_prefix: Some("shoal_".into()),
        iox_root: None,
        trivial: false,
        incarnation: u32::from(rejoin.is_some()),
        window: 4,
        rejoin,
    };
    use std::os::unix::ffi::OsStrExt;
    let args = c.to_args();
    args.iter()
        .map(|a| a.as_bytes())
        .collect::<Vec<_>>()
        .join(&0u8)
}

fn knowledge() -> Knowledge {
    let lattice = LatticeSpec {
        points_per_axis: 2,
        ..LatticeSpec::default()
    };
    Knowledge {
        agent: 1,
        lattice,
        window_s: [10.0, 20.0],
        samples: 100,
        weights: (0..24).map(|k| f64::from(k) * 0.5 - 4.0).collect(),
    }
}

fn resolved() -> String {
    let plan = Plan::new(
        Scenario::paper(),
        PAPER_SOURCE,
        Topology::ring(5),
        "ring:5",
        Mode::Learn,
        None,
    )
    .expect("the paper's plan");
    toml::to_string(&Resolved::of(&plan)).expect("resolved.toml serialises")
}

const SWEEP: &str = r#"name = "smoke"
scenario = "paper"
topology = "ring:5"
seeds = 2

[set]
duration_s = 5.0

[axes]
"controller.gamma" = [5.0, 10.0]
"channel.loss" = [0.0, 0.3]
"#;

fn wrench(frame: &str) -> Vec<u8> {
    let mut buf = Vec::new();
    shoal::wire::ros2::messages::wrench_stamped(
        &mut buf,
        shoal::wire::ros2::messages::Stamp::of_ns(1_240_000_000),
        frame,
        [12.5, -3.0, 0.75],
    );
    buf
}

/// A seed: (target, seed name, bytes).
pub type Seed = (&'static str, &'static str, Vec<u8>);

/// Every target's seeds.
pub fn seeds() -> Vec<Seed> {
    let s: Vec<Seed> = vec![
        ("ros2_command", "wrench", wrench("auv_2")),
        ("ros2_command", "wrench_no_frame", wrench("")),
        (
            "ros2_command",
            "attachment",
            shoal::wire::ros2::rmw::Attachment {
                sequence: 3,
                timestamp_ns: 1_766_000_000_000_000_000,
                gid: [9; 16],
            }
            .encode()
            .to_vec(),
        ),
        ("wire_net", "estimate", frame(1, &estimate(2))),
        (
            "wire_net",
            "control",
            frame(
                2,
                &Control {
                    seq: 9,
                    frontier: 40,
                    phase: 1,
                    _pad: 0,
                },
            ),
        ),
        (
            "wire_net",
            "fate",
            frame(4, &shoal::wire::FateMsg::end(12, 20)),
        ),
        ("wire_net", "record", frame(3, &record())),
        ("agent_command", "first", command(None)),
        ("agent_command", "rejoin", command(Some(rejoin()))),
        (
            "knowledge",
            "file",
            [&[0u8][..], &knowledge().to_bytes()].concat(),
        ),
        (
            "knowledge",
            "body",
            [
                &[1u8][..],
                &postcard::to_stdvec(&knowledge()).expect("encodes"),
            ]
            .concat(),
        ),
        (
            "scenario_toml",
            "paper",
            include_bytes!("../../../scenarios/paper.toml").to_vec(),
        ),
        (
            "scenario_toml",
            "acoustic",
            include_bytes!("../../../scenarios/acoustic.toml").to_vec(),
        ),
        (
            "scenario_toml",
            "fleet",
            include_bytes!("../../../scenarios/fleet.toml").to_vec(),
        ),
        (
            "topology",
            "ring",
            include_bytes!("../../../topologies/ring.toml").to_vec(),
        ),
        (
            "topology",
            "switching",
            include_bytes!("../../../topologies/switching.toml").to_vec(),
        ),
        ("topology", "random", b"random:8:0.4:3".to_vec()),
        ("sweep_toml", "smoke", SWEEP.as_bytes().to_vec()),
        ("resolved_toml", "paper", resolved().into_bytes()),
        (
            "figures_csv",
            "telemetry",
            b"t_s,agent,x,y\n0,1,0.5,1\n0,2,1,2\n0.1,1,0.6,1.1\n0.1,2,1.1,2.1\n".to_vec(),
        ),
    ];
    #[cfg(feature = "hosts")]
    let s = [s, hosts_seeds()].concat();
    s
}

/// The hosts feature's seeds: the host protocol's messages, sealed messages, a hosts file.
#[cfg(feature = "hosts")]
fn hosts_seeds() -> Vec<Seed> {
    let mut s = wire_host_seeds();
    s.extend(sealed_seeds());
    s.push((
        "hosts_toml",
        "two",
        b"lease_s = 3.0\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/10.0.0.2:7501\"\nagents = [1, 2]\n[[hosts]]\nname = \"b\"\nendpoint = \"tcp/10.0.0.3:7501\"\n".to_vec(),
    ));
    s
}

/// A control message to the hosts.
#[cfg(feature = "hosts")]
fn control_down() -> Vec<u8> {
    shoal::wire::host::Down::Control(Control {
        seq: 3,
        frontier: 10,
        phase: 1,
        _pad: 0,
    })
    .to_bytes()
}

/// A run's plan for host a of two.
#[cfg(feature = "hosts")]
fn plan_msg() -> shoal::wire::host::PlanMsg {
    shoal::wire::host::PlanMsg {
        run_id: "ring-1".into(),
        host: "a".into(),
        resolved: resolved(),
        window: 4,
        trivial: false,
        hosts: vec!["a".into(), "b".into()],
        host_of: vec![0, 0, 1, 1, 1],
        weights: vec![(1, knowledge().to_bytes())],
        nonce: [5; 32],
        challenge: [6; 16],
        daemon: "0123456789abcdef".into(),
        listen: "tcp/127.0.0.1:7501".into(),
        expires_unix_ms: 1_800_000_000_000,
        encrypt: true,
    }
}

/// Every message of the host protocol, each kind once.
#[cfg(feature = "hosts")]
fn wire_host_seeds() -> Vec<Seed> {
    [down_seeds(), up_seeds(), handshake_seeds()].concat()
}

/// The messages of the supervisor to the hosts during a run.
#[cfg(feature = "hosts")]
fn down_seeds() -> Vec<Seed> {
    use shoal::wire::host::Down;
    vec![
        ("wire_host", "control", control_down()),
        ("wire_host", "leader", Down::Leader(estimate(0)).to_bytes()),
        (
            "wire_host",
            "spawn",
            Down::Spawn {
                id: 2,
                incarnation: 1,
                rejoin: Some(rejoin()),
            }
            .to_bytes(),
        ),
        (
            "wire_host",
            "estimates",
            Down::Estimates {
                from: 1,
                to: 3,
                list: vec![estimate(2), estimate(4)],
            }
            .to_bytes(),
        ),
        (
            "wire_host",
            "adopt",
            Down::Adopt {
                lost: 1,
                host_of: vec![0, 0, 0],
                weights: vec![(2, vec![1, 2, 3])],
            }
            .to_bytes(),
        ),
        (
            "wire_host",
            "stop",
            Down::StopAll { grace_ms: 500 }.to_bytes(),
        ),
        (
            "wire_host",
            "medium",
            Down::Medium {
                to: 2,
                fates: vec![
                    shoal::wire::FateMsg {
                        round: 30,
                        step: 28,
                        arrival: 33,
                        from: 1,
                        kind: shoal::wire::fate_kind::FATE,
                    },
                    shoal::wire::FateMsg::end(30, 40),
                ],
            }
            .to_bytes(),
        ),
    ]
}

/// The messages of a host to the supervisor during a run.
#[cfg(feature = "hosts")]
fn up_seeds() -> Vec<Seed> {
    use shoal::exit::AgentExit;
    use shoal::wire::host::Up;
    vec![
        (
            "wire_host",
            "records",
            Up::Records(vec![(1, record()), (2, record())]).to_bytes(),
        ),
        (
            "wire_host",
            "final",
            Up::Final {
                agent: 2,
                state: vec![1.0, 2.0],
                peak_rss_kib: Some(1024),
                wbar: Some(knowledge().to_bytes()),
            }
            .to_bytes(),
        ),
        (
            "wire_host",
            "exited",
            Up::Exited {
                agent: 1,
                exit: AgentExit::Killed(Some(9)),
            }
            .to_bytes(),
        ),
        (
            "wire_host",
            "failed",
            Up::Failed("it broke".into()).to_bytes(),
        ),
        (
            "wire_host",
            "rejected",
            Up::Rejected(vec![("shoal/run/x/up/a".into(), "forged".into(), 3)]).to_bytes(),
        ),
    ]
}

/// A run's plan offered to a daemon, its refusal, and a daemon's greeting.
#[cfg(feature = "hosts")]
fn handshake_seeds() -> Vec<Seed> {
    use shoal::wire::host::{Hello, PlanReply};
    vec![
        ("wire_host", "plan", plan_msg().to_bytes()),
        (
            "wire_host",
            "refused",
            PlanReply::Refused("expired".into()).to_bytes(),
        ),
        (
            "wire_host",
            "hello",
            Hello {
                listen: "tcp/127.0.0.1:7501".into(),
                version: "0.1.0".into(),
                keyed: true,
                challenge: [1; 16],
                query: [2; 16],
            }
            .to_bytes(),
        ),
    ]
}

/// Sealed messages: opened plain and encrypted, an inbox of repeats and reorders, a
/// round trip.
#[cfg(feature = "hosts")]
fn sealed_seeds() -> Vec<Seed> {
    use shoal::wire::sealed::{self, Origin};
    let key = crate::hosts::key();
    let origin = |seq| Origin {
        sender: 1,
        stream: 2,
        seq,
    };
    let seal = |seq, encrypt, body: &[u8]| {
        sealed::seal(&key, crate::hosts::KEY_EXPR, origin(seq), encrypt, body)
    };
    let mut inbox = vec![128u8];
    for (seq, body) in [
        (1u64, &b"first"[..]),
        (2, b"second"),
        (2, b"again"),
        (1, b"older"),
    ] {
        let m = seal(seq, false, body);
        inbox.push(m.len() as u8);
        inbox.extend(m);
    }
    let mut round = vec![192u8];
    round.extend(1u32.to_le_bytes());
    round.extend(2u32.to_le_bytes());
    round.extend(3u64.to_le_bytes());
    round.push(17);
    round.extend(b"a body");
    let control = control_down();
    vec![
        (
            "sealed",
            "open",
            [&[0u8][..], &seal(1, false, &control)].concat(),
        ),
        (
            "sealed",
            "open-encrypted",
            [&[0u8][..], &seal(2, true, &control)].concat(),
        ),
        ("sealed", "inbox", inbox),
        ("sealed", "round-trip", round),
    ]
}
