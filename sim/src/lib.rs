//! The exploration world of the paper (docs/paper.md): ground-truth maps (built-in, ROS
//! map_server files, procedural), a differential-drive robot with a 50-beam laser, the
//! occupancy map it builds, the occupancy reward of Eq. 9 and the episode rules.
//!
//! The core (`grid`, `robot`, `laser`, `occupancy`, `plan`, `follow`, `reward`, `env`, `explore`,
//! `maps`, `render`) does no I/O and is deterministic given a seed; `ros_map` and
//! [`load_map_source`] read files. A step allocates nothing. The modules depend on each other
//! without circles: `env` on `follow`, `plan`, `reward` and the world below them; `explore` on
//! `env`.
//!
//! ```
//! use sim::{config::SimConfig, env::{Env, Start}, maps};
//! let config = SimConfig::default();
//! let truth = maps::builtin("simple", config.world.resolution_m).unwrap().unwrap();
//! let mut env = Env::with_map(&config, truth);
//! env.reset(7, &Start::Random).unwrap();
//! let outcome = env.step([0.4, 0.0]).unwrap();
//! assert!(outcome.info.coverage > 0.0);
//! ```

pub mod config;
pub mod env;
pub mod explore;
pub mod follow;
pub mod grid;
pub mod laser;
pub mod maps;
pub mod occupancy;
pub mod plan;
pub mod render;
pub mod reward;
pub mod robot;
pub mod ros_map;
pub mod seed;

use std::path::{Path, PathBuf};

/// Episode seeds with this bit set are reserved for evaluation on held-out procedural maps:
/// training seeds always have it clear (see [`seed`]).
pub use seed::HELD_OUT_SEED_BIT;

/// Errors resolving `[world] map` to a map source.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// A built-in map failed to build (a resolution that leaves no free cell, say).
    #[error("built-in map `{name}`: {source}")]
    Builtin { name: String, source: grid::GridError },
    /// The map file is bad.
    #[error(transparent)]
    File(#[from] ros_map::MapFileError),
    /// The procedural generator failed.
    #[error("procedural map: {0}")]
    Procedural(grid::GridError),
    /// The name is neither built-in nor a YAML path.
    #[error("world.map = \"{0}\": expected simple, obstacles, procedural or a path to a ROS map .yaml file")]
    Unknown(String),
}

/// Resolves a map name (`simple`, `obstacles`, `procedural`, or a ROS YAML path, relative to
/// `base_dir`) to a map source for a robot of the configured radius.
///
/// Every map runs at `world.resolution_m`, the cell size the policy was trained at: a ROS map
/// file of another cell size is resampled onto that grid at load ([`load_ros_map_at`]).
pub fn load_map_source(config: &config::SimConfig, name: &str, base_dir: &Path) -> Result<env::MapSource, WorldError> {
    let radius_m = config.robot.radius_m;
    if name == "procedural" {
        // Build one now so a bad generator setting fails at start-up, not in the first episode.
        maps::procedural(&config.world.procedural, config.world.resolution_m, 0).map_err(WorldError::Procedural)?;
        return Ok(env::MapSource::Procedural {
            config: config.world.procedural.clone(),
            resolution_m: config.world.resolution_m,
        });
    }
    if let Some(built) = maps::builtin(name, config.world.resolution_m) {
        let truth = built.map_err(|source| WorldError::Builtin { name: name.into(), source })?;
        return Ok(env::MapSource::Fixed(env::World::new(truth, radius_m)));
    }
    if name.ends_with(".yaml") || name.ends_with(".yml") {
        let path = PathBuf::from(name);
        let path = if path.is_absolute() { path } else { base_dir.join(path) };
        let truth = load_ros_map_at(&path, config.world.resolution_m)?;
        return Ok(env::MapSource::Fixed(env::World::new(truth, radius_m)));
    }
    Err(WorldError::Unknown(name.into()))
}

/// Loads a ROS map file onto cells of `resolution_m`: as it is when its own resolution matches
/// (within a millionth, bit for bit), else resampled by [`grid::GroundTruth::resampled`] (a new
/// cell is occupied when any file cell under it is occupied or unknown; the origin is kept).
pub fn load_ros_map_at(path: &Path, resolution_m: f64) -> Result<grid::GroundTruth, ros_map::MapFileError> {
    let truth = ros_map::load_ros_map(path)?;
    if (truth.resolution_m() - resolution_m).abs() <= 1e-6 * resolution_m {
        return Ok(truth);
    }
    truth.resampled(resolution_m).map_err(|source| ros_map::MapFileError::Grid { file: path.into(), source })
}
