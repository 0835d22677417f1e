//! The live view (`--foxglove`, the `live` feature) seen by a WebSocket client, and a busy
//! address refused before anything is written.

use std::net::{SocketAddr, TcpListener, TcpStream};
use std::time::{Duration, Instant};

use shoal_test_support::cli::{self, sigint};
use shoal_test_support::{check_mcap, free_port, stderr, supervisor};

/// Test group of the iceoryx2 environments of this file's runs.
const GROUP: &str = "live";

/// How long the client waits for a message of the server, s.
const READ_TIMEOUT_S: u64 = 30;
/// How long the client tries to connect while the server starts, s.
const CONNECT_TIMEOUT_S: u64 = 60;
/// How often the client tries again, ms.
const CONNECT_POLL_MS: u64 = 50;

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
                s.set_read_timeout(Some(Duration::from_secs(READ_TIMEOUT_S)))
                    .unwrap();
                let (ws, _) = tungstenite::client(req, s).expect("the WebSocket handshake");
                return ws;
            }
            Err(e) if t0.elapsed() < Duration::from_secs(CONNECT_TIMEOUT_S) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(CONNECT_POLL_MS));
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
        let iox = (tag == "mp").then_some(("live", dir.path()));
        let child = cli::spawn_300_s(GROUP, &extra, &out, iox);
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
    cli::assert_left_nothing(GROUP, "live");
}

#[test]
fn a_busy_live_address_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("busy");
    let held = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = held.local_addr().unwrap().to_string();
    let o = cli::run(&["--in-process", "--foxglove", &addr], "1", &out);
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
