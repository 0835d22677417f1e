//! `supervisor`: runs a shoal scenario. It parses the command line ([`cli`]), calls the
//! library (`shoal::run::Run` for a run, `shoal::sweep` for many, the figures for `plot` and
//! `compare`), prints what they return and maps their errors to exit statuses
//! (`shoal::exit`). Everything else is in the library.

mod cli;

use std::path::Path;
use std::process::ExitCode;

use clap::{CommandFactory, FromArgMatches};
use cli::{Cli, Cmd, ModeArg, RunArgs, SweepArgs};
use shoal::config::faults::Faults;
use shoal::config::plan::Plan;
use shoal::config::request::Request;
use shoal::exit;
use shoal::model::controller::Mode;
use shoal::output::Outputs;
use shoal::output::figures::FigureError;
use shoal::output::report::{compare, figures_and_report};
use shoal::run::error::RunError;
use shoal::run::ipc::{IpcOptions, MultiProcess};
use shoal::run::progress::Progress;
use shoal::run::{Backend, Run};
use shoal::sweep::{Console, Options, Selection, Silent, Sweep, SweepError};

fn main() -> ExitCode {
    // `--version` says what this build has: `supervisor 0.1.0 (features: hosts, quic)`.
    let version: &'static str = Box::leak(
        format!(
            "{} ({})",
            env!("CARGO_PKG_VERSION"),
            shoal::features::describe()
        )
        .into_boxed_str(),
    );
    let cli = match Cli::from_arg_matches(&Cli::command().version(version).get_matches()) {
        Ok(c) => c,
        Err(e) => e.exit(),
    };
    let result = match &cli.cmd {
        None => run(&cli.run),
        Some(Cmd::Plot { run_dir, agent }) => plot(run_dir, *agent),
        Some(Cmd::Compare {
            learn_dir,
            recall_dir,
            out,
        }) => compare_runs(learn_dir, recall_dir, out.as_deref()),
        Some(Cmd::Sweep(args)) => sweep(args),
    };
    match result {
        Ok(()) => ExitCode::from(exit::SUCCESS),
        Err(e) => {
            eprintln!("supervisor: error: {e}");
            ExitCode::from(exit_status(&e))
        }
    }
}

/// The exit status of an error, by its type ([`shoal::exit`]).
fn exit_status(e: &anyhow::Error) -> u8 {
    if let Some(r) = e.downcast_ref::<RunError>() {
        r.exit_status()
    } else if let Some(f) = e.downcast_ref::<FigureError>() {
        f.exit_status()
    } else if let Some(s) = e.downcast_ref::<SweepError>() {
        s.exit_status()
    } else {
        exit::FAILURE
    }
}

