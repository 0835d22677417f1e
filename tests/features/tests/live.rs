//! The live view (`--foxglove`, the `live` feature) seen by a WebSocket client, and a busy
//! address refused before anything is written.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use shoal_test_support::cli::{self, run_args, sigint};
use shoal_test_support::{bin, check_mcap, command_output, free_port, stderr};

/// The supervisor, built with the `live` feature (`--workspace --all-features`).
fn supervisor_bin() -> PathBuf {
    bin("supervisor")
}

/// Runs `supervisor ARGS` in the repository root.
fn supervisor(args: &[&str]) -> std::process::Output {
    command_output(&supervisor_bin(), args)
}

/// `supervisor` with [`run_args`], waited for.
fn run(extra: &[&str], duration_s: &str, out: &Path) -> std::process::Output {
    cli::run(&supervisor_bin(), extra, duration_s, out)
}

/// Nothing of the run with iceoryx2 tag `tag` is left in /dev/shm.
fn assert_left_nothing(tag: &str) {
    cli::assert_left_nothing("live", tag);
}

/// A 300 s run in the background (multi-process with `iox` = (tag, dir)).
fn spawn_300_s(extra: &[&str], out: &Path, iox: Option<(&str, &Path)>) -> std::process::Child {
    let mut args = run_args(extra, "300", out);
    if let Some((tag, dir)) = iox {
        args.extend(cli::iox_args("live", tag, dir));
    }
    cli::spawn(&supervisor_bin(), &args)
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
