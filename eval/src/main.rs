//! `eval`: evaluates a checkpoint or a classical explorer, and draws training curves.
//!
//! ```text
//! eval run --run runs/<dir>                       # the newest checkpoint of a run
//! eval run --controller frontier-nearest          # a baseline on configs/default.toml
//! eval run --controller gwo --maps simple --episodes 5 --out out/gwo
//! eval curve --episodes runs/<dir>/episodes.csv --out fig11.png
//! ```

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use eval::{figures, policy, run_episode, summarize, EpisodeResult, EpisodeSpec};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use sim::config::SimConfig;
use sim::env::{Env, MapSource, Start};
use sim::explore::{self, Explorer};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(about = "Evaluate exploration policies and baselines")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs a controller on maps and start poses, without exploration noise.
    Run(RunArgs),
    /// Draws the episode return and coverage of a training run with moving averages (Figure 11).
    Curve {
        /// The run's episodes.csv.
        #[arg(long)]
        episodes: PathBuf,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
        /// Moving-average window, episodes.
        #[arg(long, default_value_t = 50)]
        window: usize,
    },
    /// Prints a markdown table from `eval run --out` folders: one row per folder, the map groups
    /// as columns. A `training_s` file in a folder adds the training wall time.
    Report {
        /// Row label and folder, as LABEL=DIR.
        #[arg(required = true)]
        rows: Vec<String>,
        /// One row per folder and map group instead, with the columns named here first
        /// (comma-separated; a label gives one cell per column, split at `|`), then mean / worst
        /// coverage, collisions, metres, %/m and steps.
        #[arg(long)]
        long: Option<String>,
    },
}

#[derive(clap::Args)]
struct RunArgs {
    /// Run directory of a training run (its newest checkpoint and its configuration).
    #[arg(long)]
    run: Option<PathBuf>,
    /// A checkpoint file (default: the end-of-training mean policy in --run, else its best
    /// validated one, else its newest). Repeated: the policy with the mean of their actor weights
    /// (checkpoints of one run).
    #[arg(long)]
    checkpoint: Vec<PathBuf>,
    /// Run configuration (default: the run's learner-config.toml; for baselines configs/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config field: --set section.field=value (repeatable).
    #[arg(long = "set")]
    sets: Vec<String>,
    /// ddpg (a checkpoint), frontier-nearest, frontier-largest, frontier-gain, gwo, random or follower (the path
    /// follower on the frontier features alone).
    #[arg(long)]
    controller: Option<String>,
    /// Comma-separated maps: simple, obstacles, heldout (procedural maps from seeds training
    /// never uses), ROS map .yaml files, or folders of them (one group named after the folder,
    /// `--episodes` random starts on each of its .yaml maps). A map file of another cell size
    /// than world.resolution_m is resampled onto the sim's grid.
    #[arg(long, default_value = "simple,obstacles,heldout")]
    maps: String,
    /// Held-out procedural maps.
    #[arg(long, default_value_t = 20)]
    heldout: usize,
    /// Random starts per fixed map (the paper's start is added on simple and obstacles).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the start poses and held-out maps.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output folder: episodes.csv, episodes.jsonl, summary.json, figures/*.png.
    #[arg(long)]
    out: Option<PathBuf>,
    /// What to print: table, csv or jsonl.
    #[arg(long, default_value = "table")]
    format: String,
    /// Also print one row per episode (table format).
    #[arg(long)]
    per_episode: bool,
    /// Path figures kept per map group (written with --out).
    #[arg(long, default_value_t = 1)]
    figures: usize,
    /// Episodes recorded per map group as MCAP (Foxglove) into <out>/recordings/ (needs --out).
    #[arg(long, default_value_t = 0)]
    record: usize,
    /// Write one row per step of every episode (pose, action, reward, coverage, shortest beam,
    /// frontier features) to <out>/steps.csv (needs --out).
    #[arg(long)]
    trace: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Run(args) => run(args),
        Command::Report { rows, long } => {
            let mut parsed = Vec::new();
            for row in &rows {
                let (label, dir) = row.split_once('=').with_context(|| format!("{row}: expected LABEL=DIR"))?;
                parsed.push((label.to_string(), PathBuf::from(dir)));
            }
            match long {
                Some(columns) => {
                    let columns: Vec<&str> = columns.split(',').map(str::trim).collect();
                    print!("{}", eval::report::markdown_long(&columns, &parsed)?);
                }
                None => print!("{}", eval::report::markdown(&parsed)?),
            }
            Ok(())
        }
        Command::Curve { episodes, out, window } => {
            let points = figures::read_training_episodes(&episodes)?;
            let png = figures::training_curve_png(&points, window)?;
            write(&out, &png)?;
            eprintln!("eval: {} episodes -> {}", points.len(), out.display());
            Ok(())
        }
    }
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// `<out>/recordings/<group>-<index>-<seed>.mcap` for the first `--record` episodes of a group.
fn record_path(args: &RunArgs, group: &str, index: usize, seed: u64) -> Option<PathBuf> {
    let out = args.out.as_ref()?;
    (index < args.record).then(|| out.join("recordings").join(format!("{group}-{index}-{seed}.mcap")))
}

