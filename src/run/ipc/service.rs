//! The iceoryx2 side of a run on one machine: the two service types ([`Svc`] for the run's
//! services, [`WakeService`] for the agents' wake events), how a run's processes find each
//! other and stay apart from other runs ([`IpcOptions`]: run id, prefix, root), sweeping
//! what dead processes left, and the makers of [`BackendError::Iceoryx`].

use core::fmt::Debug;
use std::path::{Path, PathBuf};

use iceoryx2::prelude::*;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;

use crate::run::error::BackendError;
use crate::wire::ServiceNames;

/// The iceoryx2 service type of every service of a run.
pub type Svc = ipc::Service;

/// The service type of the agents' `wake` events: iceoryx2's `ipc::Service` with its event
/// on a process-shared semaphore (a futex) instead of a Unix datagram socket. A notification
/// then costs no system call while the listener is running, and a wakeup about half of the
/// socket's (BENCHMARKS.md, "Event mechanisms"). Its listener cannot wait with a timeout
/// (iceoryx2's semaphore timed wait polls), only block: so only agents wait on it, which
/// end with their supervisor (`PR_SET_PDEATHSIG`). Its services live under their own
/// prefix ([`IpcOptions::wake_config`]), apart from the run's other services.
#[derive(Debug, Clone)]
pub struct WakeService {}

