//! The comparison's KPIs in summary.json (issue 34) are the integrals a reader computes from
//! telemetry.csv: IAE, ITAE and the control effort by the rectangle rule on its rows (one per
//! step at the default interval), the settled RMS over the rows from `convergence_s` on. (The
//! observer's RMS is not checked here: telemetry.csv holds three of χ̂'s six components.)

use shoal::config::scenario::Scenario;
use shoal::model::controller::Kind;
use shoal_test_support::{learn_plan, run_in_process};

/// (t_s, agent, tracking_error_m, τ) of every row.
fn rows(out: &std::path::Path) -> Vec<(f64, usize, f64, [f64; 3])> {
    let text = std::fs::read_to_string(out.join("telemetry.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|c| *c == n).unwrap();
    let (t, a, e) = (col("t_s"), col("agent"), col("tracking_error_m"));
    let tau = [col("tau_u_n"), col("tau_v_n"), col("tau_r_nm")];
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| f[i].parse::<f64>().unwrap();
            (num(t), f[a].parse().unwrap(), num(e), tau.map(num))
        })
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs())
}

#[test]
fn the_kpis_are_the_integrals_of_the_telemetry() {
    let dir = tempfile::tempdir().unwrap();
    for kind in [Kind::Ddl, Kind::Pid] {
        let mut s = Scenario::paper();
        s.duration_s = 20.0;
        s.controller.kind = kind;
        let h = s.dt_s;
        let out = dir.path().join(kind.as_str());
        let summary = run_in_process(&learn_plan(s, "ring"), &out).unwrap();
        let rows = rows(&out);
        // The error series: every 5th boundary (1000 steps, 200 points) and t_K, each the
        // mean over the agents of their rows' error at that time.
        let series = &summary.tracking_error_series;
        assert_eq!(series.t_s.len(), 201);
        assert!(close(series.t_s[200], 20.0) || series.t_s[200] == 20.0);
        for (i, (t, m)) in series.t_s.iter().zip(&series.mean_m).enumerate().take(200) {
            assert!(close(*t, i as f64 * 5.0 * h) || *t == i as f64 * 5.0 * h);
            let at: Vec<f64> = rows.iter().filter(|r| r.0 == *t).map(|r| r.2).collect();
            assert_eq!(at.len(), summary.agents.len(), "rows at t = {t}");
            let mean = at.iter().sum::<f64>() / at.len() as f64;
            assert!(close(*m, mean), "{kind}: series at {t}: {m} vs {mean}");
        }
        for a in &summary.agents {
            let mine: Vec<_> = rows.iter().filter(|r| r.1 == a.id as usize).collect();
            assert_eq!(mine.len(), 1000, "a row per step");
            let (mut iae, mut itae, mut effort) = (0.0, 0.0, 0.0);
            for (k, r) in mine.iter().enumerate() {
                let t = k as f64 * h;
                assert!(close(t, r.0) || t == r.0, "row {k} is t_k");
                iae += r.2 * h;
                itae += t * r.2 * h;
                effort += r.3.iter().map(|x| x * x).sum::<f64>() * h;
            }
            let what = format!("{kind}, agent {}", a.id);
            assert!(close(a.iae_m_s, iae), "{what}: IAE {} vs {iae}", a.iae_m_s);
            assert!(
                close(a.itae_m_s2, itae),
                "{what}: ITAE {} vs {itae}",
                a.itae_m_s2
            );
            assert!(
                close(a.effort_n2_s, effort),
                "{what}: effort {} vs {effort}",
                a.effort_n2_s
            );
            assert!(a.iae_m_s > 0.0 && a.effort_n2_s > 0.0, "{what}");
            match (a.convergence_s, a.settled_rms_m) {
                (Some(c), Some(rms)) => {
                    let after: Vec<f64> = mine
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| *k as f64 * h >= c - h / 2.0)
                        .map(|(_, r)| r.2)
                        .collect();
                    let want =
                        (after.iter().map(|e| e * e).sum::<f64>() / after.len() as f64).sqrt();
                    assert!(close(rms, want), "{what}: settled {rms} vs {want}");
                    assert!(rms < summary.convergence_threshold_m, "{what}");
                }
                (None, None) => {}
                other => panic!("{what}: convergence and settling disagree: {other:?}"),
            }
        }
    }
    // The laws differ where a comparison looks: the DDL law tracks with less error.
    let iae = |k: &str| -> f64 {
        let t = std::fs::read_to_string(dir.path().join(k).join("summary.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&t).unwrap();
        v["agents"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["iae_m_s"].as_f64().unwrap())
            .sum()
    };
    assert_ne!(iae("ddl"), iae("pid"));
}
