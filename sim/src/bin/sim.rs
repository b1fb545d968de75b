//! `sim`: drive a scripted or random robot on a map and write the picture (paper Figure 10),
//! render a map, export the built-in maps (or held-out procedural rooms, at any cell size) as ROS
//! map_server files, or check a map file.
//!
//! ```text
//! cargo run -p sim --bin sim -- drive --map obstacles --policy wander --seed 3 --out drive.png
//! cargo run -p sim --bin sim -- render --map configs/maps/obstacles.yaml --out map.png
//! cargo run -p sim --bin sim -- export-maps --dir configs/maps
//! cargo run -p sim --bin sim -- export-maps --dir out/heldout-0.05 --heldout 20 --resolution 0.05
//! cargo run -p sim --bin sim -- check-map configs/maps/simple.yaml --resolution 0.1
//! ```

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use rand::{Rng, SeedableRng};
use sim::config::SimConfig;
use sim::env::{Env, MapSource, Start};
use sim::robot::pose;
use std::path::{Path, PathBuf};

/// Most held-out rooms one `export-maps` writes (they are built in memory first).
const HELDOUT_EXPORT_MAX: usize = 10_000;

#[derive(Parser)]
#[command(name = "sim", about = "The exploration simulator: drive, render and check maps")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum Policy {
    /// Forward, turning away from the nearer obstacles.
    Wander,
    /// Uniform random actions within the robot's bounds.
    Random,
    /// Turn on the spot.
    Spin,
}

#[derive(Subcommand)]
enum Command {
    /// Drive a scripted robot for one or more episodes and write the map picture.
    Drive {
        /// TOML config (its simulator sections); defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Map: simple, obstacles, procedural or a ROS .yaml path (overrides the config).
        #[arg(long)]
        map: Option<String>,
        /// Which scripted policy drives.
        #[arg(long, value_enum, default_value = "wander")]
        policy: Policy,
        /// Episode seed (start pose, procedural map, noise).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Start pose `x,y,theta` (metres, metres, radians); random when absent.
        #[arg(long, value_parser = parse_pose)]
        start: Option<[f64; 3]>,
        /// Episodes to run (seeds seed, seed+1, ...).
        #[arg(long, default_value_t = 1)]
        episodes: u32,
        /// Picture of the last episode.
        #[arg(long, default_value = "drive.png")]
        out: PathBuf,
        /// Pixels per map cell.
        #[arg(long, default_value_t = 3)]
        scale: usize,
    },
    /// Render a ground-truth map to PNG.
    Render {
        /// Map: simple, obstacles or a ROS .yaml path.
        #[arg(long)]
        map: String,
        /// Procedural seed, when --map procedural.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value = "map.png")]
        out: PathBuf,
        #[arg(long, default_value_t = 3)]
        scale: usize,
    },
    /// Write the built-in maps as ROS map_server YAML + PGM files, or held-out procedural rooms.
    ExportMaps {
        #[arg(long, default_value = "configs/maps")]
        dir: PathBuf,
        /// Instead of the built-in maps: the first N held-out procedural rooms of `--seed` (the
        /// rooms `eval run --maps heldout --heldout N --seed S` draws), as heldout-<i>.yaml.
        #[arg(long)]
        heldout: Option<usize>,
        /// Evaluation seed of the held-out rooms.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Cell size of the written maps, metres (default: the config's world.resolution_m).
        #[arg(long)]
        resolution: Option<f64>,
        /// TOML config whose [world] (cell size, [world.procedural]) draws the maps; defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Load a ROS map file and print what it holds.
    CheckMap {
        file: PathBuf,
        /// Also print it resampled onto cells of this size, metres (as a sim at
        /// world.resolution_m loads it).
        #[arg(long)]
        resolution: Option<f64>,
    },
}

fn parse_pose(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("`{v}`: {e}")))
        .collect::<Result<_, _>>()?;
    match values.as_slice() {
        [x, y, theta] => Ok([*x, *y, *theta]),
        _ => Err(format!("expected x,y,theta (3 numbers), got {} value(s)", values.len())),
    }
}

fn load_config(path: Option<&Path>) -> Result<(SimConfig, PathBuf)> {
    match path {
        None => Ok((SimConfig::default(), PathBuf::from("."))),
        Some(path) => {
            // The shared run file also has the other processes' sections.
            let others = ["agent", "noise", "run", "actor", "replay", "learner"];
            let config = SimConfig::from_file(path, &others)?;
            Ok((config, path.parent().unwrap_or(Path::new(".")).to_path_buf()))
        }
    }
}

fn scripted_action(policy: Policy, obs: &[f32], rng: &mut rand_chacha::ChaCha8Rng, config: &SimConfig) -> [f32; 2] {
    let r = &config.robot;
    match policy {
        Policy::Random => [
            rng.random_range(r.v_min_mps..=r.v_max_mps) as f32,
            rng.random_range(-r.w_max_radps..=r.w_max_radps) as f32,
        ],
        Policy::Spin => [0.0, r.w_max_radps as f32],
        Policy::Wander => {
            let half = obs.len() / 2;
            let right: f32 = obs[..half].iter().sum();
            let left: f32 = obs[half..].iter().sum();
            let front = obs[half.saturating_sub(3)..(half + 3).min(obs.len())].iter().copied().fold(1.0, f32::min);
            let turn = if left > right { r.w_max_radps } else { -r.w_max_radps } as f32;
            if front < 0.15 {
                [0.0, turn]
            } else {
                [r.v_max_mps as f32, 0.5 * turn * (1.0 - front) + rng.random_range(-0.1..0.1)]
            }
        }
    }
}

