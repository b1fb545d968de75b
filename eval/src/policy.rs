//! A learned policy as an [`Explorer`]: the actor network of a learner checkpoint, run without
//! exploration noise on the env's observation.

use anyhow::{bail, Context, Result};
use ddpg::Agent;
use std::path::{Path, PathBuf};

/// The deterministic policy mu(s) of a checkpoint (shared with the learner's validation).
pub use learner::validate::PolicyController as LearnedPolicy;

/// A checkpoint and the run configuration it was trained with.
#[derive(Debug, Clone)]
pub struct LoadedRun {
    /// The run file (with the run's overrides applied), as TOML text.
    pub resolved_toml: String,
    /// The file the configuration came from.
    pub config_file: PathBuf,
    /// The checkpoint read.
    pub checkpoint: PathBuf,
    /// The policy.
    pub policy: LearnedPolicy,
}

/// Loads a learner checkpoint (`checkpoint`, else the best validated one under `<run_dir>/best`,
/// else the newest under `<run_dir>/checkpoints`) with the
/// configuration of its run: `config` if given, else `<run_dir>/learner-config.toml` (the resolved
/// file the learner wrote), else the folder above the checkpoint's.
pub fn load(
    run_dir: Option<&Path>,
    checkpoint: Option<&Path>,
    config: Option<&Path>,
    overrides: &[String],
) -> Result<LoadedRun> {
    let (checkpoint_path, checkpoint) = match (checkpoint, run_dir) {
        (Some(path), _) => (path.to_path_buf(), learner::checkpoint::read_checkpoint(path)?),
        (None, Some(dir)) if dir.join("best").is_dir() => {
            learner::checkpoint::read_newest_checkpoint(&dir.join("best"))?
        }
        (None, Some(dir)) => learner::checkpoint::read_newest_checkpoint(&dir.join("checkpoints"))?,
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
    let config = learner::LearnerConfig::load(&config_file, overrides)?;
    let (agent, noise, resolved_toml) = (config.agent, config.noise, config.resolved_toml);
    let agent = Agent::from_checkpoint_bytes(&agent, &noise, &checkpoint.agent).with_context(|| {
        format!("checkpoint {} does not match {}", checkpoint_path.display(), config_file.display())
    })?;
    Ok(LoadedRun {
        resolved_toml,
        config_file,
        checkpoint: checkpoint_path,
        policy: LearnedPolicy::new(agent.policy()),
    })
}
