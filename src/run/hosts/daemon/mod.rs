//! The host daemon (`shoal-host`, decision B17): serves one run after another on this
//! machine. For a run it accepts a plan sealed under its key and made for it ([`Admission`],
//! decision B22), writes the run's `resolved.toml` and W̄ files into a directory of its own,
//! creates the run's iceoryx2 services under its own prefix and root, and then does towards
//! its agents what the supervisor does on one machine (it starts, wakes, replays to and kills
//! them, takes their records and final states), as the supervisor's messages say (the run,
//! `host_run`); it relays its agents' estimates to the agents on other hosts that hear them
//! (`relays`; [`super`] module docs). When the supervisor goes away (its liveliness token
//! vanishes) it stops the run's agents. A run ends with nothing of it left: no agent, no
//! iceoryx2 resource, no file.
//!
//! This module is the daemon's front: its options ([`DaemonOptions`]) and the listening loop
//! ([`serve`]), which declares the greeting, answers each plan and starts each admitted run
//! on a thread of its own.

mod admission;
mod host_run;
mod relays;

pub use admission::Admission;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use zenoh::Wait;
use zenoh::query::{Query, Queryable};

use super::{HostsError, check_endpoint, plan_key, zenoh_config, zerr};
use crate::run::ipc::service::IpcOptions;
use crate::run::signals::stop_requested;
use crate::wire::host::{PlanMsg, PlanReply};
use crate::wire::sealed::Key;

/// The longest wait of the listening loop for a plan: how soon it sees a signal or a run
/// that ended.
const PLAN_POLL: Duration = Duration::from_millis(100);

/// How a daemon serves.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    /// Where it listens (a zenoh endpoint).
    pub listen: String,
    /// The key of the runs it serves: plans and every message sealed under it.
    pub key: Option<Key>,
    /// With a key: authenticate zenoh's links with it (on unless `--no-link-auth`).
    pub link_auth: bool,
    /// iceoryx2 prefix of its runs' services.
    pub iox_prefix: Option<String>,
    /// iceoryx2 root of its runs' services.
    pub iox_root: Option<PathBuf>,
    /// The `agent` binary.
    pub agent_bin: PathBuf,
    /// A zenoh configuration file to start from.
    pub zenoh_config: Option<PathBuf>,
    /// The lease of its zenoh links.
    pub lease: Duration,
    /// Where its runs' directories go.
    pub work_dir: PathBuf,
}

impl DaemonOptions {
    /// Checks what can be checked before the daemon listens, the endpoint's form and the
    /// agent binary (a daemon that could not start its agents would fail every run), and
    /// makes the work directory.
    pub fn prepare(&self) -> Result<(), HostsError> {
        check_endpoint(&self.listen).map_err(|message| HostsError::Option {
            option: "--listen",
            value: self.listen.clone(),
            message,
        })?;
        let ipc = IpcOptions {
            run_id: String::new(),
            prefix: self.iox_prefix.clone(),
            root: self.iox_root.clone(),
        };
        if let Err(message) = ipc.check() {
            return Err(HostsError::Option {
                option: "--iox-root",
                value: self
                    .iox_root
                    .as_ref()
                    .map_or_else(|| "(iceoryx2's)".into(), |r| r.display().to_string()),
                message,
            });
        }
        if !self.agent_bin.is_file() {
            return Err(HostsError::Option {
                option: "--agent-bin",
                value: self.agent_bin.display().to_string(),
                message: "no such file: put the `agent` binary beside shoal-host (a workspace build does), or name it".into(),
            });
        }
        std::fs::create_dir_all(&self.work_dir).map_err(|e| HostsError::Option {
            option: "--work-dir",
            value: self.work_dir.display().to_string(),
            message: format!("cannot make it: {e}"),
        })
    }
}

/// What a daemon listens with: its session, its admission, the plans that arrive and (kept
/// alive) its greeting and plan queryables. (Dropped in this order: the queryables before
/// the session.)
struct Listening {
    _plan: Queryable<()>,
    plans: mpsc::Receiver<Query>,
    _hello: Queryable<()>,
    admission: Arc<Admission>,
    session: zenoh::Session,
}

/// The run a daemon serves: its id, what stops it and its thread.
struct Current {
    run_id: String,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
}

impl Current {
    /// Stops the run and waits until its thread has removed everything of it.
    fn stop(self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = self.thread.join();
    }
}

