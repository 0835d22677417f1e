//! What this build was compiled with. The heavy parts a first run does not need are Cargo
//! features (the multi-host transport `hosts`, the live WebSocket view `live`); an option that
//! needs one a build lacks is refused with exit status 2 and the command that builds it
//! ([`missing`]), never silently ignored.

/// Whether this build has the multi-host backend (zenoh).
pub const HOSTS: bool = cfg!(feature = "hosts");
/// Whether this build has the live Foxglove WebSocket view.
pub const LIVE: bool = cfg!(feature = "live");
/// Whether this build has the live ROS 2 topics (zenoh in rmw_zenoh's layout).
pub const ROS2: bool = cfg!(feature = "ros2");

/// The features this build has, in the order of Cargo.toml.
pub const NAMES: &[&str] = &[
    #[cfg(feature = "hosts")]
    "hosts",
    #[cfg(feature = "quic")]
    "quic",
    #[cfg(feature = "live")]
    "live",
    #[cfg(feature = "ros2")]
    "ros2",
];

/// `features: hosts, quic` (or `features: none`), as `supervisor --version` prints it.
pub fn describe() -> String {
    let names = if NAMES.is_empty() {
        "none".to_string()
    } else {
        NAMES.join(", ")
    };
    format!("features: {names}")
}

/// The refusal of `option` by a build without `feature`, naming the command that builds it:
/// `--hosts needs the 'hosts' feature: cargo build --release --features hosts`.
pub fn missing(option: &str, feature: &str) -> String {
    format!(
        "{option} needs the '{feature}' feature, which this build does not have: cargo build --release --features {feature}"
    )
}
