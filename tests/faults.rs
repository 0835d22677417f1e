//! Restarts in-process: what the rejoin observer does to the restarted agent and to the
//! agents downstream of it (W̄ of a 2 s learning run, so the recall run has settled only
//! roughly by the kill at 20 s).

use shoal::config::faults::{Faults, RejoinObserver};
use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal_test_support::{plan_on, run_in_process};

#[test]
fn rejoining_from_the_neighbours_disturbs_the_formation_far_less_than_from_zero() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Scenario::paper();
    s.duration_s = 2.0;
    run_in_process(
        &plan_on(s.clone(), "ring", Mode::Learn, None),
        &dir.path().join("learn"),
    )
    .unwrap();
    let w = dir.path().join("learn/weights");
    s.duration_s = 25.0;
    let run = |how: RejoinObserver| {
        let p = plan_on(s.clone(), "ring", Mode::Recall, Some(&w))
            .with_faults(Faults {
                kills: vec!["3@20".parse().unwrap()],
                rejoin_observer: how,
                ..Faults::default()
            })
            .unwrap();
        run_in_process(&p, &dir.path().join(how.as_str())).unwrap()
    };
    let (nb, zero) = (run(RejoinObserver::Neighbours), run(RejoinObserver::Zero));
    let peak = |s: &shoal::output::metrics::Summary, agent: usize| {
        s.restarts[0].effects[agent - 1].peak_error_m
    };
    // The restarted agent 3 and agent 4, which hears it.
    for agent in [3, 4] {
        assert!(
            peak(&nb, agent) < 0.5 * peak(&zero, agent),
            "agent {agent}: neighbours {} vs zero {}",
            peak(&nb, agent),
            peak(&zero, agent)
        );
    }
    assert_eq!(nb.agents[2].peak_error_after_rejoin_m, Some(peak(&nb, 3)));
    assert_eq!(nb.restarts[0].step, 1000);
    // From zero, the observer of agent 3 has to converge again: agent 4, which hears it,
    // inherits its error.
    assert!(peak(&zero, 4) > 10.0, "{}", peak(&zero, 4));
}
