//! The paper's model, one vehicle at a time (docs/model-decisions.md fixes its readings): the
//! plant (Fossen 3-DOF, Table 1, Δᵢ: the "unknown" dynamics; [`plant`]), the virtual leader
//! ([`leader`]), layer 1, the cooperative estimator ([`observer`]), the RBF network
//! ([`rbf`]), layer 2, the DDL controller and the constant-W̄ law of eq. (42)
//! ([`controller`]), RK4 integration of one communication step ([`integration`]), one agent
//! with both layers ([`agent`]: [`agent::Agent::step`] is the only code that advances an
//! agent) and W̄, its window mean and files ([`weights`]).
//!
//! Each module owns the scenario table that configures it (`[leader]`, `[observer]`,
//! `[controller]`, `[lattice]`, `[[vehicles]]`) with its defaults and its check; the scenario
//! file itself is [`crate::config::scenario`].

pub mod agent;
pub mod controller;
pub mod expm;
pub mod integration;
pub mod kernels;
pub mod leader;
pub mod observer;
pub mod plant;
pub mod rbf;
pub mod weights;