/// A single run (no subcommand).
fn run(cli: &RunArgs) -> anyhow::Result<()> {
    refuse_missing_features(cli)?;
    // iceoryx2 logs warnings (e.g. while it cleans up after a dead process) to stderr;
    // shoal reports what matters itself. IOX2_LOG_LEVEL overrides.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let plan = plan(cli)?;
    for w in &plan.warnings {
        eprintln!("supervisor: warning: {w}");
    }
    let mut outputs = Outputs::files(cli.out.clone().unwrap_or_else(|| plan.default_out()));
    outputs.figures = Some(cli.agent);
    outputs.live = cli.foxglove;
    outputs.ros2_bag = cli.ros2_bag;
    if cli.ros2.is_some() || !cli.ros2_external.is_empty() {
        let mut external = cli.ros2_external.clone();
        external.sort_unstable();
        external.dedup();
        outputs.ros2 = Some(shoal::output::ros2::Ros2 {
            domain: cli.ros2.unwrap_or(cli::Ros2Domain::Env).resolve()?,
            router: cli.ros2_router.clone(),
            external,
            step_timeout: std::time::Duration::from_secs_f64(cli.agents.step_timeout_s),
        });
    }
    let run_id = cli
        .run_id
        .clone()
        .unwrap_or_else(|| format!("{}-{}", plan.name(), std::process::id()));
    let backend = backend(cli, run_id)?;
    let run = Run::new(plan, backend, outputs)?;
    if !cli.quiet {
        eprintln!("supervisor: {}", run.describe());
        if let Some(addr) = cli.foxglove {
            eprintln!("supervisor: live on ws://{addr} (Foxglove WebSocket protocol)");
        }
        if let Some(r) = &run.outputs().ros2 {
            let driven: Vec<String> = r
                .external
                .iter()
                .map(|i| format!("/auv_{i}/cmd_wrench"))
                .collect();
            eprintln!(
                "supervisor: ROS 2 topics in domain {} through the zenoh router at {}{}",
                r.domain,
                r.router,
                if driven.is_empty() {
                    String::new()
                } else {
                    format!("; τ from {}", driven.join(", "))
                }
            );
        }
    }
    let mut progress = Progress::new(run.plan(), cli.quiet, cli.progress_interval_s);
    let outcome = run.execute(&mut |k| progress.step(k));
    progress.finish();
    let outcome = outcome?;
    if !cli.quiet {
        println!("{}", outcome.summary.table());
        let dir = run.outputs().dir.as_deref().expect("a run directory");
        println!(
            "outputs in {} ({} figure files, report.md)",
            dir.display(),
            outcome.files.len().saturating_sub(1)
        );
        eprintln!("supervisor: {}", outcome.summary.speed());
    }
    Ok(())
}

/// Refuses an option that needs a feature this build lacks, naming it and the command that
/// builds it, whatever else is missing (before clap's "requires" would name another option).
fn refuse_missing_features(cli: &RunArgs) -> Result<(), RunError> {
    let given = [
        ("--hosts", "hosts", cli.hosts.is_some()),
        ("--key-file", "hosts", cli.key_file.is_some()),
        ("--encrypt", "hosts", cli.encrypt),
        ("--no-link-auth", "hosts", cli.no_link_auth),
        ("--zenoh-config", "hosts", cli.zenoh_config.is_some()),
        ("--kill-host", "hosts", !cli.kill_host.is_empty()),
        ("--foxglove", "live", cli.foxglove.is_some()),
        ("--ros2", "ros2", cli.ros2.is_some()),
        ("--ros2-external", "ros2", !cli.ros2_external.is_empty()),
    ];
    for (option, feature, used) in given {
        let built = match feature {
            "hosts" => shoal::features::HOSTS,
            "live" => shoal::features::LIVE,
            _ => shoal::features::ROS2,
        };
        if used && !built {
            return Err(RunError::usage(shoal::features::missing(option, feature)));
        }
    }
    Ok(())
}

/// The plan of a run: scenario (with `--duration-s`, `--seed`, `--set`), topology, mode, W̄
/// and faults.
fn plan(cli: &RunArgs) -> Result<Plan, RunError> {
    let topology = cli.topology.as_ref().expect("clap requires --topology");
    let mut request = Request::new(topology.display().to_string());
    request.scenario = cli.scenario.clone();
    request.duration_s = cli.duration_s;
    request.seed = cli.seed;
    request.set = cli.set.clone();
    request.controller = cli.controller;
    request.mode = match cli.mode {
        ModeArg::Learn => Mode::Learn,
        ModeArg::Recall => Mode::Recall,
    };
    request.weights = cli.weights.clone();
    request.faults = Faults {
        kills: cli.kill.clone(),
        rejoin_observer: cli.rejoin_observer,
        max_restarts: cli.max_restarts,
        restart_window_s: cli.restart_window_s,
    };
    Ok(request.plan()?)
}

