//! `run.mcap` read back by the `mcap` Python packages (tests/check_mcap.py) and by Rerun's
//! importer (tests/check_rerun.py) against the run's own files, and the live view
//! (`--foxglove`) seen by a WebSocket client.

mod common;

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{
    check_mcap, check_rerun, free_port, root, shm_files, stderr, supervisor, wait_for_lines,
};

/// An isolated iceoryx2 prefix, root and run id for a multi-process run.
fn iox_args(tag: &str, dir: &Path) -> Vec<String> {
    vec![
        "--iox-prefix".into(),
        format!("shoal_viewer{}_{tag}_", std::process::id()),
        "--iox-root".into(),
        dir.join("iox").display().to_string(),
        "--run-id".into(),
        format!("viewer-{tag}"),
    ]
}

fn run_args(extra: &[&str], duration_s: &str, out: &Path) -> Vec<String> {
    let mut a: Vec<String> = [
        "--topology",
        "topologies/ring.toml",
        "--duration-s",
        duration_s,
    ]
    .iter()
    .chain(extra)
    .map(|s| s.to_string())
    .collect();
    a.extend(["--out".into(), out.display().to_string(), "--quiet".into()]);
    a
}

/// `supervisor` with [`run_args`], waited for.
fn run(extra: &[&str], duration_s: &str, out: &Path) -> std::process::Output {
    let args = run_args(extra, duration_s, out);
    supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// Nothing of the run with iceoryx2 tag `tag` is left in /dev/shm.
fn assert_left_nothing(tag: &str) {
    assert_eq!(
        shm_files(&format!("shoal_viewer{}_{tag}_", std::process::id())),
        Vec::<String>::new()
    );
}

#[test]
fn the_log_of_either_runner_reads_back_as_the_runs_files_and_is_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let inp = dir.path().join("in");
    let o = run(&["--in-process"], "2", &inp);
    assert!(o.status.success(), "{}", stderr(&o));
    let said = check_mcap(&inp, &[]);
    assert!(said.contains("5 agents, 21 poses each"), "{said}");
    // Rerun's own importer reads the same poses, frames, telemetry, logs and metadata.
    let said = check_rerun(&inp);
    assert!(said.contains("5 agents, 21 poses each"), "{said}");

    let mp = dir.path().join("mp");
    let mut args = run_args(&[], "2", &mp);
    args.extend(iox_args("same", dir.path()));
    let o = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    check_mcap(&mp, &[]);
    // The same reports make the same messages: byte for byte the same file.
    assert!(
        std::fs::read(inp.join("run.mcap")).unwrap() == std::fs::read(mp.join("run.mcap")).unwrap(),
        "run.mcap differs between the in-process and the multi-process run"
    );
    assert_left_nothing("same");
}

/// The acoustic scenario: links logged as `shoal.Links`, and `age_s` can be infinite.
#[test]
fn a_lossy_channel_logs_its_links_and_the_file_stays_small() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ac");
    let o = run(
        &["--in-process", "--scenario", "scenarios/acoustic.toml"],
        "20",
        &out,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    check_mcap(&out, &[]);
    let mcap = std::fs::read(out.join("run.mcap")).unwrap();
    for needle in ["/auv_5/links", "shoal.Links", "shoal.Telemetry"] {
        assert!(
            mcap.windows(needle.len()).any(|w| w == needle.as_bytes()),
            "{needle} not in run.mcap"
        );
    }

    // The default scenario's file against its telemetry.csv (the 300 s run's figure is in
    // BENCHMARKS.md; the ratio hardly depends on the length).
    let out = dir.path().join("paper");
    let o = run(&["--in-process"], "10", &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let size = |f: &str| std::fs::metadata(out.join(f)).unwrap().len() as f64;
    let ratio = size("run.mcap") / size("telemetry.csv");
    assert!(ratio <= 0.25, "run.mcap is {ratio:.3} of telemetry.csv");
}

/// A 300 s run in the background (multi-process with `iox` = (tag, dir)).
fn spawn_300_s(extra: &[&str], out: &Path, iox: Option<(&str, &Path)>) -> std::process::Child {
    let mut args = run_args(extra, "300", out);
    if let Some((tag, dir)) = iox {
        args.extend(iox_args(tag, dir));
    }
    Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .current_dir(root())
        .args(&args)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// SIGINT to `child`, which must stop with 130.
fn sigint(child: std::process::Child, tag: &str) {
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(130), "{tag}: {}", stderr(&o));
}

#[test]
fn a_run_stopped_by_sigint_leaves_a_finished_log_up_to_its_last_row() {
    for (tag, extra) in [("in", vec!["--in-process"]), ("mp", vec![])] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("int");
        let child = spawn_300_s(&extra, &out, (tag == "mp").then_some(("int", dir.path())));
        // Once rows are on disk (64 KiB of telemetry.csv: some 20 logged steps).
        wait_for_lines(&out.join("telemetry.csv"), 2, 60);
        sigint(child, tag);
        let said = check_mcap(&out, &["--status", "interrupted"]);
        assert!(said.contains("result interrupted"), "{tag}: {said}");
        assert!(
            said.contains("last log: stopped by SIGINT"),
            "{tag}: {said}"
        );
    }
    assert_left_nothing("int");
}