/// Serves runs until SIGINT or SIGTERM.
pub fn serve(o: &DaemonOptions) -> Result<(), HostsError> {
    o.prepare()?;
    crate::run::signals::catch_termination_signals();
    remove_earlier_leftovers(o);
    let l = listen(o)?;
    let mut current: Option<Current> = None;
    // Set by a run thread once its run is over and it only cleans up.
    let ending = Arc::new(AtomicBool::new(false));
    loop {
        if let Some(signal) = stop_requested() {
            eprintln!("shoal-host: stopped by {signal}");
            if let Some(c) = current.take() {
                c.stop();
            }
            return Ok(());
        }
        if current.as_ref().is_some_and(|c| c.thread.is_finished()) {
            let _ = current.take().map(|c| c.thread.join());
        }
        let Ok(q) = l.plans.recv_timeout(PLAN_POLL) else {
            continue;
        };
        let bytes = q
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        // The run before may still be cleaning up: the next one waits for that.
        if ending.load(Ordering::SeqCst)
            && let Some(c) = current.take()
        {
            let _ = c.thread.join();
        }
        let busy = current.as_ref().map(|c| c.run_id.clone());
        let (accepted, reply_sealer) = l.admission.admit(o, &bytes, busy.as_deref());
        let answer = match accepted {
            Err(why) => {
                eprintln!("shoal-host: refused a run: {why}");
                PlanReply::Refused(why)
            }
            Ok(plan) => match start_run(&l.session, o, plan, &ending) {
                Ok(c) => {
                    current = Some(c);
                    PlanReply::Accepted
                }
                Err(why) => PlanReply::Refused(why),
            },
        };
        let reply = match reply_sealer {
            Some(sealer) => sealer.seal(&l.admission.key_expr, &answer.to_bytes()),
            None => answer.to_bytes(),
        };
        let _ = q.reply(q.key_expr().clone(), reply).wait();
    }
}

/// Before it listens: removes what a daemon before this one left (it was killed, or its
/// machine went down); with an --iox-prefix of its own nothing else has these.
fn remove_earlier_leftovers(o: &DaemonOptions) {
    let earlier = IpcOptions {
        run_id: "earlier".into(),
        prefix: o.iox_prefix.clone(),
        root: o.iox_root.clone(),
    };
    let _ = earlier.remove_isolated_leftovers(earlier.existing());
}

/// Opens the daemon's session on its `--listen` endpoint (behind the key's gate unless
/// `--no-link-auth`) and declares its greeting and its plan queryable.
fn listen(o: &DaemonOptions) -> Result<Listening, HostsError> {
    let gate = o
        .key
        .as_ref()
        .filter(|_| o.link_auth)
        .map(|k| (k, Some(o.work_dir.as_path())));
    let cfg = zenoh_config(
        o.zenoh_config.as_deref(),
        std::slice::from_ref(&o.listen),
        &[],
        o.lease,
        gate,
    )?;
    let session = zenoh::open(cfg)
        .wait()
        .map_err(zerr("open a session (is the --listen endpoint free?)"))?;
    let zid = session.zid().to_string();
    let admission = Arc::new(Admission::new(&zid));
    let hello =
        admission::declare_greeting(&session, admission.clone(), &o.listen, o.key.as_ref())?;
    let (qtx, plans) = mpsc::channel();
    let plan = session
        .declare_queryable(plan_key(&zid))
        .callback(move |q| {
            let _ = qtx.send(q);
        })
        .wait()
        .map_err(zerr("declare the plan queryable"))?;
    eprintln!("shoal-host: listening on {} (zenoh id {zid})", o.listen);
    Ok(Listening {
        _plan: plan,
        plans,
        _hello: hello,
        admission,
        session,
    })
}

/// Starts admitted run `plan` on a thread of its own and waits until it is ready: the run
/// this daemon serves from now on, or why it could not start.
fn start_run(
    session: &zenoh::Session,
    o: &DaemonOptions,
    plan: PlanMsg,
    ending: &Arc<AtomicBool>,
) -> Result<Current, String> {
    let (rtx, rrx) = mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let (s, o2, st) = (session.clone(), o.clone(), stop.clone());
    let run_id = plan.run_id.clone();
    ending.store(false, Ordering::SeqCst);
    let end = ending.clone();
    let thread = std::thread::spawn(move || host_run::run(&s, &o2, plan, &st, rtx, &end));
    match rrx.recv() {
        Ok(Ok(())) => {
            eprintln!("shoal-host: run {run_id} accepted");
            Ok(Current {
                run_id,
                stop,
                thread,
            })
        }
        other => {
            let why = match other {
                Ok(Err(w)) => w,
                _ => "the daemon's run thread ended before it was ready".into(),
            };
            let _ = thread.join();
            eprintln!("shoal-host: run {run_id} refused: {why}");
            Err(why)
        }
    }
}