impl iceoryx2::service::Service for WakeService {
    type StaticStorage = iceoryx2_cal::static_storage::recommended::Ipc;
    type ConfigSerializer = iceoryx2_cal::serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = iceoryx2_cal::bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = iceoryx2_cal::hash::recommended::Recommended;
    type SharedMemory = iceoryx2_cal::shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory =
        iceoryx2_cal::resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = iceoryx2_cal::zero_copy_connection::recommended::Ipc;
    type Event = iceoryx2_cal::event::SemaphoreShmCountingBitSet;
    type Monitoring = iceoryx2_cal::monitoring::recommended::Ipc;
    type Reactor = iceoryx2_cal::reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        iceoryx2_cal::arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<K: Send + Sync + Debug + ZeroCopySend + 'static> =
        iceoryx2_cal::dynamic_storage::recommended::Ipc<K>;
    type BlackboardPayload = iceoryx2_cal::shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<WakeService> for WakeService {}

/// An `BackendError::Iceoryx` maker for `map_err` (allocates nothing unless it fails: these
/// calls are on every step).
pub(crate) fn iox<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> BackendError {
    move |e| BackendError::Iceoryx {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

/// [`iox`] with a context formatted only if it fails.
pub(crate) fn iox_at<E: std::fmt::Debug>(
    what: impl FnOnce() -> String,
) -> impl FnOnce(E) -> BackendError {
    move |e| BackendError::Iceoryx {
        what: what(),
        detail: format!("{e:?}"),
    }
}

/// How a run's processes find each other.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcOptions {
    /// Names the run's services (`shoal/<run-id>/…`).
    pub run_id: String,
    /// iceoryx2 shared-memory prefix (default: iceoryx2's).
    pub prefix: Option<String>,
    /// iceoryx2 root path (default: iceoryx2's).
    pub root: Option<PathBuf>,
}

/// The longest iceoryx2 root path (with its trailing `/`) and prefix together that a run's
/// event services leave room for: their listeners are Unix datagram sockets named under
/// the root after the prefix, and a socket's path holds at most 107 bytes (measured with
/// `supervisor --iox-root … --iox-prefix …`: 72 works, 73 fails with iceoryx2's bare
/// `ResourceCreationFailed`).
pub const MAX_ROOT_AND_PREFIX: usize = 72;

impl IpcOptions {
    /// Whether the root and the prefix leave room for the run's event sockets
    /// ([`MAX_ROOT_AND_PREFIX`]); `Err` names both, their lengths and the limit.
    pub fn check(&self) -> Result<(), String> {
        let cfg = Config::default();
        let root = match &self.root {
            Some(r) => {
                let mut s = r.display().to_string();
                if !s.ends_with('/') {
                    s.push('/');
                }
                s
            }
            None => cfg.global.root_path().to_string(),
        };
        let prefix = match &self.prefix {
            Some(p) => p.clone(),
            None => cfg.global.prefix.to_string(),
        };
        if root.len() + prefix.len() > MAX_ROOT_AND_PREFIX {
            return Err(format!(
                "iceoryx2 root {root:?} ({} bytes) and prefix {prefix:?} ({} bytes) are too long together: their event sockets' paths allow {MAX_ROOT_AND_PREFIX} bytes for both (give a shorter --iox-root or --iox-prefix)",
                root.len(),
                prefix.len()
            ));
        }
        Ok(())
    }

    /// The iceoryx2 configuration: iceoryx2's defaults, with the prefix and root if given
    /// (never reads a config file), and without iceoryx2's automatic sweeps for dead nodes.
    /// By default every node creation, node drop and service open lists every node of the
    /// prefix and inspects each: O(N) per call, O(N²) for a run's start (12 s of the start
    /// of a 100-agent run, BENCHMARKS.md, "Many agents"). shoal sweeps where processes die
    /// instead: the supervisor before it starts a run and once it has started a dead agent's
    /// replacement ([`children`]), and an agent whose ports do not open at once.
    pub fn config(&self) -> Result<Config, BackendError> {
        let mut cfg = Config::default();
        cfg.global.node.cleanup_dead_nodes_on_creation = false;
        cfg.global.node.cleanup_dead_nodes_on_destruction = false;
        cfg.global.service.cleanup_dead_nodes_on_open = false;
        if let Some(p) = &self.prefix {
            cfg.global.prefix =
                FileName::new(p.as_bytes()).map_err(iox_at(|| format!("prefix {p:?}")))?;
        }
        if let Some(r) = &self.root {
            let mut s = r.display().to_string();
            if !s.ends_with('/') {
                s.push('/');
            }
            cfg.global.set_root_path(
                &iceoryx2::prelude::Path::new(s.as_bytes())
                    .map_err(iox_at(|| format!("root {s:?}")))?,
            );
        }
        Ok(cfg)
    }

    /// The configuration of the agents' wake events ([`WakeService`]): the same root,
    /// and the prefix with a `w` appended, so the two service types never see each other's
    /// nodes.
    pub fn wake_config(&self) -> Result<Config, BackendError> {
        let mut cfg = self.config()?;
        let p = format!("{}w", cfg.global.prefix);
        cfg.global.prefix =
            FileName::new(p.as_bytes()).map_err(iox_at(|| format!("prefix {p:?}")))?;
        Ok(cfg)
    }

    /// The run's service names.
    pub fn names(&self) -> ServiceNames<'_> {
        ServiceNames {
            run_id: &self.run_id,
        }
    }

    /// `shoal/<run-id>/node/<j>/estimate`.
    pub fn estimate_service(&self, j: u32) -> String {
        self.names().estimate(j)
    }

    /// Which of the root and its `services/` and `nodes/` folders exist now: what
    /// [`IpcOptions::remove_isolated_leftovers`] must leave after a run that starts now.
    pub fn existing(&self) -> Existing {
        match &self.root {
            None => Existing {
                root: true,
                services: true,
                nodes: true,
            },
            Some(r) => Existing {
                root: r.exists(),
                services: r.join("services").exists(),
                nodes: r.join("nodes").exists(),
            },
        }
    }

    /// After a run with its own prefix: removes what dead nodes left (also of processes
    /// killed while they created their node); then, if no iceoryx2 node of this prefix and
    /// root is alive, removes the prefix's management segments in /dev/shm and those of the
    /// root and its `services/` and `nodes/` folders that are empty and were not there
    /// `before` the run ([`IpcOptions::existing`]), so the run leaves nothing behind and
    /// removes nothing it did not make. With iceoryx2's default prefix (shared by every
    /// iceoryx2 application) nothing is touched.
    pub fn remove_isolated_leftovers(&self, before: Existing) -> Result<(), BackendError> {
        if self.prefix.is_none() {
            return Ok(());
        }
        let (cfg, wake) = (self.config()?, self.wake_config()?);
        if remove_dead::<Svc>(&cfg)? + remove_dead::<WakeService>(&wake)? > 0 {
            return Ok(());
        }
        if let Some(root) = &self.root {
            // A process killed while it created its node leaves files iceoryx2 reports as
            // already cleaned up: `nodes/<prefix><id>.*` and `nodes/<id>/<prefix>…` (the
            // wake prefix starts with the run's prefix).
            remove_node_files(root, &cfg.global.prefix.to_string());
        }
        // A process killed while it created a listener leaves its event (the wake
        // service's `<prefix>w<hash>_<id>.event_mgmt` segment) before any node or service
        // records it, so no stale-resource cleanup finds it.
        remove_events::<WakeService>(&wake);
        remove_events::<Svc>(&cfg);
        // SAFETY: no node of these prefixes is alive any more, so no process uses the
        // segments.
        unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Svc>(&self.config()?) }
            .map_err(iox("remove the prefix's management segment"))?;
        unsafe {
            iceoryx2::testing::remove_global_mgmt_segment::<WakeService>(&self.wake_config()?)
        }
        .map_err(iox("remove the wake prefix's management segment"))?;
        if let Some(root) = &self.root {
            for (sub, existed) in [("services", before.services), ("nodes", before.nodes)] {
                if !existed {
                    let _ = std::fs::remove_dir(root.join(sub));
                }
            }
            if !before.root {
                let _ = std::fs::remove_dir(root);
            }
        }
        Ok(())
    }
}

