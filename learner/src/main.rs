//! `learner --config FILE --run-dir DIR [--resume | --resume-if-checkpoint] [--set section.field=value]...`
//!
//! Parses the config, installs the signal handlers and runs [`learner::run`]. Exit status 0 when
//! a stop rule or a signal ended training (summary written), 2 for a bad config, 1 for any other
//! error.

// burn allocates for every tensor operation: mimalloc is measurably faster (see ddpg's bench).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use learner::StopHandle;
use run::RunConfig;

/// The learner process of the distributed DDPG run.
#[derive(Debug, Parser)]
#[command(name = "learner", version, about)]
struct Cli {
    /// The run's TOML file.
    #[arg(long, value_name = "FILE")]
    config: PathBuf,
    /// The run directory (checkpoints, episodes.csv, learner-summary.json).
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
    /// Continue from the newest checkpoint in DIR/checkpoints.
    #[arg(long, conflicts_with = "resume_if_checkpoint")]
    resume: bool,
    /// Continue from the newest checkpoint when DIR/checkpoints holds one, else start fresh (for a
    /// supervisor that restarts the learner with the same arguments, such as Kubernetes); a run
    /// that already finished by a stop rule is not trained again: the learner waits for SIGTERM.
    #[arg(long)]
    resume_if_checkpoint: bool,
    /// Override one config field, `section.field=value` (value in TOML syntax); repeatable.
    #[arg(long = "set", value_name = "SECTION.FIELD=VALUE")]
    sets: Vec<String>,
}

/// SIGTERM or SIGINT requests the stop; a second one exits at once.
async fn watch_signals(stop: StopHandle) {
    use tokio::signal::unix::{signal, SignalKind};
    let (mut terminate, mut interrupt) = match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
        (Ok(terminate), Ok(interrupt)) => (terminate, interrupt),
        (Err(error), _) | (_, Err(error)) => {
            tracing::error!(%error, "cannot install signal handlers");
            return;
        }
    };
    tokio::select! {
        _ = terminate.recv() => {}
        _ = interrupt.recv() => {}
    }
    tracing::info!("stop requested: finishing the current update, then checkpoint and summary");
    stop.request();
    tokio::select! {
        _ = terminate.recv() => {}
        _ = interrupt.recv() => {}
    }
    tracing::warn!("second signal: exiting without waiting");
    std::process::exit(130);
}

/// Blocks until SIGTERM or SIGINT; exit 0.
fn wait_for_stop_signal() -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("error: starting the tokio runtime: {error}");
            return ExitCode::FAILURE;
        }
    };
    runtime.block_on(async {
        use tokio::signal::unix::{signal, SignalKind};
        match (signal(SignalKind::terminate()), signal(SignalKind::interrupt())) {
            (Ok(mut terminate), Ok(mut interrupt)) => tokio::select! {
                _ = terminate.recv() => {}
                _ = interrupt.recv() => {}
            },
            (Err(error), _) | (_, Err(error)) => tracing::error!(%error, "cannot install signal handlers"),
        }
    });
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    proto::init_logging();
    let cli = Cli::parse();
    let config = match RunConfig::load(&cli.config, &cli.sets) {
        Ok(config) => config,
        Err(error) => {
            eprintln!("error: {error}");
            return ExitCode::from(2);
        }
    };
    // Metrics first (their own thread): the update thread's handles bind to the exporter.
    match config.learner.metrics_socket() {
        Ok(None) => {}
        Ok(Some(address)) => {
            if let Err(error) = learner::metrics::install(address) {
                eprintln!("error: {error}");
                return ExitCode::FAILURE;
            }
            tracing::info!(%address, "serving Prometheus metrics");
        }
        Err(error) => {
            eprintln!("error: {}: {error}", config.file);
            return ExitCode::from(2);
        }
    }
    // The transport's settings are the config's too: a missing token off loopback is exit 2.
    let transport = proto::auth::Transport::from_run(&config.run).and_then(|transport| {
        let address = config
            .learner
            .listen_socket(&config.run)
            .map_err(|e| proto::auth::TransportError { field: e.field, message: e.message })?;
        transport.check_listen("learner.listen_address", address)
    });
    if let Err(error) = transport {
        eprintln!("error: {}: {error}", config.file);
        return ExitCode::from(2);
    }
    if cli.resume_if_checkpoint {
        // A supervisor that restarts a finished learner (a Kubernetes StatefulSet does) must not
        // train past the run's stop rule or redo its final selection: idle until told to stop.
        match learner::finished_run(&cli.run_dir) {
            Ok(None) => {}
            Ok(Some(reason)) => {
                tracing::info!(
                    run_dir = %cli.run_dir.display(),
                    stop_reason = %reason,
                    "the run is finished (learner-summary.json at the newest checkpoint): not training again; \
                     waiting for SIGTERM (resume with --resume to train on)"
                );
                return wait_for_stop_signal();
            }
            Err(error) => {
                eprintln!("error: --resume-if-checkpoint: {error:#}");
                return ExitCode::FAILURE;
            }
        }
    }
    let resume = if cli.resume_if_checkpoint {
        // An unreadable folder is an error, not a fresh start over the run's checkpoints.
        match run::checkpoint::list_checkpoints(&learner::checkpoints_dir(&cli.run_dir)) {
            Ok(found) => !found.is_empty(),
            Err(error) => {
                eprintln!("error: --resume-if-checkpoint: {error}");
                return ExitCode::FAILURE;
            }
        }
    } else {
        cli.resume
    };
    if cli.resume_if_checkpoint {
        tracing::info!(resume, "--resume-if-checkpoint");
    }
    // gRPC (server, replay client) needs little: the updates run on their own thread.
    let runtime = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("error: starting the tokio runtime: {error}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        let stop = StopHandle::new();
        tokio::spawn(watch_signals(stop.clone()));
        learner::run(config, &cli.run_dir, resume, stop).await
    });
    match result {
        Ok(_) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
