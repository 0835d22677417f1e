//! Multi-host runs on one machine: every host daemon (`shoal-host`) its own process with its
//! own iceoryx2 prefix and root (so no shared memory can short-circuit zenoh), zenoh over
//! 127.0.0.1 with multicast scouting off, ports of the test's own.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use shoal_test_support::cli::{self, Args};
use shoal_test_support::cluster::*;
use shoal_test_support::{
    SIGCONT, SIGSTOP, final_sha, free_port, key_file, root, shm_files, stderr, summary_json,
    supervisor_bin,
};

#[test]
fn a_ring_across_two_hosts_gives_the_in_process_bits_and_leaves_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [
        Host::start("ring2", "a", None),
        Host::start("ring2", "b", None),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let reference = tmp.path().join("in-process");
    in_process("topologies/ring.toml", "4", &reference);
    let out = tmp.path().join("hosts");
    let o = on_hosts("topologies/ring.toml", "4", &file, &out, &[]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("host a: agents 1-2"), "{err}");
    assert!(err.contains("host b: agents 3-5"), "{err}");
    assert!(err.contains("edges between agents cross hosts"), "{err}");
    assert_eq!(final_sha(&out), final_sha(&reference));
    assert_eq!(
        rows(&out.join("telemetry.csv")),
        rows(&reference.join("telemetry.csv"))
    );
    // The learned W̄ came back from the hosts.
    for i in 1..=5 {
        assert!(
            out.join(format!("weights/agent-{i}.wbar")).is_file(),
            "agent {i}"
        );
    }
    // A daemon serves the next run too: recall on the learned W̄, now partitioned.
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let weights = out.join("weights");
    let recall = tmp.path().join("recall");
    let o = on_hosts(
        "topologies/ring.toml",
        "2",
        &file,
        &recall,
        &[
            "--mode",
            "recall",
            "--weights",
            weights.to_str().unwrap(),
            "--quiet",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let reference = tmp.path().join("recall-in-process");
    recall_in_process("2", &weights, &[], &reference);
    assert_eq!(final_sha(&recall), final_sha(&reference));
    let logs = assert_clean(&mut hosts);
    for l in &logs {
        assert_eq!(l.matches("accepted").count(), 2, "{l}");
        assert_eq!(l.matches("ended").count(), 2, "{l}");
    }
}

/// The multi-host backend through the library's entry point, not the binary: the same
/// `final_state_sha256`, telemetry in memory and W̄ as in-process, nothing written.
#[test]
fn the_entry_point_on_two_hosts_gives_the_in_process_bits_in_memory() {
    use shoal::config::scenario::Scenario;
    use shoal::output::Outputs;
    use shoal::run::hosts::{HostsFile, MultiHost};
    use shoal::run::{Backend, Run};
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [Host::start("api", "a", None), Host::start("api", "b", None)];
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let mut s = Scenario::paper();
    s.duration_s = 1.0;
    let plan = shoal_test_support::learn_plan(s, "ring");
    let run = |backend| {
        Run::new(plan.clone(), backend, Outputs::memory())
            .unwrap()
            .execute(&mut |_| {})
            .unwrap()
    };
    let reference = run(Backend::InProcess);
    let mut mh = MultiHost::new(
        HostsFile::load(&file).unwrap(),
        &file.display().to_string(),
        format!("api-{}", std::process::id()),
    );
    mh.quiet = true;
    let across = run(Backend::MultiHost(Box::new(mh)));
    assert_eq!(
        across.summary.final_state_sha256,
        reference.summary.final_state_sha256
    );
    let (a, b) = (reference.memory.unwrap(), across.memory.unwrap());
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.telemetry.values), bits(&b.telemetry.values));
    assert_eq!(bits(&a.wbar), bits(&b.wbar));
    assert!(
        a.wbar.iter().any(|w| *w != 0.0),
        "W-bar came back from the hosts"
    );
    assert_clean(&mut hosts);
}

