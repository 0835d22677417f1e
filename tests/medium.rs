//! The shared medium and the modems in whole runs (issue 35, decision B29): what the medium
//! decided against what the agents held, TDMA without collisions, ALOHA's collisions at the
//! shipped scenario's load, the encodings' cost in layer 1, event-triggered sending and its
//! maximum silence. The per-message physics, the MAC's arithmetic and the encodings' bounds
//! are the unit tests of `src/world/{acoustics,modem,medium}.rs`; bad keys are refused in
//! `supervisor/tests/cli.rs`.

use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::output::metrics::Summary;
use shoal::world::modem::{Encoding, Mac, Medium};
use shoal_test_support::{plan_on, root, run_in_process};

/// The acoustic scenario (5 kbit/s, a message every 2 s, current, noise, saturation) on one
/// shared medium, `seconds` long: its per-link loss keys removed (the medium has its own).
fn shared(seconds: f64) -> Scenario {
    let mut s = Scenario::load(&root().join("scenarios/acoustic.toml")).unwrap();
    s.duration_s = seconds;
    let c = &mut s.channel;
    c.link.loss = None;
    c.link.loss_range_m = None;
    c.link.loss_range_width_m = None;
    c.modem.medium = Some(Medium::Shared);
    s
}

fn run(s: Scenario) -> Summary {
    let p = plan_on(s, "ring", Mode::Learn, None);
    let dir = tempfile::tempdir().unwrap();
    run_in_process(&p, dir.path()).unwrap()
}

/// TDMA with q16 messages (736 bits, 0.147 s) and a 0.1 s guard: six slots of 0.247 s fit
/// the 2 s period.
fn tdma_q16(seconds: f64) -> Scenario {
    let mut s = shared(seconds);
    s.channel.modem.encoding = Some(Encoding::Q16);
    s.channel.modem.guard_s = Some(0.1);
    s
}

#[test]
fn tdma_with_its_guard_delivers_every_message_and_the_agents_hold_what_the_medium_decided() {
    let sum = run(tdma_q16(120.0));
    let m = sum
        .medium
        .as_ref()
        .expect("a shared-medium run has its summary");
    assert_eq!((m.mac, m.encoding), (Mac::Tdma, Encoding::Q16));
    let t = m.totals();
    // Six nodes, one slot each per 2 s frame: 60 frames.
    assert_eq!(t.sent, 6 * 60, "{}", m.line());
    assert_eq!(t.bits_sent, 6 * 60 * 736);
    assert_eq!(
        (t.lost_collision, t.lost_half_duplex, t.lost_snr),
        (0, 0, 0)
    );
    // Every transmission reaches every in-neighbour on the ring's edges (the leader's two,
    // and every agent's out-edges), and the agents' links hold exactly that.
    let delivered: u64 = sum.links.iter().map(|l| l.delivered).sum();
    assert_eq!(t.received, delivered);
    assert_eq!(delivered, 60 * sum.links.len() as u64);
    assert!(sum.links.iter().all(|l| l.lost == 0 && l.sent == 60));
    // Utilisation: six airtimes per period.
    let airtime = 736.0 / 5000.0;
    assert!(
        (m.utilisation - 6.0 * airtime / 2.0).abs() < 1e-9,
        "{}",
        m.utilisation
    );
    // What a message costs on the medium, it costs in age: nobody holds anything younger
    // than its airtime, and, with one message per frame, nothing older than a frame and a
    // half.
    for a in &sum.agents {
        let max = a.stalest_age_max_s.expect("heard");
        assert!(max > 2.0 && max < 3.5, "agent {}: {max}", a.id);
    }
    // Layer 1 converges through 16-bit estimates every 2 s (after 120 s within 0.5 of the
    // leader's state; the 300 s run ends within 0.01).
    for a in &sum.agents {
        assert!(
            a.observer_error_final < 0.5,
            "agent {}: {}",
            a.id,
            a.observer_error_final
        );
    }
}