/// The `index`th episode of `group` (figures and recordings go to the first ones), from a random
/// start drawn by `seed`.
fn random_start(args: &RunArgs, group: &str, map: String, source: &MapSource, seed: u64, index: usize) -> EpisodeSpec {
    EpisodeSpec {
        group: group.into(),
        map,
        source: source.clone(),
        start_label: "random".into(),
        start: Start::Random,
        seed,
        figure: index < args.figures,
        record: record_path(args, group, index, seed),
        trace: args.trace,
    }
}

/// Most episodes of one map group (`--heldout`, or `--episodes` times a folder's maps): a
/// group's start seeds are numbered within a block of this size, so larger ones would repeat.
const GROUP_EPISODES_MAX: usize = 100_000;

fn specs(args: &RunArgs, config: &SimConfig, base_dir: &Path) -> Result<Vec<EpisodeSpec>> {
    if args.heldout > GROUP_EPISODES_MAX {
        bail!("--heldout {}: at most {GROUP_EPISODES_MAX} held-out rooms", args.heldout);
    }
    if args.episodes >= GROUP_EPISODES_MAX {
        bail!("--episodes {}: fewer than {GROUP_EPISODES_MAX} starts per map", args.episodes);
    }
    let mut specs = Vec::new();
    for (g, name) in args.maps.split(',').map(str::trim).filter(|s| !s.is_empty()).enumerate() {
        if name == "heldout" {
            let source = sim::load_map_source(config, "procedural", base_dir)?;
            for i in 0..args.heldout {
                let seed = sim::seed::held_out_seed(args.seed, i as u64);
                specs.push(random_start(args, "heldout", format!("heldout-{i}"), &source, seed, i));
            }
            continue;
        }
        // A path on the command line is read from the working directory when it is there, else
        // from the config's folder (as world.map is).
        let name = match Path::new(name) {
            p if ["simple", "obstacles"].contains(&name) || !p.exists() => name.to_string(),
            p => std::path::absolute(p).with_context(|| format!("--maps {name}"))?.to_string_lossy().to_string(),
        };
        let name = name.as_str();
        let folder = if Path::new(name).is_absolute() { PathBuf::from(name) } else { base_dir.join(name) };
        if !name.ends_with(".yaml") && !name.ends_with(".yml") && folder.is_dir() {
            let group = folder.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or(name.into());
            let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
                .with_context(|| format!("--maps {name}: reading {}", folder.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "yaml" || x == "yml"))
                .collect();
            // heldout-2 before heldout-10: by length, then by name.
            files.sort_by_key(|p| (p.as_os_str().len(), p.clone()));
            if files.is_empty() {
                bail!("--maps {name}: {} holds no .yaml map", folder.display());
            }
            if files.len().saturating_mul(args.episodes) >= GROUP_EPISODES_MAX {
                bail!(
                    "--maps {name}: {} maps x --episodes {} is {} episodes, more than a group's {GROUP_EPISODES_MAX}",
                    files.len(),
                    args.episodes,
                    files.len().saturating_mul(args.episodes)
                );
            }
            let mut kept = 0;
            for (j, file) in files.iter().enumerate() {
                let text = file.to_string_lossy();
                let source =
                    sim::load_map_source(config, &text, base_dir).with_context(|| format!("--maps {name}: {text}"))?;
                let map = file.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
                for k in 0..args.episodes {
                    let seed =
                        sim::seed::fixed_map_seed(args.seed, (g as u64 + 1) * 100_000 + (j * args.episodes + k) as u64);
                    specs.push(random_start(args, &group, map.clone(), &source, seed, kept));
                    kept += 1;
                }
            }
            continue;
        }
        let source = sim::load_map_source(config, name, base_dir).with_context(|| format!("--maps {name}"))?;
        if matches!(source, MapSource::Procedural { .. }) {
            bail!("--maps procedural: use `heldout` for procedural maps");
        }
        let group = Path::new(name).file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or(name.into());
        let mut kept = 0;
        if let Some(p) = eval::paper_start(name) {
            specs.push(EpisodeSpec {
                group: group.clone(),
                map: group.clone(),
                source: source.clone(),
                start_label: "paper".into(),
                start: Start::Pose(p),
                seed: sim::seed::fixed_map_seed(args.seed, 0),
                figure: kept < args.figures,
                record: record_path(args, &group, kept, sim::seed::fixed_map_seed(args.seed, 0)),
                trace: args.trace,
            });
            kept += 1;
        }
        for k in 0..args.episodes {
            let seed = sim::seed::fixed_map_seed(args.seed, (g as u64 + 1) * 100_000 + k as u64);
            specs.push(random_start(args, &group, group.clone(), &source, seed, kept));
            kept += 1;
        }
    }
    if specs.is_empty() {
        bail!("--maps names no map");
    }
    Ok(specs)
}

