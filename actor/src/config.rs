//! The actor's view of the run file: the whole file loaded and checked by [`run::RunConfig`]
//! (`[run]`, `[actor]`, `[replay]` for the service sizes, `[agent]`, `[noise]`, the simulator
//! sections), then this actor's own rules: its id and its metrics port.

use ddpg::{AgentConfig, NoiseConfig};
use proto::sections::{ActorSection, ReplaySection, RunSection};
use run::{ConfigError, RunConfig};
use sim::config::SimConfig;
use std::path::{Path, PathBuf};

/// Everything one actor process needs.
#[derive(Debug, Clone)]
pub struct ActorConfig {
    /// This actor's id (0-based), unique in the run.
    pub actor_id: u32,
    /// `[run]`.
    pub run: RunSection,
    /// `[actor]`.
    pub actor: ActorSection,
    /// `[replay]` (for the shared-memory service sizes).
    pub replay: ReplaySection,
    /// `[agent]`.
    pub agent: AgentConfig,
    /// `[noise]`.
    pub noise: NoiseConfig,
    /// The simulator sections.
    pub sim: SimConfig,
    /// Folder that relative map paths are resolved against (the config file's).
    pub base_dir: PathBuf,
}

impl ActorConfig {
    /// Loads and checks the run file for actor `actor_id`.
    pub fn load(path: &Path, overrides: &[String], actor_id: u32) -> Result<Self, ConfigError> {
        let config = RunConfig::load(path, overrides)?;
        let error =
            |field: &str, message: String| ConfigError { file: config.file.clone(), field: field.into(), message };
        // The env steps (v, w) commands.
        if config.agent.action_dim != 2 {
            return Err(error(
                "agent.action_dim",
                format!("must be 2 (v, w) for the actor, got {}", config.agent.action_dim),
            ));
        }
        if actor_id >= config.run.actors_max {
            return Err(error(
                "run.actors_max",
                format!("is {}: actor id {actor_id} must be below it", config.run.actors_max),
            ));
        }
        config.actor.metrics_address_for(actor_id).map_err(|e| ConfigError::section(&config.file, e))?;
        let base_dir = config.base_dir();
        let RunConfig { run, actor, replay, agent, noise, sim, .. } = config;
        Ok(Self { actor_id, run, actor, replay, agent, noise, sim, base_dir })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(sets: &[&str], actor_id: u32) -> Result<ActorConfig, ConfigError> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        ActorConfig::load(&path, &sets, actor_id)
    }

    #[test]
    fn the_agent_bounds_must_be_the_policys_bounds() {
        load(&[], 0).expect("the default config");
        let error = load(&["robot.v_max_mps=0.3"], 0).unwrap_err().to_string();
        assert!(
            error.ends_with("default.toml: agent.v_max_m_per_s: must equal robot.v_max_mps (0.3), got 0.4"),
            "{error}"
        );
        let error = load(&["agent.action_dim=1", "agent.guide_weight=0", "agent.guide_q_filter=false"], 0)
            .unwrap_err()
            .to_string();
        assert!(error.contains("agent.action_dim: must be 2 (v, w)"), "{error}");
    }

    #[test]
    fn the_actor_id_and_its_metrics_port_are_checked() {
        let error = load(&["run.actors_max=2"], 2).unwrap_err().to_string();
        assert!(error.contains("run.actors_max: is 2: actor id 2 must be below it"), "{error}");
        let error = load(&["actor.metrics_address=\"127.0.0.1:65535\""], 1).unwrap_err().to_string();
        assert!(error.contains("actor.metrics_address: port 65535 + actor id 1 passes 65535"), "{error}");
    }
}