#[test]
fn a_daemon_with_a_key_refuses_links_and_plans_without_it_and_nothing_starts() {
    let tmp = tempfile::tempdir().unwrap();
    let host_key = key_file(
        tmp.path(),
        "host.key",
        b"0123456789abcdef0123456789abcdef\n",
        0o600,
    );
    let other = key_file(
        tmp.path(),
        "other.key",
        b"fedcba9876543210fedcba9876543210\n",
        0o600,
    );
    let (hk, ok) = (host_key.to_str().unwrap(), other.to_str().unwrap());
    // zenoh's link authentication (the default with a key): a supervisor with another key,
    // or none, cannot even reach the daemon.
    let mut gated = [Host::start_keyed("key", "a", &host_key, &[])];
    let file = hosts_file(tmp.path(), &[(&gated[0], None)]);
    let out = tmp.path().join("run");
    let o = on_hosts(
        "topologies/ring.toml",
        "1",
        &file,
        &out,
        &["--key-file", ok],
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("no shoal-host daemon answered"), "{err}");
    assert!(
        err.contains("zenoh refuses links to a daemon without the same key"),
        "{err}"
    );
    let o = on_hosts("topologies/ring.toml", "1", &file, &out, &[]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("a daemon started with --key-file refuses"),
        "{err}"
    );
    // With the host's key it runs, and says that it refused nothing.
    let o = on_hosts(
        "topologies/ring.toml",
        "1",
        &file,
        &out,
        &["--key-file", hk],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("\nrejected messages: 0\n"), "{table}");
    assert_eq!(summary_json(&out)["rejected_messages"]["total"], 0);
    let logs = assert_clean(&mut gated);
    assert_eq!(logs[0].matches("accepted").count(), 1, "{}", logs[0]);
    // Without the link gate on both sides the daemon reads the plan, and refuses it.
    let mut open = [Host::start_keyed(
        "key",
        "b",
        &host_key,
        &["--no-link-auth"],
    )];
    let file = hosts_file(tmp.path(), &[(&open[0], None)]);
    let o = on_hosts(
        "topologies/ring.toml",
        "1",
        &file,
        &out,
        &["--key-file", ok, "--no-link-auth"],
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("host b refused the run"), "{err}");
    assert!(err.contains("the daemon has another --key-file"), "{err}");
    let o = on_hosts("topologies/ring.toml", "1", &file, &out, &[]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("this supervisor has no --key-file"), "{err}");
    let logs = assert_clean(&mut open);
    assert_eq!(logs[0].matches("accepted").count(), 0, "{}", logs[0]);
}

/// A certificate authority of its own in `dir/<tag>/`, a certificate it signed for 127.0.0.1
/// (for listening and connecting), and a zenoh configuration file for mutual TLS with them
/// that trusts `trust`'s authority (`None`: its own). zenoh's QUIC links take the
/// `transport.link.tls` keys.
fn mtls_config(dir: &Path, tag: &str, trust: Option<&str>) -> PathBuf {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer,
        KeyPair, KeyUsagePurpose,
    };
    let root = dir.join(trust.unwrap_or(tag)).join("ca.pem");
    let dir = dir.join(tag);
    std::fs::create_dir_all(&dir).unwrap();
    let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(DnType::CommonName, format!("shoal test CA {tag}"));
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_key = KeyPair::generate().unwrap();
    let ca_cert = ca.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca, ca_key);
    let mut node = CertificateParams::new(vec!["127.0.0.1".to_string()]).unwrap();
    node.distinguished_name
        .push(DnType::CommonName, format!("shoal test node {tag}"));
    node.use_authority_key_identifier_extension = true;
    node.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    node.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    let node_key = KeyPair::generate().unwrap();
    let node_cert = node.signed_by(&node_key, &issuer).unwrap();
    let ca_pem = dir.join("ca.pem");
    let cert_pem = dir.join("node.pem");
    let key_pem = dir.join("node-key.pem");
    std::fs::write(&ca_pem, ca_cert.pem()).unwrap();
    std::fs::write(&cert_pem, node_cert.pem()).unwrap();
    std::fs::write(&key_pem, node_key.serialize_pem()).unwrap();
    std::fs::set_permissions(&key_pem, std::fs::Permissions::from_mode(0o600)).unwrap();
    let config = dir.join("zenoh.json5");
    let (ca, cert, key) = (root.display(), cert_pem.display(), key_pem.display());
    std::fs::write(
        &config,
        format!(
            r#"{{
  transport: {{ link: {{ tls: {{
    root_ca_certificate: "{ca}",
    listen_certificate: "{cert}",
    listen_private_key: "{key}",
    connect_certificate: "{cert}",
    connect_private_key: "{key}",
    enable_mtls: true,
    verify_name_on_connect: true,
  }} }} }},
}}
"#
        ),
    )
    .unwrap();
    config
}