fn run(args: RunArgs) -> Result<()> {
    let learned = args.run.is_some() || !args.checkpoint.is_empty();
    let controller =
        args.controller.clone().unwrap_or_else(|| if learned { "ddpg".into() } else { "frontier-nearest".into() });
    if controller == "ddpg" && !learned {
        bail!("--controller ddpg needs --run <dir> or --checkpoint <file>");
    }
    if controller != "ddpg" && !explore::EXPLORERS.contains(&controller.as_str()) {
        bail!("--controller {controller}: expected ddpg or one of {}", explore::EXPLORERS.join(", "));
    }
    if !["table", "csv", "jsonl"].contains(&args.format.as_str()) {
        bail!("--format {}: expected table, csv or jsonl", args.format);
    }
    let (sim_config, base_dir, policy) = if controller == "ddpg" {
        let loaded = policy::load(args.run.as_deref(), &args.checkpoint, args.config.as_deref(), &args.sets)?;
        let what = match args.checkpoint.len() {
            0 | 1 => loaded.checkpoint.display().to_string(),
            n => format!("the mean of {n} checkpoints' weights ({} ...)", loaded.checkpoint.display()),
        };
        eprintln!("eval: {what} (policy version {})", loaded.policy.version());
        let base = loaded.config_file.parent().unwrap_or(Path::new(".")).to_path_buf();
        (loaded.config.sim, base, Some(loaded.policy))
    } else {
        let path = args.config.clone().unwrap_or_else(|| PathBuf::from("configs/default.toml"));
        let sim = run::config::load_sim(&path, &args.sets)?;
        if controller == "follower" && !sim.observation.frontier {
            bail!("--controller follower steers by the frontier features: needs observation.frontier = true");
        }
        (sim, path.parent().unwrap_or(Path::new(".")).to_path_buf(), None)
    };
    if args.trace && args.out.is_none() {
        bail!("--trace needs --out (the rows go to <out>/steps.csv)");
    }
    if args.record > 0 && args.out.is_none() {
        bail!("--record needs --out (recordings go to <out>/recordings/)");
    }
    let specs = specs(&args, &sim_config, &base_dir)?;
    if let Some(out) = args.out.as_ref().filter(|_| args.record > 0) {
        std::fs::create_dir_all(out.join("recordings")).with_context(|| format!("creating {}", out.display()))?;
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(args.threads.unwrap_or(0)).build()?;
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(specs.len() as u64) };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} episodes {elapsed_precise} eta {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(controller.clone());
    let results: Vec<Result<EpisodeResult>> = pool.install(|| {
        specs
            .par_iter()
            .map(|spec| {
                let mut controller: Box<dyn Explorer> = match &policy {
                    Some(p) => Box::new(p.clone()),
                    None => {
                        let env = Env::new(&sim_config, spec.source.clone())?;
                        explore::by_name(&controller, &env).expect("checked name")
                    }
                };
                let r = run_episode(&sim_config, spec, controller.as_mut())
                    .with_context(|| format!("{} seed {}", spec.map, spec.seed));
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let results: Vec<EpisodeResult> = results.into_iter().collect::<Result<_>>()?;
    let summaries = summarize(&results);
    match args.format.as_str() {
        "csv" => print!("{}", eval::episodes_csv(&results)),
        "jsonl" => print!("{}", eval::episodes_jsonl(&results)),
        _ => {
            if args.per_episode {
                println!("{}", eval::episode_table(&results));
            }
            print!("{}", eval::summary_table(&controller, &summaries));
        }
    }
    if let Some(out) = &args.out {
        write(&out.join("episodes.csv"), eval::episodes_csv(&results).as_bytes())?;
        write(&out.join("episodes.jsonl"), eval::episodes_jsonl(&results).as_bytes())?;
        let summary = serde_json::json!({ "controller": controller, "seed": args.seed, "groups": summaries });
        write(&out.join("summary.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
        for r in &results {
            if let Some(png) = &r.figure_png {
                write(&out.join("figures").join(format!("{}-{}-{}.png", r.map, r.start, r.seed)), png)?;
            }
        }
        if args.trace {
            let mut rows = eval::STEPS_CSV_HEADER.to_string();
            rows.extend(results.iter().filter_map(|r| r.steps_csv.as_deref()));
            write(&out.join("steps.csv"), rows.as_bytes())?;
        }
        eprintln!("eval: wrote {}", out.display());
    }
    Ok(())
}
