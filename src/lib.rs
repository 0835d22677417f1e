//! shoal: a simulator for cooperative AUV formation learning control.
//!
//! The library implements the two-layer framework of Jandaghi, Zhou, Stegagno and Yuan,
//! *Adaptive Formation Learning Control for Cooperative AUVs under Complete Uncertainty*
//! (`../shared/paper/adaptive-formation-learning-auv.tex`), with the readings fixed in
//! `docs/model-decisions.md`.
//!
//! The folders are the rooms of the house, each importing only from those listed before it:
//!
//! * [`check`], [`exit`], [`features`]: validation that names key and value, the exit
//!   statuses, what this build has;
//! * [`world`]: the simulated world: frames, the communication graph ([`world::topology`]),
//!   the acoustic channel ([`world::channel`]), the water and sensors
//!   ([`world::environment`]), the keyed random draws ([`world::random`]);
//! * [`model`]: the paper's model: the plant (Fossen 3-DOF, Table 1), the leader, layer 1
//!   ([`model::observer`]), the RBF network, layer 2 ([`model::controller`]), RK4
//!   integration, one agent ([`model::agent::Agent::step`], the only code that advances an
//!   agent) and W̄ ([`model::weights`]);
//! * [`config`]: what a run is asked to be: the scenario file, fleets, fault options and
//!   the validated [`config::plan::Plan`];
//! * [`wire`]: what crosses a process or machine boundary;
//! * [`output`]: what a run produces: the recorder and its sinks (files, memory, the
//!   viewers' log), the metrics, figures and report;
//! * [`run`]: running: [`run::Run`], the one entry point, the run loop and its backends
//!   (in-process, multi-process over iceoryx2, multi-host over zenoh with the `hosts`
//!   feature);
//! * [`sweep`]: many runs over axes of keys and seeds.
//!
//! The library's math never reads the clock, and its only random numbers are the keyed
//! draws of [`world::random`]: the same scenario and seed give the same bits.

pub mod check;
pub mod config;
pub mod exit;
pub mod features;
pub mod model;
pub mod output;
pub mod run;
pub mod sweep;
pub mod wire;
pub mod world;

/// The Rust examples of README.md and of the manual, run as doctests (`cargo test --doc`; the
/// other blocks of those pages are run by `python/tests/test_docs.py`).
#[cfg(doctest)]
pub mod docs_examples {
    #[doc = include_str!("../README.md")]
    pub struct Readme;
    #[doc = include_str!("../docs/rust.md")]
    pub struct Rust;
}

/// A 3-vector of `f64` (η, ν, τ, …).
pub type Vec3 = nalgebra::Vector3<f64>;
/// A 6-vector of `f64` (χ = col(η, ν)).
pub type Vec6 = nalgebra::Vector6<f64>;
/// A 3×3 matrix of `f64`.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// A 6×6 matrix of `f64` (A₀ and its estimates Âᵢ).
pub type Mat6 = nalgebra::Matrix6<f64>;