#[test]
fn a_ring_over_quic_with_mutual_tls_gives_the_in_process_bits_and_a_stranger_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let ours = mtls_config(tmp.path(), "ours", None);
    let mut hosts = [
        Host::start_quic("quic", "a", &ours),
        Host::start_quic("quic", "b", &ours),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let reference = tmp.path().join("in-process");
    in_process("topologies/ring.toml", "4", &reference);
    let out = tmp.path().join("hosts");
    let o = on_hosts(
        "topologies/ring.toml",
        "4",
        &file,
        &out,
        &["--zenoh-config", ours.to_str().unwrap(), "--quiet"],
    );
    if !o.status.success() {
        let logs: Vec<String> = hosts.iter_mut().map(Host::stop).collect();
        panic!("{}\nhost a:\n{}\nhost b:\n{}", stderr(&o), logs[0], logs[1]);
    }
    assert_eq!(final_sha(&out), final_sha(&reference));
    // A supervisor that trusts the hosts' authority but whose own certificate another
    // authority signed is refused by the daemons (mutual TLS): it finds no daemon, and no
    // daemon starts anything.
    let theirs = mtls_config(tmp.path(), "theirs", Some("ours"));
    let stranger = tmp.path().join("stranger");
    let o = on_hosts(
        "topologies/ring.toml",
        "2",
        &file,
        &stranger,
        &["--zenoh-config", theirs.to_str().unwrap(), "--quiet"],
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("no shoal-host daemon answered"), "{err}");
    assert!(err.contains("certificates"), "{err}");
    // Its outputs are those of a run that never stepped: the telemetry header alone.
    assert!(!stranger.join("summary.json").exists());
    assert_eq!(rows(&stranger.join("telemetry.csv")), 1);
    // Nor does a supervisor without certificates.
    let plain = tmp.path().join("plain");
    let o = on_hosts("topologies/ring.toml", "2", &file, &plain, &["--quiet"]);
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("no shoal-host daemon answered"), "{err}");
    let logs = assert_clean(&mut hosts);
    for l in &logs {
        assert_eq!(l.matches("accepted").count(), 1, "{l}");
    }
}

#[test]
fn bad_hosts_files_are_refused_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let cases = [
        ("", "missing field `hosts`"),
        (
            "[[hosts]]\nname = \"a\"\nendpoint = \"tcp/127.0.0.1:1\"\nport = 3\n",
            "unknown field",
        ),
        (
            "[[hosts]]\nname = \"a b\"\nendpoint = \"tcp/127.0.0.1:1\"\n",
            "hosts[0].name",
        ),
        (
            "[[hosts]]\nname = \"a\"\nendpoint = \"udp/127.0.0.1:1\"\n",
            "hosts[0].endpoint",
        ),
        (
            "[[hosts]]\nname = \"a\"\nendpoint = \"tls/127.0.0.1:1\"\n",
            "hosts[0].endpoint = \"tls/127.0.0.1:1\": zenoh's tls/ links can stall",
        ),
        (
            "[[hosts]]\nname = \"a\"\nendpoint = \"tcp/127.0.0.1:1\"\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/127.0.0.1:2\"\n",
            "hosts[1].name",
        ),
        (
            "[[hosts]]\nname = \"a\"\nendpoint = \"tcp/127.0.0.1:1\"\nagents = [9]\n",
            "hosts[0].agents: 9 is not an agent",
        ),
        (
            "lease_s = -1\n[[hosts]]\nname = \"a\"\nendpoint = \"tcp/127.0.0.1:1\"\n",
            "lease_s",
        ),
    ];
    for (text, want) in cases {
        let p = tmp.path().join("hosts.toml");
        std::fs::write(&p, text).unwrap();
        let out = tmp.path().join("run");
        let o = on_hosts("topologies/ring.toml", "1", &p, &out, &[]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains("hosts.toml"), "{text}: {err}");
        assert!(err.contains(want), "{text}: want {want:?} in {err}");
        assert!(!out.exists(), "{text}: nothing is written");
    }
    // A daemon that is not there is named.
    let p = tmp.path().join("hosts.toml");
    std::fs::write(
        &p,
        format!(
            "[[hosts]]\nname = \"gone\"\nendpoint = \"tcp/127.0.0.1:{}\"\n",
            free_port()
        ),
    )
    .unwrap();
    let o = on_hosts(
        "topologies/ring.toml",
        "1",
        &p,
        &tmp.path().join("run2"),
        &[],
    );
    let err = stderr(&o);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("host gone: no shoal-host daemon answered"),
        "{err}"
    );
    let _ = root();
}