/// The backend the options ask for.
fn backend(cli: &RunArgs, run_id: String) -> Result<Backend, RunError> {
    if let Some(file) = &cli.hosts {
        return hosts_backend(cli, file, run_id);
    }
    if cli.in_process || !cli.ros2_external.is_empty() {
        // Vehicles driven from outside run in-process (as the Python package's `Sim`).
        return Ok(Backend::InProcess);
    }
    let p = cli.agents.processes()?;
    let mut mp = MultiProcess::new(
        p.agent_bin,
        IpcOptions {
            run_id,
            prefix: p.prefix,
            root: p.root,
        },
    );
    mp.step_timeout = p.step_timeout;
    mp.weights_dir = cli.weights.clone();
    Ok(Backend::MultiProcess(mp))
}

/// The multi-host backend of `--hosts FILE`.
#[cfg(feature = "hosts")]
fn hosts_backend(cli: &RunArgs, file: &Path, run_id: String) -> Result<Backend, RunError> {
    use shoal::run::hosts::{HostsFile, MultiHost};
    let h = HostsFile::load(file).map_err(|e| RunError::Backend(e.into()))?;
    let mut mh = MultiHost::new(h, &file.display().to_string(), run_id);
    mh.key_file = cli.key_file.clone();
    mh.encrypt = cli.encrypt;
    mh.link_auth = !cli.no_link_auth;
    mh.zenoh_config = cli.zenoh_config.clone();
    mh.step_timeout = std::time::Duration::from_secs_f64(cli.agents.step_timeout_s);
    mh.weights_dir = cli.weights.clone();
    mh.kill_hosts = cli.kill_host.clone();
    mh.quiet = cli.quiet;
    Ok(Backend::MultiHost(Box::new(mh)))
}

/// Without the `hosts` feature, `--hosts` is refused with the command that builds it.
#[cfg(not(feature = "hosts"))]
fn hosts_backend(_: &RunArgs, _: &Path, _: String) -> Result<Backend, RunError> {
    Err(RunError::usage(shoal::features::missing(
        "--hosts", "hosts",
    )))
}

/// `supervisor plot RUN_DIR`.
fn plot(dir: &Path, agent: u32) -> anyhow::Result<()> {
    for f in figures_and_report(dir, agent)? {
        println!("{}", f.display());
    }
    Ok(())
}

/// `supervisor compare LEARN_DIR RECALL_DIR`.
fn compare_runs(learn: &Path, recall: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let (table, files) = compare(learn, recall, out)?;
    println!("{table}");
    for f in &files {
        println!("{}", f.display());
    }
    Ok(())
}

/// `supervisor sweep SWEEP.toml`.
fn sweep(args: &SweepArgs) -> anyhow::Result<()> {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let sweep = Sweep::load(&args.sweep)?;
    if args.list {
        shoal::sweep::plan_all(&sweep)?;
        print!("{}", shoal::sweep::listing(&sweep, args.format));
        return Ok(());
    }
    let mut opts = Options::new(&sweep, args.out.clone(), args.jobs);
    if args.collect {
        let collected = shoal::sweep::collect(&sweep, &opts.out)?;
        if !args.quiet {
            println!("{}", collected.describe(&opts.out));
        }
        return collected
            .incomplete(&opts.out)
            .map_or(Ok(()), |e| Err(e.into()));
    }
    opts.resume = args.resume;
    opts.fresh = args.fresh;
    opts.keep = args.keep;
    if let Some(spec) = args.shard {
        let (index, count) = spec
            .resolve(|v| std::env::var(v).ok())
            .map_err(SweepError::Conflict)?;
        opts.select = Selection::Shard { index, count };
    } else if let Some(runs) = &args.runs {
        opts.select = Selection::Runs(runs.0.clone());
    }
    if args.multi_process {
        opts.multi_process = Some(args.agents.processes()?);
    }
    if !args.quiet {
        eprintln!("supervisor: {}", opts.describe(&sweep));
    }
    let finished = if args.quiet {
        shoal::sweep::run(&sweep, &opts, &mut Silent)?
    } else {
        shoal::sweep::run(&sweep, &opts, &mut Console::new())?
    };
    if !args.quiet {
        println!("{}", finished.describe(&opts.out));
    }
    Ok(())
}
