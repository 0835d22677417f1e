//! Configuration.
pub mod faults;
pub mod fleet;
pub mod plan;
pub mod scenario;
