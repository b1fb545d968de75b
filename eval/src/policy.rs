//! A learned policy as an [`Explorer`]: the actor network of a learner checkpoint, run without
//! exploration noise on the env's observation.

use anyhow::{bail, Context, Result};
use ddpg::burn::module::Module;
use ddpg::{average_modules, Agent, Policy};
use run::RunConfig;
use std::path::{Path, PathBuf};

/// The deterministic policy mu(s) of a checkpoint (shared with the learner's validation).
pub use run::PolicyController as LearnedPolicy;

/// A checkpoint and the run configuration it was trained with.
#[derive(Debug, Clone)]
pub struct LoadedRun {
    /// The run file (with the run's overrides applied), checked.
    pub config: RunConfig,
    /// The file the configuration came from.
    pub config_file: PathBuf,
    /// The checkpoint read.
    pub checkpoint: PathBuf,
    /// The policy.
    pub policy: LearnedPolicy,
}

/// Loads a learner checkpoint (the first of `checkpoints`, else the run's policy picked by the
/// final selection under `<run_dir>/final` (`learner.final_select_episodes`), else its
/// end-of-training mean policy under `<run_dir>/average` (`learner.final_average_rounds`; absent
/// when it validated worse than the best round by `learner.final_average_margin`), else the best validated one
/// under `<run_dir>/best`, else the newest under `<run_dir>/checkpoints`) with the configuration of its
/// run: `config` if given, else `<run_dir>/learner-config.toml` (the resolved file the learner
/// wrote), else the folder above the checkpoint's. With several `checkpoints` (of one run), the
/// policy holds the mean of their actor weights ([`ddpg::average_modules`]).
pub fn load(
    run_dir: Option<&Path>,
    checkpoints: &[PathBuf],
    config: Option<&Path>,
    overrides: &[String],
) -> Result<LoadedRun> {
    let (checkpoint_path, checkpoint) = match (checkpoints.first(), run_dir) {
        (Some(path), _) => (path.clone(), run::checkpoint::read_checkpoint(path)?),
        (None, Some(dir)) if dir.join("final").is_dir() => run::checkpoint::read_newest_checkpoint(&dir.join("final"))?,
        (None, Some(dir)) if dir.join("average").is_dir() => {
            run::checkpoint::read_newest_checkpoint(&dir.join("average"))?
        }
        (None, Some(dir)) if dir.join("best").is_dir() => run::checkpoint::read_newest_checkpoint(&dir.join("best"))?,
        (None, Some(dir)) => run::checkpoint::read_newest_checkpoint(&dir.join("checkpoints"))?,
        (None, None) => bail!("a learned policy needs --run <dir> or --checkpoint <file>"),
    };
    let guessed_dir = run_dir
        .map(Path::to_path_buf)
        .or_else(|| checkpoint_path.parent().and_then(Path::parent).map(Path::to_path_buf));
    let config_file = match (config, &guessed_dir) {
        (Some(c), _) => c.to_path_buf(),
        (None, Some(dir)) if dir.join("learner-config.toml").is_file() => dir.join("learner-config.toml"),
        _ => {
            bail!("no configuration for checkpoint {}: pass --config (the run's TOML file)", checkpoint_path.display())
        }
    };
    // The learner's own loading: every section checked, the agent against the simulator.
    let config = RunConfig::load(&config_file, overrides)?;
    let decode = |path: &Path, bytes: &[u8]| {
        Agent::from_checkpoint_bytes(&config.agent, &config.noise, bytes)
            .with_context(|| format!("checkpoint {} does not match {}", path.display(), config_file.display()))
    };
    let agent = decode(&checkpoint_path, &checkpoint.agent)?;
    let (mut actors, mut version) = (vec![agent.actor().valid()], agent.update_count());
    for path in checkpoints.iter().skip(1) {
        let other = decode(path, &run::checkpoint::read_checkpoint(path)?.agent)?;
        actors.push(other.actor().valid());
        version = version.max(other.update_count());
    }
    let mean = average_modules(&actors).expect("one actor at least");
    let policy = Policy::from_actor(&config.agent, &mean, version);
    Ok(LoadedRun { config, config_file, checkpoint: checkpoint_path, policy: LearnedPolicy::new(policy) })
}
