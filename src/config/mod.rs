//! What a run is asked to be, above the model and the world it configures: the scenario file
//! ([`scenario`]: the model's and world's tables with time, learning, metrics and output,
//! every problem named by key and value), generated fleets ([`fleet`]), spread starts ([`start`]), fault options
//! ([`faults`]), and the [`plan::Plan`]: scenario, topology, faults and W̄ validated against
//! each other before anything is written ([`plan::PlanError`] otherwise), with
//! `resolved.toml`, what every process of a run reads.

pub mod faults;
pub mod fleet;
pub mod keys;
pub mod plan;
pub mod randomize;
pub mod request;
pub mod scenario;
pub mod start;