/// Which of a run's iceoryx2 folders existed before it ([`IpcOptions::existing`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Existing {
    /// The root.
    pub root: bool,
    /// `services/` under it.
    pub services: bool,
    /// `nodes/` under it.
    pub nodes: bool,
}

impl Existing {
    /// None of them: everything a run leaves may go (a test's or a benchmark's own root).
    pub const NOTHING: Existing = Existing {
        root: false,
        services: false,
        nodes: false,
    };
}

/// Removes what the dead nodes of `cfg`'s prefix left; returns how many are alive.
pub(crate) fn remove_dead<S: iceoryx2::service::Service>(
    cfg: &Config,
) -> Result<usize, BackendError> {
    let mut alive = 0usize;
    Node::<S>::list(cfg, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(view) => {
                let _ = view.try_remove_stale_resources();
            }
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(iox("list nodes"))?;
    Ok(alive)
}

/// Removes every event of `cfg`'s prefix (only once no node of it is alive).
fn remove_events<S: iceoryx2::service::Service>(cfg: &Config) {
    use iceoryx2_cal::named_concept::{NamedConceptConfiguration, NamedConceptMgmt};
    // (iceoryx2's own `config_scheme::event_config`, which is crate-private.)
    let ecfg = <<S::Event as NamedConceptMgmt>::Configuration>::default()
        .prefix(&cfg.global.prefix)
        .suffix(&cfg.global.service.event_connection_suffix)
        .path_hint(cfg.global.root_path());
    for name in <S::Event as NamedConceptMgmt>::list_cfg(&ecfg).unwrap_or_default() {
        // SAFETY: no node of this prefix is alive, so no process uses the event.
        let _ = unsafe { <S::Event as NamedConceptMgmt>::remove_cfg(&name, &ecfg) };
    }
}

/// Removes the node files under `root` whose names start with `prefix`.
fn remove_node_files(root: &Path, prefix: &str) {
    let ours = |e: &std::fs::DirEntry| e.file_name().to_string_lossy().starts_with(prefix);
    for e in std::fs::read_dir(root.join("nodes"))
        .into_iter()
        .flatten()
        .flatten()
    {
        if e.path().is_dir() {
            for f in std::fs::read_dir(e.path()).into_iter().flatten().flatten() {
                if ours(&f) {
                    let _ = std::fs::remove_file(f.path());
                }
            }
            let _ = std::fs::remove_dir(e.path());
        } else if ours(&e) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}
