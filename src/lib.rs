//! shoal: a simulator for cooperative AUV formation learning control.
//!
//! The library implements the two-layer framework of Jandaghi, Zhou, Stegagno and Yuan,
//! *Adaptive Formation Learning Control for Cooperative AUVs under Complete Uncertainty*
//! (`../shared/paper/adaptive-formation-learning-auv.tex`), with the readings fixed in
//! `docs/model-decisions.md`:
//!
//! * [`plant`]: the Fossen 3-DOF vehicle model of eq. (auvdynamics), Table 1 and Δᵢ;
//! * [`leader`]: the virtual leader χ̇₀ = A₀χ₀ (eq. leaderdynamics);
//! * [`topology`]: the communication graph (static or switching), its adjacency matrix and
//!   Assumption 2;
//! * [`channel`]: the links along the graph's edges: delay, sending period, loss;
//! * [`environment`]: ocean current, measurement noise, thruster limits;
//! * [`random`]: the seeded, keyed draws (loss, noise);
//! * [`observer`]: layer 1, the cooperative estimator (eqs. DAO and adaptation law);
//! * [`rbf`]: the Gaussian RBF network on a lattice, evaluated separably;
//! * [`controller`]: layer 2, the DDL backstepping law with σ-modification and the
//!   constant-W̄ law of eq. (42);
//! * [`integration`]: classical RK4 substeps with neighbour values held;
//! * [`agent`]: one vehicle with its two layers, and [`agent::Agent::step`], the only code
//!   that advances an agent;
//! * [`weights`]: W̄ averaging (eq. 34) and the knowledge files;
//! * [`scenario`]: the typed scenario configuration;
//! * [`metrics`]: the evaluation of a run (tracking, observer and approximation errors);
//! * [`plan`]: a run validated before anything is written, and `resolved.toml`;
//! * [`lockstep`]: the lockstep's contract, the one run loop and the [`lockstep::Backend`]
//!   trait, with two backends: every agent in this process ([`lockstep::in_process`]) and
//!   one process per agent over iceoryx2 ([`lockstep::ipc`]);
//! * [`wire`]: the wire contract of the multi-process lockstep (payloads, service names, the
//!   agent's command line);
//! * [`recorder`]: the run's outputs, fed step by step by the run loop;
//! * [`faults`]: planned kills, restarts and how a restarted agent rejoins;
//! * [`error`] and [`exit`]: why a run stopped, and the exit statuses of the binaries;
//! * [`figures`] and [`report`]: the paper's figures and `report.md` from a run directory.
//!
//! The library's math never reads the clock, and its only random numbers are the keyed
//! draws of [`random`]: the same scenario and seed give the same bits.

// Validation and divergence checks are written `!(x > 0.0)` on purpose: the negation is
// what makes them reject NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod agent;
pub mod channel;
pub mod controller;
pub mod environment;
pub mod error;
pub mod exit;
pub mod faults;
pub mod figures;
pub mod fleet;
pub mod integration;
pub mod leader;
pub mod lockstep;
pub mod metrics;
pub mod observer;
pub mod plan;
pub mod plant;
pub mod random;
pub mod rbf;
pub mod recorder;
pub mod report;
pub mod scenario;
pub mod sweep;
pub mod topology;
pub mod viewer;
pub mod weights;
pub mod wire;

/// A 3-vector of `f64` (η, ν, τ, …).
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 6-vector of `f64` (χ = col(η, ν)).
pub type Vec6 = nalgebra::Vector6<f64>;
/// A 3×3 matrix of `f64`.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// A 6×6 matrix of `f64` (A₀ and its estimates Âᵢ).
pub type Mat6 = nalgebra::Matrix6<f64>;
