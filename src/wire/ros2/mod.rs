//! ROS 2's wire contract, without ROS (issue 26): the message types shoal speaks, written
//! once as their definitions, with the type hashes, schemas and DDS names derived from them
//! ([`types`]); their CDR encoding ([`cdr`], [`messages`]); and rmw_zenoh's layout of ROS 2
//! on zenoh: key expressions, liveliness tokens, QoS strings, attachments ([`rmw`]). The bag
//! (`output.ros2_bag`) and the live topics (`--ros2`) are [`crate::output::ros2`]; a vehicle
//! driven from ROS 2 (`--ros2-external`) is [`crate::run::external`].

pub mod cdr;
pub mod messages;
pub mod rmw;
pub mod types;
