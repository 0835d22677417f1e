//! What ROS 2 adds to a step, over zenoh on loopback (`cargo bench -p shoal-benches
//! --features ros2 --bench ros2_latency`): the paper's five agents on the ring, in-process,
//! learning, `--steps` steps, in three runs alternating for `--rounds` rounds:
//!
//! * `plain`: no ROS 2;
//! * `live`: `--ros2` (every topic published, a zenoh router in this process, one subscriber
//!   of every topic on it, as `ros2 topic echo` or RViz2 would be);
//! * `external`: `--ros2 --ros2-external 2`: before each step vehicle 2's state goes out and the
//!   step waits for a `WrenchStamped` that a ROS 2 node stand-in (a zenoh peer in this
//!   process, rmw_zenoh's layout) sends back on receiving it.
//!
//! Per run: p50 and p99 of the wall time between consecutive steps handed to the outputs;
//! printed with the differences `live − plain` and `external − live` (median over rounds).
//! `--points 4` makes the step itself cheap, so that what ROS 2 adds stands out
//! of the machine's drift.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal::config::plan::Plan;
use shoal::config::scenario::{PAPER_SOURCE, Scenario};
use shoal::model::controller::Mode;
use shoal::output::Outputs;
use shoal::output::ros2::Ros2;
use shoal::run::{Backend, Run};
use shoal::wire::ros2::cdr::Reader;
use shoal::wire::ros2::messages::{Stamp, wrench_stamped};
use shoal::wire::ros2::rmw::{Attachment, topic_key};
use shoal::wire::ros2::types::{ODOMETRY, WRENCH_STAMPED, dds_name, rihs01};
use shoal::world::topology::Topology;
use zenoh::Wait;

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn session(mode: &str, endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", &format!("\"{mode}\"")).unwrap();
    let which = if mode == "router" {
        "listen"
    } else {
        "connect"
    };
    c.insert_json5(&format!("{which}/endpoints"), &format!("[\"{endpoint}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(c).wait().unwrap()
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let steps = arg("--steps", 1500);
    let rounds = arg("--rounds", 5);
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = session("router", &endpoint);
    // One subscriber of every topic (what a viewer would be).
    let seen = Arc::new(Mutex::new(0u64));
    let s2 = seen.clone();
    let _all = router
        .declare_subscriber("0/**")
        .callback(move |_| *s2.lock().unwrap() += 1)
        .wait()
        .unwrap();
    // The ROS 2 node stand-in: answers vehicle 2's odometry with a command of the same stamp.
    let node = session("peer", &endpoint);
    let cmd_key = topic_key(
        0,
        "/auv_2/cmd_wrench",
        &dds_name(&WRENCH_STAMPED),
        &rihs01(&WRENCH_STAMPED),
    );
    let odom_key = topic_key(0, "/auv_2/odom", &dds_name(&ODOMETRY), &rihs01(&ODOMETRY));
    let publisher = node.declare_publisher(cmd_key).wait().unwrap();
    let seq = Mutex::new(0i64);
    let _odom = node
        .declare_subscriber(odom_key)
        .callback(move |s| {
            let b = s.payload().to_bytes();
            let Ok(mut r) = Reader::new(&b) else { return };
            let (Ok(sec), Ok(nanosec)) = (r.i32(), r.u32()) else {
                return;
            };
            let mut buf = Vec::new();
            wrench_stamped(&mut buf, Stamp { sec, nanosec }, "auv_2", [10.0, 0.0, 0.0]);
            let mut q = seq.lock().unwrap();
            *q += 1;
            let a = Attachment {
                sequence: *q,
                timestamp_ns: 0,
                gid: [7; 16],
            };
            let _ = publisher.put(buf).attachment(a.encode().to_vec()).wait();
        })
        .wait()
        .unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut s = Scenario::paper();
    s.duration_s = steps as f64 * s.dt_s;
    // `--points 4`: a step that costs little, so that what ROS 2 adds shows.
    s.lattice.points_per_axis = arg("--points", 16) as u32;
    s.substeps = arg("--substeps", u64::from(s.substeps)) as u32;
    let topo = Topology::load(&root.join("topologies/ring.toml")).unwrap();
    let plan = Plan::new(s, PAPER_SOURCE, topo, "ring", Mode::Learn, None).unwrap();
    let ros2 = |external: Vec<u32>| Ros2 {
        domain: 0,
        router: endpoint.clone(),
        external,
        step_timeout: Duration::from_secs(10),
    };
    let kinds = ["plain", "live", "external"];
    let mut p50 = vec![Vec::new(); 3];
    let mut p99 = vec![Vec::new(); 3];
    println!(
        "ros2_latency: {steps} steps of the paper's ring (in-process, learning, {}³ lattice), {rounds} rounds",
        plan.scenario.lattice.points_per_axis
    );
    for round in 0..rounds {
        for (i, kind) in kinds.iter().enumerate() {
            let mut outputs = Outputs::memory();
            outputs.ros2 = match i {
                0 => None,
                1 => Some(ros2(Vec::new())),
                _ => Some(ros2(vec![2])),
            };
            let run = Run::new(plan.clone(), Backend::InProcess, outputs).unwrap();
            let mut times = Vec::with_capacity(steps as usize);
            let mut last = Instant::now();
            run.execute(&mut |_| {
                let now = Instant::now();
                times.push((now - last).as_secs_f64() * 1e6);
                last = now;
            })
            .unwrap();
            // The first steps include the start (zenoh declarations): not a step's cost.
            let mut t = times[10..].to_vec();
            let (a, b) = (pct(&mut t, 0.5), pct(&mut t, 0.99));
            p50[i].push(a);
            p99[i].push(b);
            println!("  round {round} {kind:>8}: p50 {a:8.1} µs  p99 {b:8.1} µs");
        }
    }
    let med = |v: &mut Vec<f64>| pct(v, 0.5);
    let d = |a: &[f64], b: &[f64]| -> Vec<f64> { a.iter().zip(b).map(|(x, y)| x - y).collect() };
    println!("median over rounds (µs per step):");
    for (i, kind) in kinds.iter().enumerate() {
        println!(
            "  {kind:>8}: p50 {:8.1}  p99 {:8.1}",
            med(&mut p50[i].clone()),
            med(&mut p99[i].clone())
        );
    }
    println!(
        "  live − plain:     p50 {:+8.1}  p99 {:+8.1}",
        med(&mut d(&p50[1], &p50[0])),
        med(&mut d(&p99[1], &p99[0]))
    );
    println!(
        "  external − live:  p50 {:+8.1}  p99 {:+8.1}",
        med(&mut d(&p50[2], &p50[1])),
        med(&mut d(&p99[2], &p99[1]))
    );
    println!(
        "  messages the viewer stand-in received: {}",
        seen.lock().unwrap()
    );
}
