//! The columns every output shares: telemetry.csv's (and so `shoal.Telemetry`'s and the
//! in-memory telemetry's), links.csv's and weights_sample.csv's, in one place.

use crate::Vec3;

/// Columns of `telemetry.csv`, in order, with units.
pub const TELEMETRY_COLUMNS: [(&str, &str); 34] = [
    ("t_s", "simulated time t_k, s"),
    ("agent", "agent id i"),
    ("x_m", "x, earth frame, m"),
    ("y_m", "y, earth frame, m"),
    ("psi_rad", "heading psi, rad (not wrapped)"),
    ("u_m_s", "surge velocity u, m/s"),
    ("v_m_s", "sway velocity v, m/s"),
    ("r_rad_s", "yaw rate r, rad/s"),
    ("est_x_m", "observer estimate of the leader's x0, m"),
    ("est_y_m", "observer estimate of the leader's y0, m"),
    ("est_psi_rad", "observer estimate of the leader's psi0, rad"),
    ("ref_x_m", "tracked reference eta_hat_d = eta_hat + d: x, m"),
    ("ref_y_m", "tracked reference: y, m"),
    ("ref_psi_rad", "tracked reference: psi, rad"),
    ("leader_x_m", "true leader x0, m"),
    ("leader_y_m", "true leader y0, m"),
    ("leader_psi_rad", "true leader psi0, rad"),
    ("tau_u_n", "control surge force, N"),
    ("tau_v_n", "control sway force, N"),
    ("tau_r_nm", "control yaw moment, N m"),
    ("alpha_u_m_s", "virtual control alpha_1, m/s"),
    ("alpha_v_m_s", "virtual control alpha_2, m/s"),
    ("alpha_r_rad_s", "virtual control alpha_3, rad/s"),
    (
        "nn_1",
        "network output W^T S(Z), k = 1 (N); W_hat learning, W_bar recall",
    ),
    ("nn_2", "network output, k = 2 (N)"),
    ("nn_3", "network output, k = 3 (N m)"),
    (
        "f_1",
        "true unknown F_1 = (M alpha_dot + C nu + D nu + Delta)_1, N",
    ),
    ("f_2", "true F_2, N"),
    ("f_3", "true F_3, N m"),
    ("w_abs_sum_1", "sum of |W_hat_1|"),
    ("w_abs_sum_2", "sum of |W_hat_2|"),
    ("w_abs_sum_3", "sum of |W_hat_3|"),
    (
        "tracking_error_m",
        "planar distance to the true reference eta0 + d, m",
    ),
    (
        "age_s",
        "age of the stalest estimate held from an in-neighbour of the step's epoch, s (inf: one not heard yet; 0 on the ideal channel)",
    ),
];

/// Columns `telemetry.csv` adds after [`TELEMETRY_COLUMNS`] when the scenario has
/// measurement noise: the state the controller saw (the true one is in `x_m` … `r_rad_s`).
pub const NOISE_COLUMNS: [(&str, &str); 6] = [
    (
        "meas_x_m",
        "measured x (true + noise), as the controller saw it, m",
    ),
    ("meas_y_m", "measured y, m"),
    ("meas_psi_rad", "measured psi, rad"),
    ("meas_u_m_s", "measured u, m/s"),
    ("meas_v_m_s", "measured v, m/s"),
    ("meas_r_rad_s", "measured r, rad/s"),
];

/// Columns `telemetry.csv` adds (after any [`NOISE_COLUMNS`]) when a vehicle has thrust
/// limits: τ as the thrusters delivered it (`tau_*` is the controller's command).
pub const SATURATION_COLUMNS: [(&str, &str); 3] = [
    (
        "tau_applied_u_n",
        "surge force delivered (clamped to tau_limit), N",
    ),
    ("tau_applied_v_n", "sway force delivered, N"),
    ("tau_applied_r_nm", "yaw moment delivered, N m"),
];

/// The header of `links.csv` (module docs).
pub const LINKS_COLUMNS: [&str; 7] = ["t_s", "agent", "from", "age_s", "sent", "delivered", "lost"];

/// Where telemetry column `name` is in a [`crate::output::Row`]'s values (which start after
/// `agent`). Panics on a name that is not a telemetry column.
pub fn value_index(name: &str) -> usize {
    TELEMETRY_COLUMNS
        .iter()
        .position(|(c, _)| *c == name)
        .expect("a telemetry column")
        - 2
}

/// The columns of `telemetry.csv`: [`TELEMETRY_COLUMNS`], then the optional columns the run
/// has.
pub fn telemetry_columns(noise: bool, saturation: bool) -> impl Iterator<Item = &'static str> {
    TELEMETRY_COLUMNS
        .iter()
        .chain(if noise { &NOISE_COLUMNS[..] } else { &[] })
        .chain(if saturation {
            &SATURATION_COLUMNS[..]
        } else {
            &[]
        })
        .map(|(c, _)| *c)
}

/// The header of `telemetry.csv` ([`telemetry_columns`]).
pub fn telemetry_header(noise: bool, saturation: bool) -> Vec<String> {
    telemetry_columns(noise, saturation)
        .map(str::to_string)
        .collect()
}

/// The header of `weights_sample.csv`: `t_s`, `agent`, then `w<k>_n<neuron>` for the
/// sampled neurons of output k = 1..3 (the same neurons for every agent).
pub fn weights_sample_header(lattice: &crate::model::rbf::Lattice) -> Vec<String> {
    let neurons = lattice.neurons_around(&Vec3::zeros());
    let mut h = vec!["t_s".to_string(), "agent".to_string()];
    for k in 1..=3 {
        h.extend(neurons.iter().map(|n| format!("w{k}_n{n}")));
    }
    h
}