#[test]
fn aloha_at_the_shipped_load_collides_and_fewer_bits_collide_less() {
    // The acoustic scenario's own messages: 2688 bits at 5 kbit/s every 2 s from six nodes,
    // an offered load of 1.6: pure ALOHA delivers little of it.
    let mut f64_run = shared(120.0);
    f64_run.channel.modem.mac = Some(Mac::Aloha);
    let full = run(f64_run.clone());
    let m = full.medium.as_ref().unwrap();
    assert!(m.utilisation > 1.5, "{}", m.line());
    let t = m.totals();
    // Each modem transmits 27 % of the time, so its own transmissions cost it most (the
    // half-duplex), and what it hears collides: few messages get through.
    let overlapped = |t: &shoal::world::medium::ModemStats| t.lost_collision + t.lost_half_duplex;
    assert!(overlapped(&t) > 10 * t.received, "{}", m.line());
    assert!(
        t.lost_half_duplex > 0 && t.lost_collision > 0,
        "{}",
        m.line()
    );
    // q16: a quarter of the bits, a quarter of the load (0.44): less overlap, many times
    // the messages through.
    f64_run.channel.modem.encoding = Some(Encoding::Q16);
    let q = run(f64_run);
    let mq = q.medium.as_ref().unwrap();
    let tq = mq.totals();
    assert!(
        overlapped(&tq) < overlapped(&t),
        "{} vs {}",
        mq.line(),
        m.line()
    );
    assert!(
        tq.received > 5 * t.received,
        "{} vs {}",
        mq.line(),
        m.line()
    );
}

#[test]
fn the_seed_draws_the_aloha_offsets_and_the_same_seed_gives_the_same_bits() {
    let mut s = shared(30.0);
    s.channel.modem.mac = Some(Mac::Aloha);
    s.channel.modem.encoding = Some(Encoding::Q16);
    let a = run(s.clone());
    let b = run(s.clone());
    assert_eq!(a.final_state_sha256, b.final_state_sha256);
    assert_eq!(a.medium, b.medium);
    s.seed += 1;
    let c = run(s);
    assert_ne!(a.final_state_sha256, c.final_state_sha256);
}

#[test]
fn event_triggered_sending_sends_less_and_keeps_its_maximum_silence() {
    // Period 2 s, at most 6 s of silence, a threshold no estimate moves by in that time.
    let base = tdma_q16(120.0);
    let every = run(base.clone());
    let mut s = base;
    s.channel.modem.event_threshold = Some(1e9);
    s.channel.modem.max_silence_s = Some(6.0);
    let quiet = run(s);
    let (te, tq) = (
        every.medium.as_ref().unwrap().totals(),
        quiet.medium.as_ref().unwrap().totals(),
    );
    // A chance every 2 s, a message every third chance (the first at once): 20 of 60 frames.
    assert_eq!(tq.sent, 6 * 20, "{} vs {}", tq.sent, te.sent);
    // The receivers hold what they have: at most the silence, a frame's offset and the
    // airtime old.
    for a in &quiet.agents {
        let max = a.stalest_age_max_s.unwrap();
        assert!(max <= 6.0 + 2.0 + 0.3, "agent {}: {max}", a.id);
        assert!(max > 6.0, "agent {}: {max}", a.id);
    }
    // A threshold of zero sends whenever anything moved: every chance but those where an
    // agent that has heard nobody yet still holds its zero start.
    let mut s = tdma_q16(120.0);
    s.channel.modem.event_threshold = Some(0.0);
    let zero = run(s).medium.unwrap();
    let z = zero.totals().sent;
    assert!(z < te.sent && z + 6 * 5 > te.sent, "{z} of {}", te.sent);
    assert_eq!(
        zero.modems[0].stats.sent, 60,
        "the leader's beacon moves at every chance"
    );
}

#[test]
fn on_the_per_link_medium_the_encodings_enter_layer_1_and_the_trigger_counts_per_link() {
    // The paper's ring on the ideal channel, 20 s: f32 is within rounding of f64, q16 within
    // its quantization.
    let mut s = Scenario::paper();
    s.duration_s = 20.0;
    let exact = run(s.clone());
    let mut errs = Vec::new();
    for enc in [Encoding::F32, Encoding::Q16] {
        let mut e = s.clone();
        e.channel.modem.encoding = Some(enc);
        let r = run(e);
        assert_ne!(r.final_state_sha256, exact.final_state_sha256, "{enc:?}");
        let worst = r
            .agents
            .iter()
            .map(|a| a.observer_error_final)
            .fold(0.0, f64::max);
        errs.push(worst);
    }
    assert!(errs[0] < errs[1], "f32 {} q16 {}", errs[0], errs[1]);
    assert!(errs[1] < 0.5, "q16: {}", errs[1]);
    // The trigger on the links: with a silence of 1 s every link sends one message a second
    // (the first at once).
    let mut t = s.clone();
    t.channel.modem.event_threshold = Some(1e9);
    t.channel.modem.max_silence_s = Some(1.0);
    let r = run(t);
    assert!(r.links.iter().all(|l| l.sent == 20), "{:?}", r.links);
}
