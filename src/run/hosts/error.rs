//! Why the multi-host machinery failed ([`HostsError`]): a leaf of the backends' errors
//! ([`crate::run::error::BackendError::Hosts`]), naming the file, option, host or message.

use crate::wire::net::DecodeError;
use crate::wire::sealed::KeyError;
use crate::world::topology::partition::PartitionError;

/// Errors of the multi-host machinery.
#[derive(Debug, thiserror::Error)]
pub enum HostsError {
    /// hosts.toml cannot be read.
    #[error("{file}: {message}")]
    File {
        /// The file.
        file: String,
        /// What is wrong.
        message: String,
    },
    /// hosts.toml's agent lists do not make a partition.
    #[error("{file}: {source}")]
    Partition {
        /// The file.
        file: String,
        /// What is wrong.
        source: PartitionError,
    },
    /// A command-line option's value is unusable.
    #[error("{option} {value}: {message}")]
    Option {
        /// The option (`--listen`).
        option: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        message: String,
    },
    /// The key file is unusable.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// A zenoh call failed.
    #[error("zenoh: {what}: {detail}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// zenoh's error.
        detail: String,
    },
    /// No daemon answered for a host.
    #[error(
        "host {host}: no shoal-host daemon answered at {endpoint} within {secs:.0} s (is `shoal-host --listen {endpoint}` running there?){found}{hint}"
    )]
    NotFound {
        /// The host.
        host: String,
        /// Its endpoint.
        endpoint: String,
        /// How long the supervisor looked.
        secs: f64,
        /// The daemons that did answer.
        found: String,
        /// What else to check (a QUIC endpoint's certificates).
        hint: String,
    },
    /// A daemon refused the plan.
    #[error("host {host} refused the run: {why}")]
    Refused {
        /// The host.
        host: String,
        /// Its reason.
        why: String,
    },
    /// A daemon failed during the run.
    #[error("host {host}: {why}")]
    Failed {
        /// The host.
        host: String,
        /// What happened.
        why: String,
    },
    /// A daemon went away during the run, and no other host is left to take its agents.
    #[error(
        "host {host} was lost (its daemon ended, or fell silent for its --lease-s), and no host is left to take its agents"
    )]
    Lost {
        /// The host.
        host: String,
    },
    /// A message that this build cannot read.
    #[error("a message from {from}: {source}")]
    Decode {
        /// Who sent it.
        from: String,
        /// What is wrong.
        source: DecodeError,
    },
    /// The daemon's own setup for a run failed.
    #[error("{0}")]
    Setup(String),
}

impl HostsError {
    /// Whether the error is the user's input (exit status 2).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            HostsError::File { .. }
                | HostsError::Option { .. }
                | HostsError::Partition { .. }
                | HostsError::Key(_)
        )
    }
}

/// A [`HostsError::Zenoh`] maker for `map_err`.
pub(crate) fn zerr<E: std::fmt::Display>(what: &'static str) -> impl FnOnce(E) -> HostsError {
    move |e| HostsError::Zenoh {
        what: what.to_string(),
        detail: e.to_string(),
    }
}
