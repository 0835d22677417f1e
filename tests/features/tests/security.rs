//! A multi-host run that nobody else can read, stop or steer (issue 24, decision B22): a
//! rogue zenoh session with no key, connected to a daemon during a two-host recall run,
//! publishes random bytes, bit-flipped copies and replays of what it captured on every key
//! it saw, and declares (and drops) fake liveliness tokens; the run completes with the
//! fault-free run's `final_state_sha256` and reports what it refused. With `--encrypt` the
//! rogue decodes nothing it captured; with zenoh's link authentication (the default) it
//! cannot reach the daemon at all.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shoal::wire::host::{Down, Up};
use shoal::wire::sealed;
use shoal_test_support::cluster::*;
use shoal_test_support::{cli, final_sha, key_file, stderr, summary_json, supervisor};
use zenoh::Wait;

/// The key file of a sealed run, in `dir`.
fn run_key(dir: &Path) -> std::path::PathBuf {
    key_file(dir, "run.key", b"0123456789abcdef0123456789abcdef", 0o600)
}

/// What a rogue session captured: (key expression, payload), the first `CAP` of them.
type Captured = Arc<Mutex<Vec<(String, Vec<u8>)>>>;
const CAP: usize = 4000;

/// A zenoh peer with no key, connected to `endpoint`, capturing everything under `shoal/**`.
struct Rogue {
    session: zenoh::Session,
    captured: Captured,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Rogue {
    fn connect(endpoint: &str) -> Result<Self, String> {
        let cfg = shoal::run::hosts::zenoh_config(
            None,
            &[],
            &[endpoint.to_string()],
            Duration::from_secs(1),
            None,
        )
        .unwrap();
        let session = zenoh::open(cfg).wait().map_err(|e| e.to_string())?;
        let captured: Captured = Arc::default();
        let c = captured.clone();
        let _sub = session
            .declare_subscriber("shoal/**")
            .callback(move |s| {
                let mut c = c.lock().unwrap();
                if c.len() < CAP {
                    c.push((
                        s.key_expr().to_string(),
                        s.payload().to_bytes().into_owned(),
                    ));
                }
            })
            .wait()
            .unwrap();
        Ok(Self {
            session,
            captured,
            _sub,
        })
    }

    fn captured(&self) -> Vec<(String, Vec<u8>)> {
        self.captured.lock().unwrap().clone()
    }

    /// Waits until it captured `n` messages on the run's keys (`false`: none within `t`).
    fn wait_for(&self, n: usize, t: Duration) -> bool {
        let until = Instant::now() + t;
        while Instant::now() < until {
            let c = self.captured();
            if c.iter()
                .filter(|(k, _)| k.starts_with("shoal/run/"))
                .count()
                >= n
            {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }

    /// On every key it saw: random bytes, bit-flipped copies and verbatim replays of what it
    /// captured there; and a fake host token and a fake supervisor token, declared and
    /// dropped. Returns how many messages it sent.
    fn attack(&self, run_id: &str) -> usize {
        let captured = self.captured();
        let mut keys: Vec<&str> = captured
            .iter()
            .map(|(k, _)| k.as_str())
            .filter(|k| k.starts_with("shoal/run/"))
            .collect();
        keys.sort_unstable();
        keys.dedup();
        let mut sent = 0;
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for round in 0..3 {
            for key in &keys {
                let bytes: Vec<u8> = (0..64).map(|_| next() as u8).collect();
                self.session.put(*key, bytes).wait().unwrap();
                sent += 1;
                for (k, m) in captured.iter().filter(|(k, _)| k == key).take(20) {
                    let mut flipped = m.clone();
                    let i = (next() as usize) % flipped.len();
                    flipped[i] ^= 1 << (next() % 8);
                    self.session.put(k.as_str(), flipped).wait().unwrap();
                    self.session.put(k.as_str(), m.clone()).wait().unwrap();
                    sent += 2;
                }
            }
            let host = self
                .session
                .liveliness()
                .declare_token(format!("shoal/run/{run_id}/alive/host/a"))
                .wait()
                .unwrap();
            let sup = self
                .session
                .liveliness()
                .declare_token(format!("shoal/run/{run_id}/alive/supervisor"))
                .wait()
                .unwrap();
            std::thread::sleep(Duration::from_millis(100 + 50 * round));
            drop(host);
            drop(sup);
        }
        sent
    }
}

/// How many captured payloads on the run's keys decode as the run's messages.
fn decodable(captured: &[(String, Vec<u8>)]) -> usize {
    captured
        .iter()
        .filter(|(k, _)| k.contains("/up/") || k.contains("/down/"))
        .filter(|(_, m)| {
            let body = sealed::body_unverified(m).unwrap_or(m);
            Down::from_bytes(body).is_ok() || Up::from_bytes(body).is_ok()
        })
        .count()
}

/// The 40 s recall run on the ring on the hosts of `file`, named `run_id`, with `extra`.
fn sealed_recall(
    weights: &Path,
    file: &Path,
    out: &Path,
    run_id: &str,
    extra: &[&str],
) -> Vec<String> {
    recall_args("40", weights, file, out)
        .with(&["--run-id", run_id])
        .with(extra)
        .to_vec()
}

/// The rogue against a two-host recall run with `--no-link-auth` (the messages' own
/// sealing alone holds the run); `encrypt`: with `--encrypt`.
fn rogue_against_sealed_messages(test: &str, encrypt: bool) {
    let tmp = tempfile::tempdir().unwrap();
    let key = run_key(tmp.path());
    let weights = cli::learn_weights(tmp.path(), "1");
    let reference = tmp.path().join("reference");
    recall_in_process("40", &weights, &[], &reference);
    let mut hosts = [
        Host::start_keyed(test, "a", &key, &["--no-link-auth"]),
        Host::start_keyed(test, "b", &key, &["--no-link-auth"]),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let out = tmp.path().join("hosts");
    let run_id = format!("{test}-{}", std::process::id());
    let rogue = Rogue::connect(&hosts[0].endpoint).unwrap();
    let mut extra = vec!["--key-file", key.to_str().unwrap(), "--no-link-auth"];
    if encrypt {
        extra.push("--encrypt");
    }
    let mut run = Running::start(&sealed_recall(&weights, &file, &out, &run_id, &extra));
    run.wait_for("host b: agents", Duration::from_secs(60));
    assert!(
        rogue.wait_for(50, Duration::from_secs(60)),
        "the rogue, connected to host a without a key, saw the run's messages (no link gate)"
    );
    let sent = rogue.attack(&run_id);
    let (ok, err) = run.finish();
    assert!(ok, "the run survives the rogue:\n{err}");
    assert_eq!(
        final_sha(&out),
        final_sha(&reference),
        "the rogue changed nothing"
    );
    let s = summary_json(&out);
    let r = &s["rejected_messages"];
    let total = r["total"].as_u64().unwrap();
    assert!(total > 0, "{r}");
    let count = |why: &str| -> u64 {
        r["by_key"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["why"] == why)
            .map(|c| c["count"].as_u64().unwrap())
            .sum()
    };
    assert!(count("forged") > 0, "random bytes and flipped bits: {r}");
    assert!(count("replayed") > 0, "verbatim replays: {r}");
    assert!(
        r["by_key"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["key"].as_str().unwrap().contains("/down/")),
        "the hosts' refusals are in: {r}"
    );
    // The rogue sent more than it managed to have refused only if zenoh did not route all
    // of it; never less refused than zero, never a message counted twice by one inbox.
    assert!(total <= 4 * sent as u64, "{total} refused of {sent} sent");
    let captured = rogue.captured();
    let decoded = decodable(&captured);
    if encrypt {
        assert_eq!(decoded, 0, "nothing the rogue captured decodes");
    } else {
        assert!(decoded > 0, "the same check finds clear messages");
    }
    drop(rogue);
    assert_clean(&mut hosts);
}

#[test]
fn a_rogue_session_neither_stops_nor_changes_a_sealed_run_and_is_counted() {
    rogue_against_sealed_messages("rogue", false);
}

#[test]
fn a_rogue_session_reads_nothing_of_an_encrypted_run() {
    rogue_against_sealed_messages("crypt", true);
}

#[test]
fn with_link_authentication_a_rogue_session_cannot_reach_a_daemon() {
    let tmp = tempfile::tempdir().unwrap();
    let key = run_key(tmp.path());
    let mut hosts = [
        Host::start_keyed("gate", "a", &key, &[]),
        Host::start_keyed("gate", "b", &key, &[]),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let out = tmp.path().join("hosts");
    // zenoh may refuse the session outright (its link failed), or open it with no link.
    let rogue = Rogue::connect(&hosts[0].endpoint);
    let o = on_hosts(
        "topologies/ring.toml",
        "2",
        &file,
        &out,
        &["--key-file", key.to_str().unwrap(), "--quiet"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    if let Ok(rogue) = &rogue {
        assert!(
            rogue.captured().is_empty(),
            "the rogue's session got no link, so no subscription: {:?}",
            rogue.captured().first()
        );
    }
    assert_eq!(summary_json(&out)["rejected_messages"]["total"], 0);
    drop(rogue);
    assert_clean(&mut hosts);
}

/// A member with the key (this test) asks a live daemon for its greeting: its zenoh id and
/// challenge.
fn greeting(session: &zenoh::Session, key: &sealed::Key) -> (String, shoal::wire::host::Hello) {
    let query = [7u8; 16];
    let until = Instant::now() + Duration::from_secs(20);
    while Instant::now() < until {
        let replies = session
            .get(shoal::run::hosts::hello_key("*"))
            .payload(query.to_vec())
            .timeout(Duration::from_millis(500))
            .wait()
            .unwrap();
        while let Ok(r) = replies.recv() {
            let Ok(s) = r.result() else { continue };
            let k = s.key_expr().as_str().to_string();
            let m = sealed::open(&key.plan_key(), &k, &s.payload().to_bytes()).unwrap();
            let h = shoal::wire::host::Hello::from_bytes(&m.body).unwrap();
            assert_eq!(h.query, query, "the greeting answers this query");
            let zid = k
                .trim_start_matches("shoal/daemon/")
                .trim_end_matches("/hello");
            return (zid.to_string(), h);
        }
    }
    panic!("no greeting");
}

/// The daemon's answer to `bytes` on its plan key (opened under the run's key if it is
/// sealed; the refusal of a plan that did not open comes as it is).
fn ask_plan(session: &zenoh::Session, zid: &str, bytes: Vec<u8>) -> String {
    let replies = session
        .get(shoal::run::hosts::plan_key(zid))
        .payload(bytes)
        .timeout(Duration::from_secs(20))
        .wait()
        .unwrap();
    let r = replies.recv().expect("an answer");
    let b = r.result().unwrap().payload().to_bytes().into_owned();
    let body = sealed::body_unverified(&b).map_or(b.clone(), <[u8]>::to_vec);
    format!(
        "{:?}",
        shoal::wire::host::PlanReply::from_bytes(&body).unwrap()
    )
}

/// A plan sealed under the daemon's key that asks for 5 000 agents on a 64³ lattice is
/// refused before anything starts, saying why; the same bytes sent again (a replayed
/// plan) are refused as replayed.
#[test]
fn a_daemon_refuses_an_absurd_plan_and_its_replay_naming_why() {
    use shoal::config::plan::Resolved;
    use shoal::config::scenario::Scenario;
    use shoal::wire::host::PlanMsg;
    let tmp = tempfile::tempdir().unwrap();
    let key_path = run_key(tmp.path());
    let key = sealed::Key::load(&key_path).unwrap();
    let mut hosts = [Host::start_keyed("absurd", "a", &key_path, &[])];
    let cfg = shoal::run::hosts::zenoh_config(
        None,
        &[],
        &[hosts[0].endpoint.clone()],
        Duration::from_secs(1),
        Some((&key, None)),
    )
    .unwrap();
    let session = zenoh::open(cfg).wait().unwrap();
    let (zid, hello) = greeting(&session, &key);
    let plan = shoal_test_support::learn_plan(Scenario::paper(), "ring");
    // The supervisor would refuse to plan this; a plan is bytes from outside the daemon.
    let mut resolved = Resolved::of(&plan);
    resolved.scenario.lattice.points_per_axis = 64;
    resolved.topology = shoal::world::topology::Topology::from_arg("ring:5000")
        .unwrap()
        .file()
        .clone();
    let msg = PlanMsg {
        run_id: "absurd".into(),
        host: "a".into(),
        resolved: toml::to_string(&resolved).unwrap(),
        window: 32,
        trivial: false,
        hosts: vec!["a".into()],
        host_of: vec![0; 5000],
        weights: vec![],
        nonce: sealed::random(),
        challenge: hello.challenge,
        daemon: zid.clone(),
        listen: hello.listen.clone(),
        expires_unix_ms: shoal::run::hosts::unix_ms() + 60_000,
        encrypt: false,
    };
    let bytes = shoal::run::hosts::guard::seal_plan(Some(&key), &zid, &msg);
    let first = ask_plan(&session, &zid, bytes.clone());
    assert!(first.contains("too large"), "{first}");
    assert!(first.contains("GiB of RBF weights"), "{first}");
    let again = ask_plan(&session, &zid, bytes);
    assert!(again.contains("a replayed plan"), "{again}");
    let _ = session.close().wait();
    let logs = assert_clean(&mut hosts);
    assert!(logs[0].contains("too large"), "{}", logs[0]);
    assert_eq!(logs[0].matches("accepted").count(), 0, "{}", logs[0]);
    assert!(
        std::fs::read_dir(hosts[0].dir.path().join("work"))
            .unwrap()
            .filter_map(Result::ok)
            .all(|e| e.file_name().to_string_lossy().starts_with('.')),
        "nothing of the refused run is left in the daemon's work directory"
    );
}

/// The peak resident memory of process `pid`, KiB.
fn peak_kib(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let l = s.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    l.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// A rogue without the key floods the run's keys with garbage (as fast as it can, aiming
/// at 10⁵ messages a second) during a two-host recall run without the link gate: the run
/// completes with the fault-free bits, the daemons' memory does not grow with the flood,
/// and the refused messages are counted. (The slowdown is measured in BENCHMARKS.md.)
#[test]
fn a_flood_of_garbage_neither_changes_the_run_nor_grows_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let key = run_key(tmp.path());
    let weights = cli::learn_weights(tmp.path(), "1");
    let mut hosts = [
        Host::start_keyed("flood", "a", &key, &["--no-link-auth"]),
        Host::start_keyed("flood", "b", &key, &["--no-link-auth"]),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let extra = ["--key-file", key.to_str().unwrap(), "--no-link-auth"];
    // A quiet run first: its bits, and the daemons' memory after a run.
    let quiet = tmp.path().join("quiet");
    let o = supervisor(&sealed_recall(&weights, &file, &quiet, "flood-q", &extra));
    assert!(o.status.success(), "{}", stderr(&o));
    let before: Vec<u64> = hosts.iter().map(|h| peak_kib(h.pid())).collect();
    let rogue = Rogue::connect(&hosts[0].endpoint).unwrap();
    let run_id = format!("flood-{}", std::process::id());
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (s, st, rid) = (rogue.session.clone(), stop.clone(), run_id.clone());
    let flooder = std::thread::spawn(move || {
        let keys = [
            format!("shoal/run/{rid}/down/a"),
            format!("shoal/run/{rid}/down/b"),
            format!("shoal/run/{rid}/up/a"),
        ];
        let mut sent = 0u64;
        let t0 = Instant::now();
        while !st.load(std::sync::atomic::Ordering::SeqCst) {
            for k in &keys {
                let _ = s.put(k.as_str(), vec![sent as u8; 64]).wait();
                sent += 1;
            }
        }
        (sent, t0.elapsed())
    });
    let out = tmp.path().join("flooded");
    let o = supervisor(&sealed_recall(&weights, &file, &out, &run_id, &extra));
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let (sent, took) = flooder.join().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        final_sha(&out),
        final_sha(&quiet),
        "the flood changed nothing"
    );
    let refused = summary_json(&out)["rejected_messages"]["total"]
        .as_u64()
        .unwrap();
    let wall = |d: &Path| summary_json(d)["wall_s"].as_f64().unwrap();
    eprintln!(
        "flood: {sent} messages in {:.2} s ({:.0}/s), {refused} refused and counted; run wall {:.2} s flooded, {:.2} s quiet",
        took.as_secs_f64(),
        sent as f64 / took.as_secs_f64(),
        wall(&out),
        wall(&quiet)
    );
    assert!(refused > 0, "the flood reached the run and was counted");
    for (h, b) in hosts.iter().zip(before) {
        let after = peak_kib(h.pid());
        assert!(
            after < b + 64 * 1024,
            "host {}: peak memory {b} KiB before the flood, {after} KiB after",
            h.name
        );
    }
    drop(rogue);
    assert_clean(&mut hosts);
}
