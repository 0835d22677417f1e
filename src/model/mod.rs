//! The paper's model.
pub mod agent;
pub mod controller;
pub mod integration;
pub mod leader;
pub mod observer;
pub mod plant;
pub mod rbf;
pub mod weights;