fn main() {
    if let Err(error) = run(Cli::parse()) {
        eprintln!("error: {error:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Drive { config, map, policy, seed, start, episodes, out, scale } => {
            let (config, base_dir) = load_config(config.as_deref())?;
            let map_name = map.unwrap_or_else(|| config.world.map.clone());
            let source = sim::load_map_source(&config, &map_name, &base_dir)?;
            let mut env = Env::new(&config, source)?;
            let start = match start {
                Some(p) => Start::Pose(pose(p[0], p[1], p[2])),
                None => Start::from(&config.episode.start),
            };
            if episodes == 0 {
                bail!("--episodes must be at least 1");
            }
            println!("episode,seed,map,steps,return,coverage_pct,distance_m,end");
            for episode in 0..episodes {
                let episode_seed = seed + episode as u64;
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(episode_seed ^ 0xabcdef);
                env.reset(episode_seed, &start).context("reset")?;
                loop {
                    let action = scripted_action(policy, env.observation(), &mut rng, &config);
                    let outcome = env.step(action)?;
                    if outcome.terminal || outcome.truncated {
                        break;
                    }
                }
                let stats = env.episode();
                println!(
                    "{episode},{episode_seed},{},{},{:.3},{:.2},{:.2},{}",
                    env.world().truth.name(),
                    stats.steps,
                    stats.return_sum,
                    100.0 * stats.coverage,
                    stats.distance_m,
                    stats.end.map_or("none", |e| e.as_str())
                );
            }
            let png = sim::render::render_png(&env.world().truth, Some(env.occupancy()), env.path(), scale);
            std::fs::write(&out, png).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {}", out.display());
        }
        Command::Render { map, seed, out, scale } => {
            let config = SimConfig::default();
            let truth = match sim::load_map_source(&config, &map, Path::new("."))? {
                MapSource::Fixed(world) => (*world.truth).clone(),
                MapSource::Procedural { config, resolution_m } => sim::maps::procedural(&config, resolution_m, seed)?,
            };
            std::fs::write(&out, sim::render::render_png(&truth, None, &[], scale))
                .with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({} x {} cells)", out.display(), truth.width(), truth.height());
        }
        Command::ExportMaps { dir, heldout, seed, resolution, config } => {
            let (config, _) = load_config(config.as_deref())?;
            let resolution_m = resolution.unwrap_or(config.world.resolution_m);
            if !(resolution_m.is_finite() && resolution_m > 0.0) {
                bail!("--resolution must be a positive number of metres, got {resolution_m}");
            }
            if let Some(count) = heldout.filter(|&n| n > HELDOUT_EXPORT_MAX) {
                bail!("--heldout {count}: at most {HELDOUT_EXPORT_MAX} rooms per export");
            }
            std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
            let maps: Vec<(String, sim::grid::GroundTruth)> = match heldout {
                None => sim::maps::BUILTIN_MAPS
                    .iter()
                    .map(|name| Ok((name.to_string(), sim::maps::builtin(name, resolution_m).expect("built-in")?)))
                    .collect::<Result<_>>()?,
                Some(count) => (0..count)
                    .map(|i| {
                        let room_seed = sim::seed::held_out_seed(seed, i as u64);
                        let truth = sim::maps::procedural(&config.world.procedural, resolution_m, room_seed)
                            .with_context(|| format!("held-out room {i} (seed {room_seed})"))?;
                        Ok((format!("heldout-{i}"), truth))
                    })
                    .collect::<Result<_>>()?,
            };
            for (stem, truth) in &maps {
                let path = sim::ros_map::save_ros_map(truth, &dir, stem)?;
                println!(
                    "wrote {} ({} x {} cells of {} m)",
                    path.display(),
                    truth.width(),
                    truth.height(),
                    resolution_m
                );
            }
        }
        Command::CheckMap { file, resolution } => {
            let truth = sim::ros_map::load_ros_map(&file)?;
            let describe = |truth: &sim::grid::GroundTruth| {
                format!(
                    "{} x {} cells of {} m, origin ({}, {}), {} free cells ({:.2} m^2), largest free region {} cells",
                    truth.width(),
                    truth.height(),
                    truth.resolution_m(),
                    truth.origin_m().x,
                    truth.origin_m().y,
                    truth.free_cell_count(),
                    truth.free_cell_count() as f64 * truth.resolution_m().powi(2),
                    truth.component_cells(truth.largest_component())
                )
            };
            println!("{}: {}", file.display(), describe(&truth));
            if let Some(r) = resolution {
                let resampled = sim::load_ros_map_at(&file, r)?;
                println!("{}: loaded at {r} m: {}", file.display(), describe(&resampled));
            }
        }
    }
    Ok(())
}
