//! The example's law builds, runs through the library's entry point and tracks; a law of
//! one's own is refused where it cannot run.

use std::sync::Arc;

use shoal::config::request::Request;
use shoal::model::controller::Mode;
use shoal_example_custom_law::{IntegralBackstepping, run};

fn law() -> Arc<IntegralBackstepping> {
    Arc::new(IntegralBackstepping {
        k: [1440.0, 1200.0, 1200.0],
        lambda: 800.0,
        mu: 1000.0,
        speed: 150.0,
    })
}

#[test]
fn the_example_law_tracks_the_paper_reference() {
    let dir = tempfile::tempdir().unwrap();
    let s = run(law(), 30.0, dir.path()).unwrap();
    for a in &s.agents {
        assert!(
            a.tracking_rms_m < 1.5,
            "agent {}: {} m",
            a.id,
            a.tracking_rms_m
        );
    }
    let resolved = std::fs::read_to_string(dir.path().join("resolved.toml")).unwrap();
    assert!(
        resolved.contains("law = \"integral-backstepping\""),
        "{resolved}"
    );
    assert!(!dir.path().join("weights").exists(), "it learns nothing");
    // A different law, different bits.
    let mut ddl = Request::new("ring:5");
    ddl.duration_s = Some(30.0);
    let out = dir.path().join("ddl");
    let d = shoal::run::Run::new(
        ddl.plan().unwrap(),
        shoal::run::Backend::InProcess,
        shoal::output::Outputs::summary_only(&out),
    )
    .unwrap()
    .execute(&mut |_| {})
    .unwrap();
    assert_ne!(d.summary.final_state_sha256, s.final_state_sha256);
}

#[test]
fn a_law_of_ones_own_has_no_recall() {
    let mut r = Request::new("ring:5");
    r.mode = Mode::Recall;
    r.weights = Some("/nonexistent".into());
    // The weights are checked first; with none, the plan itself refuses.
    assert!(r.plan().is_err());
    let mut r = Request::new("ring:5");
    r.duration_s = Some(1.0);
    let mut plan = r.plan().unwrap();
    plan.mode = Mode::Recall;
    let e = plan.with_law(law()).unwrap_err().to_string();
    assert!(e.contains("learns nothing to recall"), "{e}");
}
