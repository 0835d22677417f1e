//! The in-memory sink against the files of the same run: every telemetry.csv value of every
//! row, to the last bit of its printed decimal, and W̄ as the `.wbar` files hold it; the
//! observer's full χ̂ and ‖Â − A₀‖ beside them.

use shoal::config::scenario::Scenario;
use shoal::model::controller::Mode;
use shoal::model::weights::Knowledge;
use shoal::output::Outputs;
use shoal::run::{Backend, Run};
use shoal_test_support::{plan_on, root};

#[test]
fn the_columns_in_memory_are_telemetry_csv_and_wbar_the_files() {
    // The acoustic scenario: a lossy, delayed channel (ages), measurement noise and thrust
    // limits (the optional columns).
    let mut s = Scenario::load(&root().join("scenarios/acoustic.toml")).unwrap();
    s.duration_s = 20.0;
    let spec = s.lattice;
    let p = plan_on(s, "ring", Mode::Learn, None);
    let dir = tempfile::tempdir().unwrap();
    let mut outputs = Outputs::files(dir.path());
    outputs.memory = true;
    let o = Run::new(p, Backend::InProcess, outputs)
        .unwrap()
        .execute(&mut |_| {})
        .unwrap();
    let m = o.memory.expect("the memory sink");
    let t = &m.telemetry;

    let csv = std::fs::read_to_string(dir.path().join("telemetry.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert!(header.contains(&"meas_x_m") && header.contains(&"tau_applied_r_nm"));
    let mut rows = 0;
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let t_s: f64 = f[0].parse().unwrap();
        let agent: usize = f[1].parse().unwrap();
        let k = rows / t.agents;
        assert_eq!(agent, rows % t.agents + 1, "rows in agent order");
        assert_eq!(t.t_s[k].to_bits(), t_s.to_bits(), "t at row {k}");
        for (c, name) in header.iter().enumerate().skip(2) {
            let col = t.column(name).unwrap_or_else(|| panic!("{name} in memory"));
            let printed: f64 = f[c].parse().unwrap();
            let held = t.get(k, agent - 1, col);
            assert!(
                held.to_bits() == printed.to_bits(),
                "row {k}, agent {agent}, {name}: memory {held:e}, telemetry.csv {}",
                f[c]
            );
        }
        rows += 1;
    }
    assert_eq!(rows, t.rows() * t.agents, "every row of telemetry.csv");
    assert!(t.rows() >= 10, "{} rows", t.rows());

    // χ̂ is six adjacent columns, the first three telemetry.csv's.
    let (chi, w) = t.group("chi_hat").unwrap();
    assert_eq!((t.columns[chi].as_str(), w), ("est_x_m", 6));
    assert_eq!(t.columns[chi + 3], "est_u_m_s");
    assert!(t.get(t.rows() - 1, 0, chi + 3).is_finite());

    // W̄ in memory is the files'.
    assert_eq!(m.neurons, (spec.points_per_axis as usize).pow(3));
    for i in 1..=t.agents as u32 {
        let k = Knowledge::load(&dir.path().join("weights"), i, &spec).unwrap();
        let at = (i as usize - 1) * 3 * m.neurons;
        let held = &m.wbar[at..at + 3 * m.neurons];
        assert!(
            held.iter()
                .zip(&k.weights)
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "agent {i}: W-bar in memory differs from agent-{i}.wbar"
        );
    }
    assert_eq!(o.summary.final_state_sha256.len(), 64);
}

/// ‖Âᵢ − A₀‖_F in memory: Â starts at zero and converges to A₀ on the paper's ring.
#[test]
fn the_estimate_of_a0_converges_in_memory() {
    let mut s = Scenario::paper();
    s.duration_s = 10.0;
    let p = plan_on(s, "ring", Mode::Learn, None);
    let o = Run::new(p, Backend::InProcess, Outputs::memory())
        .unwrap()
        .execute(&mut |_| {})
        .unwrap();
    let t = o.memory.unwrap().telemetry;
    let (e, _) = t.group("a_hat_error").unwrap();
    let a0 = 6f64.sqrt(); // the paper's A₀ has six entries ±1
    let last = t.rows() - 1;
    for a in 0..t.agents {
        assert!((t.get(0, a, e) - a0).abs() < 1e-12, "Â(0) = 0");
        assert!(
            t.get(last, a, e) < 1e-2 * a0,
            "agent {}: {}",
            a + 1,
            t.get(last, a, e)
        );
    }
}
