//! `actor --config FILE --run-dir DIR --actor-id N [--set section.field=value]...`

use clap::Parser;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

#[derive(Parser)]
#[command(name = "actor", about = "Env-actor process: steps simulated robots and publishes transitions")]
struct Cli {
    /// The run's TOML config.
    #[arg(long)]
    config: PathBuf,
    /// Run directory (summary file).
    #[arg(long, default_value = ".")]
    run_dir: PathBuf,
    /// This actor's id, below run.actors_max.
    #[arg(long)]
    actor_id: u32,
    /// Override a config field: section.field=value (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
}

fn main() {
    proto::init_logging();
    let cli = Cli::parse();
    let loaded = actor::config::ActorConfig::load(&cli.config, &cli.sets, cli.actor_id).map_err(anyhow::Error::from);
    let result = loaded.and_then(|config| {
        // Metrics first: the loop's handles bind to the installed exporter.
        if let Some(address) = config.actor.metrics_address_for(config.actor_id)? {
            actor::metrics::install(address, config.actor_id)?;
            tracing::info!(actor_id = config.actor_id, %address, "serving Prometheus metrics");
        }
        actor::run(config, cli.run_dir.clone(), Arc::new(AtomicBool::new(false)))
    });
    if let Err(error) = result {
        eprintln!("error: {error:#}");
        std::process::exit(1);
    }
}