#[test]
fn a_host_killed_mid_run_fails_over_and_the_run_completes_with_every_row() {
    let tmp = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(tmp.path(), "1");
    let mut hosts = [Host::start("fo9", "a", None), Host::start("fo9", "b", None)];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let out = tmp.path().join("hosts");
    // Recall at consensus (the ring's observers agree to ~1e-8 by 30 s) with the
    // neighbours' rejoin: a restart there is invisible in the tracking metrics.
    let mut run = Running::recall_on_hosts("60", &w, &file, &out);
    wait_until_past(&out, 5, 32.0, DT_S);
    let killed_at = Instant::now();
    let log_b = hosts[1].kill_9();
    let seen = run.wait_for("host b is gone", Duration::from_secs(10));
    let detect = seen - killed_at;
    eprintln!("host b SIGKILLed: failover after {detect:?}");
    assert!(detect < Duration::from_secs(3), "detected after {detect:?}");
    let (ok, err) = run.finish();
    assert!(ok, "{err}");
    assert!(err.contains("its agents move: 3->a, 4->a, 5->a"), "{err}");
    assert!(log_b.contains("accepted"), "{log_b}");
    let s = summary_json(&out);
    let restarts = s["restarts"].as_array().unwrap();
    let mut agents: Vec<u64> = restarts
        .iter()
        .map(|r| r["agent"].as_u64().unwrap())
        .collect();
    agents.sort_unstable();
    assert_eq!(agents, [3, 4, 5], "{restarts:?}");
    assert!(
        restarts.iter().all(|r| r["reason"] == "crashed"),
        "{restarts:?}"
    );
    // Every step of every agent is in the telemetry once.
    assert_every_step_once(&out, 3000, 5);
    // The tracking metrics are the fault-free run's to 1e-9 m.
    let free = tmp.path().join("fault-free");
    recall_in_process("60", &w, &[], &free);
    let free = summary_json(&free);
    for (a, b) in s["agents"]
        .as_array()
        .unwrap()
        .iter()
        .zip(free["agents"].as_array().unwrap())
    {
        for key in ["tracking_rms_m", "tracking_max_m"] {
            let (x, y) = (a[key].as_f64().unwrap(), b[key].as_f64().unwrap());
            assert!(
                (x - y).abs() <= 1e-9,
                "agent {}: {key} {x} against {y}",
                a["id"]
            );
        }
    }
    // A daemon started again on the killed one's prefix and root removes what it left.
    hosts[1].restart();
    assert_clean(&mut hosts);
}

