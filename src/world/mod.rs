//! The simulated world the vehicles live in.
pub mod channel;
pub mod environment;
pub mod frames;
pub mod random;
pub mod topology;