/// Connects a Foxglove WebSocket client (subprotocol foxglove.sdk.v1) to `addr`, retrying
/// while the server starts.
fn connect(addr: SocketAddr) -> tungstenite::WebSocket<TcpStream> {
    use tungstenite::client::IntoClientRequest;
    let t0 = Instant::now();
    loop {
        let mut req = format!("ws://{addr}").into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        match TcpStream::connect(addr) {
            Ok(s) => {
                s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
                let (ws, _) = tungstenite::client(req, s).expect("the WebSocket handshake");
                return ws;
            }
            Err(e) if t0.elapsed() < Duration::from_secs(60) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => panic!("nothing listens on {addr}: {e}"),
        }
    }
}

#[test]
fn a_websocket_client_sees_the_channels_and_the_poses_live() {
    for (tag, extra) in [("in", vec!["--in-process"]), ("mp", vec![])] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("live");
        let addr: SocketAddr = format!("127.0.0.1:{}", free_port()).parse().unwrap();
        let a = addr.to_string();
        let mut extra = extra.clone();
        extra.extend(["--foxglove", &a]);
        let child = spawn_300_s(&extra, &out, (tag == "mp").then_some(("live", dir.path())));
        let mut ws = connect(addr);
        // serverInfo, then the advertisement of every channel.
        let mut pose_channel = None;
        while pose_channel.is_none() {
            let m = ws.read().expect("a message from the server");
            if let tungstenite::Message::Text(t) = m {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                if v["op"] == "advertise" {
                    for c in v["channels"].as_array().unwrap() {
                        if c["topic"] == "/auv_2/pose" {
                            assert_eq!(c["schemaName"], "foxglove.PoseInFrame", "{c}");
                            assert_eq!(c["encoding"], "protobuf", "{c}");
                            pose_channel = c["id"].as_u64();
                        }
                    }
                }
            }
        }
        let sub = serde_json::json!({"op": "subscribe",
            "subscriptions": [{"id": 7, "channelId": pose_channel.unwrap()}]});
        ws.send(tungstenite::Message::Text(sub.to_string().into()))
            .unwrap();
        // Binary message data: opcode 1, subscription id (u32), log time (u64), the payload.
        let mut poses = Vec::new();
        while poses.len() < 3 {
            if let tungstenite::Message::Binary(b) = ws.read().expect("messages") {
                if b[0] != 1 {
                    continue;
                }
                assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
                let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                let p: foxglove::messages::PoseInFrame = prost::Message::decode(&b[13..]).unwrap();
                assert_eq!(p.frame_id, "world");
                poses.push((t, p));
            }
        }
        // Logged steps: multiples of the log interval (0.1 s), in order.
        assert!(poses.iter().all(|(t, _)| t % 100_000_000 == 0), "{tag}");
        assert!(poses.windows(2).all(|w| w[0].0 < w[1].0), "{tag}");
        drop(ws);
        sigint(child, tag);
        check_mcap(&out, &["--status", "interrupted"]);
    }
    assert_left_nothing("live");
}

#[test]
fn a_busy_live_address_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("busy");
    let held = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap().to_string();
    let o = run(&["--in-process", "--foxglove", &addr], "1", &out);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("--foxglove {addr}")),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "the output directory was made");
    let o = supervisor(&[
        "--topology",
        "topologies/ring.toml",
        "--foxglove",
        "nowhere",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("nowhere"), "{}", stderr(&o));
    drop(held);
}