#[test]
fn a_silent_host_is_detected_within_the_lease_and_the_run_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(tmp.path(), "1");
    // A host's silence is noticed within its own lease (its --lease-s, which its zenoh
    // links announce); hosts.toml's is the supervisor's.
    let lease = Duration::from_millis(500);
    let mut hosts = [
        Host::start_with("stop", "a", &["--lease-s", "0.5"]),
        Host::start_with("stop", "b", &["--lease-s", "0.5"]),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    with_lease(&file, lease.as_secs_f64());
    let out = tmp.path().join("hosts");
    let mut run = Running::recall_on_hosts("40", &w, &file, &out);
    wait_until_past(&out, 5, 5.0, DT_S);
    let stopped_at = Instant::now();
    hosts[1].signal(SIGSTOP);
    let seen = run.wait_for("host b is gone", Duration::from_secs(10));
    let detect = seen - stopped_at;
    eprintln!("host b SIGSTOPped: detected after {detect:?} (lease {lease:?})");
    hosts[1].signal(SIGCONT);
    // zenoh closes a link that has been silent for the lease; its keep-alives go every
    // quarter lease.
    assert!(
        detect <= lease + lease / 2,
        "detected after {detect:?}, lease {lease:?}"
    );
    let (ok, err) = run.finish();
    assert!(ok, "{err}");
    assert!(err.contains("its liveliness token vanished"), "{err}");
    assert_every_step_once(&out, 2000, 5);
    // The host that woke up again ended its part of the run and removed it.
    let t0 = Instant::now();
    while !shm_files(&hosts[1].prefix).is_empty() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let logs = assert_clean(&mut hosts);
    assert!(
        logs[1].contains("the supervisor is gone") || logs[1].contains("ended"),
        "{}",
        logs[1]
    );
}

#[test]
fn a_planned_host_loss_gives_the_same_bits_every_time_on_three_hosts() {
    let tmp = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(tmp.path(), "1");
    let mut hosts = [
        Host::start("kh", "a", None),
        Host::start("kh", "b", None),
        Host::start("kh", "c", None),
    ];
    let file = hosts_file(
        tmp.path(),
        &[
            (&hosts[0], Some(&[1, 2])),
            (&hosts[1], Some(&[3])),
            (&hosts[2], None),
        ],
    );
    let run = |name: &str| {
        let out = tmp.path().join(name);
        let o = on_hosts(
            "topologies/ring.toml",
            "3",
            &file,
            &out,
            &[
                "--mode",
                "recall",
                "--weights",
                w.to_str().unwrap(),
                "--kill-host",
                "b@1",
                "--kill-host",
                "c@2",
            ],
        );
        let err = stderr(&o);
        assert!(o.status.success(), "{err}");
        assert!(err.contains("host b is ended as planned"), "{err}");
        assert!(err.contains("host c is ended as planned"), "{err}");
        out
    };
    let (first, second) = (run("first"), run("second"));
    assert_eq!(final_sha(&first), final_sha(&second));
    let s = summary_json(&first);
    assert!(
        s["restarts"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["reason"] == "scheduled"),
        "{}",
        s["restarts"]
    );
    // Agent 3 at 1 s, and then everything on host c at 2 s (4, 5 and whoever went there).
    let kills = restarts_as_kills(&s, DT_S);
    assert!(kills.contains(&"3@1".to_string()), "{kills:?}");
    assert!(
        kills.contains(&"4@2".to_string()) && kills.contains(&"5@2".to_string()),
        "{kills:?}"
    );
    let reference = tmp.path().join("in-process");
    recall_in_process("3", &w, &kills, &reference);
    assert_eq!(final_sha(&first), final_sha(&reference), "kills {kills:?}");
    // Bad input is named, and nothing is started.
    for (k, want) in [
        ("d@1", "no host \"d\""),
        ("a@9", "not before the end"),
        ("a@x", "not a number"),
    ] {
        let o = on_hosts(
            "topologies/ring.toml",
            "3",
            &file,
            &tmp.path().join("bad"),
            &["--weights", w.to_str().unwrap(), "--kill-host", k],
        );
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{k}: {err}");
        assert!(err.contains(want), "{k}: want {want:?} in {err}");
    }
    let o = on_hosts(
        "topologies/ring.toml",
        "3",
        &file,
        &tmp.path().join("bad"),
        &["--kill-host", "b@1"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("needs --weights"), "{}", stderr(&o));
    let logs = assert_clean(&mut hosts);
    for l in &logs {
        assert_eq!(l.matches("accepted").count(), 2, "{l}");
    }
}

#[test]
fn a_star_and_a_twenty_agent_ring_on_three_hosts_give_the_in_process_bits() {
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [
        Host::start("three", "a", None),
        Host::start("three", "b", None),
        Host::start("three", "c", None),
    ];
    let file = hosts_file(
        tmp.path(),
        &[(&hosts[0], None), (&hosts[1], None), (&hosts[2], None)],
    );
    let fleet = ["--scenario", "scenarios/fleet.toml"];
    for (topology, duration, extra) in [
        ("topologies/star.toml", "3", &[][..]),
        ("ring:20", "1", &fleet[..]),
    ] {
        let reference = tmp
            .path()
            .join(format!("{}-in-process", topology.replace(['/', ':'], "-")));
        in_process_with(topology, duration, &reference, extra);
        let out = tmp.path().join(topology.replace(['/', ':'], "-"));
        let o = on_hosts(topology, duration, &file, &out, extra);
        let err = stderr(&o);
        assert!(o.status.success(), "{topology}: {err}");
        for h in ["a", "b", "c"] {
            assert!(
                err.contains(&format!("host {h}: agents")),
                "{topology}: {err}"
            );
        }
        assert_eq!(final_sha(&out), final_sha(&reference), "{topology}");
    }
    assert_clean(&mut hosts);
}

/// Processes whose command line holds `text`.
fn processes_with(text: &str) -> Vec<u32> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Ok(c) = std::fs::read(e.path().join("cmdline"))
            && String::from_utf8_lossy(&c).contains(text)
            && pid != std::process::id()
        {
            found.push(pid);
        }
    }
    found
}

