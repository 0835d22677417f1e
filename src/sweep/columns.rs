//! The names of `sweep.csv`'s KPI columns, in the order of [`super::table::Kpi::all`]: what
//! the sweep file's checks ([`super::spec`]) and the table ([`super::table`]) both read, so
//! neither imports the other for it.

/// The numeric KPI columns of `sweep.csv`, with what they are.
pub const KPI_COLUMNS: [(&str, &str); 24] = [
    (
        "tracking_rms_m_mean",
        "mean over agents of the tracking RMS over the metrics window, m",
    ),
    ("tracking_rms_m_max", "worst agent's tracking RMS, m"),
    (
        "tracking_max_m_max",
        "largest tracking error of any agent over the metrics window, m",
    ),
    (
        "convergence_s_mean",
        "mean over agents of the convergence time (error under metrics.convergence_threshold_m for good), s; inf if one never converged",
    ),
    (
        "convergence_s_max",
        "the last agent's convergence time, s (inf: one never converged)",
    ),
    (
        "observer_error_final_mean",
        "mean over agents of the final max |chi_hat_i - chi_0|",
    ),
    (
        "observer_error_final_max",
        "worst agent's final observer error",
    ),
    (
        "approx_rel_rms_max",
        "worst relative RMS of the approximation W_bar^T S - F over agents and outputs",
    ),
    ("tau_peak_u_n", "largest commanded |tau_u| of any agent, N"),
    ("tau_peak_v_n", "largest commanded |tau_v|, N"),
    ("tau_peak_r_nm", "largest commanded |tau_r|, N m"),
    (
        "iae_m_s_mean",
        "mean over agents of the IAE, the integral of the tracking error over the run, m s",
    ),
    (
        "itae_m_s2_mean",
        "mean over agents of the ITAE, the integral of t times the tracking error, m s^2",
    ),
    (
        "effort_n2_s_mean",
        "mean over agents of the control effort, the integral of |tau|^2 over the run, N^2 s",
    ),
    (
        "settled_rms_m_max",
        "worst agent's tracking RMS from its convergence time to the end, m; inf if one never settled",
    ),
    (
        "solve_time_median_s_max",
        "worst agent's median QP solve time of the mpc law, s (wall clock; 0 for the other laws)",
    ),
    (
        "solve_time_max_s",
        "longest step-mean QP solve time of any agent, s (wall clock; 0 for the other laws)",
    ),
    (
        "messages_sent",
        "messages sent: transmissions on the shared medium, sends summed over the links on the per-link one",
    ),
    ("bits_sent", "their bits (header and payload)"),
    (
        "messages_received",
        "messages received from in-neighbours, summed over the receivers",
    ),
    (
        "messages_lost",
        "messages lost (shared medium: to SNR, collisions, the half-duplex modem; per-link: to the links' loss)",
    ),
    (
        "lost_collision",
        "of them, lost to collisions (shared medium; 0 otherwise)",
    ),
    (
        "lost_half_duplex",
        "of them, lost because the receiver was transmitting (shared medium; 0 otherwise)",
    ),
    (
        "medium_utilisation",
        "the shared medium's utilisation, sum of airtimes over the duration (0 on the per-link medium)",
    ),
];
