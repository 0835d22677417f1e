//! The daemon's command line on its own: bad options exit 2 naming the option and its value
//! before anything listens, and a daemon stopped by SIGTERM exits 0 and leaves nothing behind.
//! (Runs across daemons are tests/features/tests/hosts.rs.)

use shoal_test_support::{SIGTERM, bin, free_port, key_file, signal};
use std::io::Read;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const BAD_INPUT: i32 = 2;

fn host() -> Command {
    Command::new(bin("shoal-host"))
}

/// Runs the daemon with `args` on a port of its own, expecting it to refuse them at once.
fn refused(args: &[&str]) -> String {
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let mut c = host();
    if !args.contains(&"--listen") {
        c.args(["--listen", &listen]);
    }
    let out: Output = c
        .args(args)
        .args(["--iox-prefix", &format!("shoal_hc{}_", std::process::id())])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(BAD_INPUT), "{args:?}: {err}");
    err
}

#[test]
fn bad_options_exit_2_naming_the_option_and_its_value() {
    let dir = tempfile::tempdir().unwrap();
    for (lease, shown) in [("0", "0"), ("NaN", "NaN"), ("61", "61")] {
        let err = refused(&["--lease-s", lease]);
        assert!(
            err.contains(&format!("--lease-s {shown}: must be between 0.1 and 60 s")),
            "{err}"
        );
    }
    for listen in [
        "udp/127.0.0.1:7501",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:port",
        "quic/127.0.0.1",
        "7501",
    ] {
        let err = refused(&["--listen", listen]);
        assert!(
            err.contains(&format!("--listen {listen}: a zenoh TCP")),
            "{err}"
        );
    }
    // zenoh's tls/ links are refused, saying why and what to use.
    let err = refused(&["--listen", "tls/127.0.0.1:7501"]);
    assert!(
        err.contains("--listen tls/127.0.0.1:7501: zenoh's tls/ links can stall"),
        "{err}"
    );
    assert!(err.contains("eclipse-zenoh/zenoh#2557"), "{err}");
    assert!(err.contains("\"quic/ADDR:PORT\""), "{err}");
    let missing = dir.path().join("no-agent");
    let err = refused(&["--agent-bin", missing.to_str().unwrap()]);
    assert!(
        err.contains(&format!("--agent-bin {}: no such file", missing.display())),
        "{err}"
    );
    let exposed = key_file(dir.path(), "key", &[7; 32], 0o644)
        .display()
        .to_string();
    let err = refused(&["--key-file", &exposed]);
    assert!(
        err.contains(&format!("key file {exposed}: mode 644 lets others read it")),
        "{err}"
    );
    let short = key_file(dir.path(), "key", b"short\n", 0o600)
        .display()
        .to_string();
    let err = refused(&["--key-file", &short]);
    assert!(err.contains(&format!("key file {short}: 5 bytes")), "{err}");
    let file = key_file(dir.path(), "key", &[7; 32], 0o600)
        .display()
        .to_string();
    // An agent binary that exists, so that the work directory is what is refused.
    let agent = bin("shoal-host");
    let agent = agent.to_str().unwrap();
    let err = refused(&["--agent-bin", agent, "--work-dir", &format!("{file}/runs")]);
    assert!(
        err.contains(&format!("--work-dir {file}/runs: cannot make it")),
        "{err}"
    );
    let gone = dir.path().join("gone").display().to_string();
    let err = refused(&["--key-file", &gone]);
    assert!(err.contains(&format!("key file {gone}: ")), "{err}");
}

#[test]
fn a_daemon_listens_until_sigterm_then_exits_0_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let port = free_port();
    let prefix = format!("shoal_hl{}_", std::process::id());
    // No run is served here: any existing file will do as the agent binary.
    let mut child = host()
        .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
        .args(["--iox-prefix", &prefix])
        .arg("--iox-root")
        .arg(tmp.path().join("iox"))
        .arg("--agent-bin")
        .arg(bin("shoal-host"))
        // Its own work directory goes under the temporary directory.
        .env("TMPDIR", tmp.path())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the daemon ended before it listened"
        );
        assert!(t0.elapsed() < Duration::from_secs(20), "it does not listen");
        std::thread::sleep(Duration::from_millis(20));
    }
    let work = tmp.path().join(format!("shoal-host-{}", child.id()));
    assert!(
        work.is_dir(),
        "its work directory {} is not made",
        work.display()
    );
    assert!(signal(child.id(), SIGTERM), "SIGTERM");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no exit on SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert_eq!(status.code(), Some(0), "{err}");
    assert!(
        err.contains(&format!("listening on tcp/127.0.0.1:{port}")),
        "{err}"
    );
    assert!(err.contains("stopped by SIGTERM"), "{err}");
    assert!(!work.exists(), "{} is left", work.display());
    let left: Vec<_> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