#[test]
fn the_supervisors_death_stops_every_hosts_agents_and_the_hosts_serve_the_next_run() {
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [
        Host::start("sup9", "a", None),
        Host::start("sup9", "b", None),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], None), (&hosts[1], None)]);
    let out = tmp.path().join("killed");
    let mut run = Running::start(
        &Args::ring(&out)
            .duration_s("60")
            .with(&["--hosts", file.to_str().unwrap()])
            .to_vec(),
    );
    wait_until_past(&out, 5, 2.0, DT_S);
    let agents = |h: &Host| {
        let mut p = processes_with(&format!("--iox-prefix\u{0}{}", h.prefix));
        p.retain(|&pid| pid != h.pid());
        p
    };
    assert_eq!(agents(&hosts[0]).len() + agents(&hosts[1]).len(), 5);
    run.child.kill().unwrap();
    let killed_at = Instant::now();
    let _ = run.finish();
    while hosts.iter().any(|h| !agents(h).is_empty()) {
        assert!(
            killed_at.elapsed() < Duration::from_secs(5),
            "agents still run {:?} after the supervisor was killed",
            killed_at.elapsed()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!(
        "every host's agents stopped {:?} after the supervisor's SIGKILL",
        killed_at.elapsed()
    );
    let next = tmp.path().join("next");
    let o = on_hosts("topologies/ring.toml", "1", &file, &next, &["--quiet"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let logs = assert_clean(&mut hosts);
    for l in &logs {
        assert!(
            l.contains("the supervisor is gone; its agents here were stopped"),
            "{l}"
        );
        assert_eq!(l.matches("accepted").count(), 2, "{l}");
    }
}

/// Two network namespaces joined by a veth pair (10.77.<k>.1 and .2), each end delayed by
/// `tc netem` where the kernel has it; removed (with the pair) when dropped.
struct Netns {
    names: [String; 2],
    /// Why the link is not delayed (the kernel has no netem), if it is not.
    undelayed: Option<String>,
}

impl Netns {
    /// `Err`: why this machine cannot (not root, no `ip netns`, no netem).
    fn new(tag: &str, delay: &str) -> Result<Self, String> {
        let pid = std::process::id();
        let names = [format!("shoal{tag}a{pid}"), format!("shoal{tag}b{pid}")];
        let mut ns = Self {
            names,
            undelayed: None,
        };
        let [a, b] = &ns.names;
        let (va, vb) = (format!("sva{pid}"), format!("svb{pid}"));
        let k = pid % 250;
        let steps: Vec<Vec<String>> = [
            format!("netns add {a}"),
            format!("netns add {b}"),
            format!("link add {va} type veth peer name {vb}"),
            format!("link set {va} netns {a}"),
            format!("link set {vb} netns {b}"),
            format!("-n {a} addr add 10.77.{k}.1/24 dev {va}"),
            format!("-n {b} addr add 10.77.{k}.2/24 dev {vb}"),
            format!("-n {a} link set {va} up"),
            format!("-n {b} link set {vb} up"),
            format!("-n {a} link set lo up"),
            format!("-n {b} link set lo up"),
        ]
        .iter()
        .map(|s| s.split(' ').map(String::from).collect())
        .collect();
        for args in steps {
            let o = Command::new("ip")
                .args(&args)
                .output()
                .map_err(|e| format!("ip: {e}"))?;
            if !o.status.success() {
                return Err(format!(
                    "`ip {}` failed: {}",
                    args.join(" "),
                    String::from_utf8_lossy(&o.stderr).trim()
                ));
            }
        }
        for (n, v) in [(a, &va), (b, &vb)] {
            let o = Command::new("tc")
                .args([
                    "-n", n, "qdisc", "add", "dev", v, "root", "netem", "delay", delay,
                ])
                .output()
                .map_err(|e| format!("tc: {e}"))?;
            if !o.status.success() {
                ns.undelayed = Some(format!(
                    "`tc qdisc add … netem delay {delay}` failed: {}",
                    String::from_utf8_lossy(&o.stderr).trim()
                ));
                break;
            }
        }
        Ok(ns)
    }

    fn ip(&self, side: usize) -> String {
        format!("10.77.{}.{}", std::process::id() % 250, side + 1)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).output();
        }
    }
}

#[test]
fn hosts_in_two_network_namespaces_over_a_delayed_veth_give_the_in_process_bits() {
    let ns = match Netns::new("t", "2ms") {
        Ok(ns) => ns,
        Err(why) => {
            // Loud; CI (root, with ip and tc) sets SHOAL_REQUIRE_NETNS and fails here.
            eprintln!(
                "SKIPPED hosts_in_two_network_namespaces_over_a_delayed_veth_give_the_in_process_bits: this machine cannot make network namespaces: {why}"
            );
            assert!(
                std::env::var_os("SHOAL_REQUIRE_NETNS").is_none(),
                "SHOAL_REQUIRE_NETNS is set, and the network-namespace test cannot run: {why}"
            );
            return;
        }
    };
    if let Some(why) = &ns.undelayed {
        // This machine's kernel may lack sch_netem: the namespaces still separate the hosts.
        eprintln!(
            "NOT DELAYED: the veth link between the namespaces has no netem delay here: {why}"
        );
    }
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [
        Host::start_in("ns", "a", &ns.names[0], &ns.ip(0)),
        Host::start_in("ns", "b", &ns.names[1], &ns.ip(1)),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let reference = tmp.path().join("in-process");
    in_process("topologies/ring.toml", "2", &reference);
    // The supervisor runs in host a's namespace: host b is across the delayed link.
    let out = tmp.path().join("hosts");
    let o = Command::new("ip")
        .args(["netns", "exec", &ns.names[0]])
        .arg(supervisor_bin())
        .current_dir(root())
        .args(
            Args::ring(&out)
                .duration_s("2")
                .with(&["--hosts", file.to_str().unwrap()])
                .quiet()
                .to_vec(),
        )
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(final_sha(&out), final_sha(&reference));
    assert_clean(&mut hosts);
}

#[test]
fn agents_killed_on_a_remote_host_are_restarted_there_with_the_in_process_bits() {
    let tmp = tempfile::tempdir().unwrap();
    let w = cli::learn_weights(tmp.path(), "1");
    let mut hosts = [
        Host::start("kill", "a", None),
        Host::start("kill", "b", None),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let kills = ["3@1.5".to_string(), "1@2".to_string(), "5@2".to_string()];
    let out = tmp.path().join("hosts");
    let mut extra = vec![
        "--mode",
        "recall",
        "--weights",
        w.to_str().unwrap(),
        "--quiet",
    ];
    for k in &kills {
        extra.extend(["--kill", k.as_str()]);
    }
    let o = on_hosts("topologies/ring.toml", "3", &file, &out, &extra);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary_json(&out);
    let restarts = s["restarts"].as_array().unwrap();
    assert_eq!(restarts.len(), 3, "{restarts:?}");
    assert!(
        restarts.iter().all(|r| r["reason"] == "scheduled"),
        "{restarts:?}"
    );
    let reference = tmp.path().join("in-process");
    recall_in_process("3", &w, &kills, &reference);
    assert_eq!(final_sha(&out), final_sha(&reference));
    // No failover: each host ran its own agents' restarts.
    let logs = assert_clean(&mut hosts);
    for l in &logs {
        assert_eq!(l.matches("accepted").count(), 1, "{l}");
        assert_eq!(l.matches("ended").count(), 1, "{l}");
    }
}

/// The shared medium across hosts (issue 35): the supervisor is the ocean, its fates go down
/// to each agent's host. ALOHA with the event trigger (so who sent, and every position,
/// decides what arrives), learning and then recalling with agents killed on either host:
/// the in-process bits, the same medium figures and links.csv, nothing left.
#[test]
fn the_shared_medium_across_two_hosts_gives_the_in_process_bits_with_restarts() {
    let tmp = tempfile::tempdir().unwrap();
    let mut hosts = [
        Host::start("medium", "a", None),
        Host::start("medium", "b", None),
    ];
    let file = hosts_file(tmp.path(), &[(&hosts[0], Some(&[1, 2])), (&hosts[1], None)]);
    let scenario = root().join("scenarios/acoustic-shared.toml");
    let medium = [
        "--scenario",
        scenario.to_str().unwrap(),
        "--set",
        "channel.mac=aloha",
        "--set",
        "channel.event_threshold=0.002",
        "--set",
        "channel.max_silence_s=4",
    ];
    let same = |a: &Path, b: &Path| {
        assert_eq!(final_sha(a), final_sha(b));
        let (sa, sb) = (summary_json(a), summary_json(b));
        assert!(sa["medium"].is_object(), "{sa}");
        assert_eq!(sa["medium"], sb["medium"]);
        assert_eq!(sa["links"], sb["links"]);
        let links = |d: &Path| std::fs::read(d.join("links.csv")).unwrap();
        assert!(links(a) == links(b), "links.csv differs");
    };
    let reference = tmp.path().join("in-process");
    in_process_with("topologies/ring.toml", "20", &reference, &medium);
    let out = tmp.path().join("hosts");
    let o = on_hosts("topologies/ring.toml", "20", &file, &out, &medium);
    assert!(o.status.success(), "{}", stderr(&o));
    same(&out, &reference);
    let m = &summary_json(&out)["medium"];
    let totals = |key: &str| {
        m["modems"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a[key].as_u64().unwrap())
            .sum::<u64>()
    };
    assert!(totals("lost_collision") > 0, "ALOHA collides here: {m}");
    assert!(totals("received") > 0, "{m}");
    // Recall with the W-bar just learned, agents killed on both hosts.
    let weights = out.join("weights");
    let mut recall: Vec<&str> = medium.to_vec();
    recall.extend([
        "--mode",
        "recall",
        "--weights",
        weights.to_str().unwrap(),
        "--kill",
        "3@6",
        "--kill",
        "1@12.3",
    ]);
    let reference = tmp.path().join("recall-in-process");
    in_process_with("topologies/ring.toml", "20", &reference, &recall);
    let out = tmp.path().join("recall-hosts");
    let o = on_hosts("topologies/ring.toml", "20", &file, &out, &recall);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(summary_json(&out)["restarts"].as_array().unwrap().len(), 2);
    same(&out, &reference);
    // Host b lost as planned: its agents restart on host a, which gets their fates from then.
    let mut lost: Vec<&str> = recall[..recall.len() - 4].to_vec();
    lost.extend(["--kill-host", "b@9"]);
    let out = tmp.path().join("host-lost");
    let o = on_hosts("topologies/ring.toml", "20", &file, &out, &lost);
    assert!(o.status.success(), "{}", stderr(&o));
    let kills = restarts_as_kills(&summary_json(&out), 0.1);
    assert_eq!(kills, ["3@9", "4@9", "5@9"]);
    let mut as_kills: Vec<&str> = recall[..recall.len() - 4].to_vec();
    for k in &kills {
        as_kills.extend(["--kill", k.as_str()]);
    }
    let reference = tmp.path().join("host-lost-in-process");
    in_process_with("topologies/ring.toml", "20", &reference, &as_kills);
    same(&out, &reference);
    assert_clean(&mut hosts);
}
