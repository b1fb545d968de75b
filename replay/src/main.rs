//! The replay-server binary: parses the CLI and config, runs [`replay::run`] until SIGTERM or
//! SIGINT, and exits 0 after writing `<run-dir>/replay-summary.json`.

use anyhow::Context;
use clap::Parser;
use std::path::PathBuf;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The replay server of a run.
#[derive(Debug, Parser)]
#[command(name = "replay", about = "Replay server: iceoryx2 transitions in, gRPC minibatches out")]
struct Cli {
    /// The run's TOML file.
    #[arg(long)]
    config: PathBuf,
    /// Run directory (replay-summary.json and the snapshots in replay/ go here).
    #[arg(long, default_value = ".")]
    run_dir: PathBuf,
    /// Override a field: section.field=value (repeatable).
    #[arg(long = "set", value_name = "SECTION.FIELD=VALUE")]
    sets: Vec<String>,
    /// Start with an empty replay: move the snapshots in <run-dir>/replay/ aside (into a
    /// fresh-<unix ms>/ folder there) instead of restoring the newest.
    #[arg(long)]
    fresh: bool,
}

/// Installs the SIGTERM and SIGINT handlers now; the future completes on the first signal.
fn shutdown_signal() -> anyhow::Result<impl std::future::Future<Output = ()> + Send> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut term = signal(SignalKind::terminate()).context("install the SIGTERM handler")?;
    let mut int = signal(SignalKind::interrupt()).context("install the SIGINT handler")?;
    Ok(async move {
        tokio::select! {
            _ = term.recv() => tracing::info!("SIGTERM"),
            _ = int.recv() => tracing::info!("SIGINT"),
        }
    })
}

fn main_result() -> anyhow::Result<()> {
    let cli = Cli::parse();
    proto::init_logging();
    // The config error already names the file and the field: no extra context.
    let mut config = replay::ReplayConfig::load(&cli.config, &cli.sets, Some(cli.run_dir))?;
    config.fresh = cli.fresh;
    // Metrics first (their own thread): the store's handles bind to the installed exporter.
    if let Some(address) =
        config.replay.metrics_socket().map_err(|e| anyhow::anyhow!("{}: {e}", cli.config.display()))?
    {
        replay::metrics::install(address)?;
        tracing::info!(%address, "serving Prometheus metrics");
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("replay-rt")
        .build()
        .context("start the tokio runtime")?;
    runtime.block_on(async {
        // The handlers are installed before anything can take long.
        let signal = shutdown_signal()?;
        replay::run(config, signal).await.map_err(anyhow::Error::from)
    })?;
    Ok(())
}

fn main() {
    if let Err(e) = main_result() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
