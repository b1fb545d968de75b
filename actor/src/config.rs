//! The actor's view of the run file: `[run]`, `[actor]`, `[replay]` (service sizes), `[agent]`,
//! `[noise]` and the simulator sections, checked against each other.

use anyhow::{bail, Result};
use ddpg::{AgentConfig, NoiseConfig};
use proto::runfile::RunFile;
use proto::sections::{ActorSection, ReplaySection, RunSection};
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

/// Checks that the agent's observation and action bounds are the simulator's.
pub fn check_agent_matches_sim(file: &str, agent: &AgentConfig, sim: &SimConfig) -> Result<()> {
    let dim = sim.observation_dim();
    if agent.obs_dim != dim {
        bail!(
            "{file}: agent.obs_dim ({}) must equal the observation size ({dim}: laser.beams {} + {} [observation] features)",
            agent.obs_dim,
            sim.laser.beams,
            dim - sim.laser.beams as usize
        );
    }
    let agent_bounds = [agent.v_min_m_per_s, agent.v_max_m_per_s, agent.w_max_rad_per_s];
    for ((agent_field, expected, from), a) in sim.policy_bound_rules().into_iter().zip(agent_bounds) {
        if (a as f64 - expected).abs() > 1e-6 {
            bail!("{file}: {agent_field} ({a}) must equal {from} ({expected})");
        }
    }
    if agent.action_dim != 2 {
        bail!("{file}: agent.action_dim ({}) must be 2 (v, w)", agent.action_dim);
    }
    Ok(())
}

impl ActorConfig {
    /// Loads and checks the run file for actor `actor_id`.
    pub fn load(path: &Path, overrides: &[String], actor_id: u32) -> Result<Self> {
        let file = RunFile::load(path, overrides)?;
        let run: RunSection = file.section("run")?;
        run.validate().map_err(|e| file.invalid(e))?;
        let actor: ActorSection = file.section("actor")?;
        actor.validate().map_err(|e| file.invalid(e))?;
        let replay: ReplaySection = file.section("replay")?;
        replay.validate().map_err(|e| file.invalid(e))?;
        let agent: AgentConfig = file.section("agent")?;
        agent.validate().map_err(|e| anyhow::anyhow!("{}: {e}", file.file))?;
        let noise: NoiseConfig = file.section("noise")?;
        noise.validate().map_err(|e| anyhow::anyhow!("{}: {e}", file.file))?;
        let sim = SimConfig::from_toml_str(&file.to_toml(), &file.file, proto::sections::ALL_SECTIONS)?;
        check_agent_matches_sim(&file.file, &agent, &sim)?;
        if actor_id >= run.actors_max {
            bail!("{}: actor id {actor_id} must be below run.actors_max ({})", file.file, run.actors_max);
        }
        actor.metrics_address_for(actor_id).map_err(|e| file.invalid(e))?;
        let base_dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        Ok(Self { actor_id, run, actor, replay, agent, noise, sim, base_dir })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(sets: &[&str]) -> Result<ActorConfig> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        ActorConfig::load(&path, &sets, 0)
    }

    #[test]
    fn the_agent_bounds_must_be_the_policys_bounds() {
        load(&[]).expect("the default config");
        let error = load(&["robot.v_max_mps=0.3"]).unwrap_err().to_string();
        assert!(error.contains("agent.v_max_m_per_s (0.4) must equal robot.v_max_mps (0.3)"), "{error}");
        // A residual policy outputs a correction of either sign, scaled by residual_scale.
        let error = load(&["robot.residual_follower=true"]).unwrap_err().to_string();
        assert!(error.contains("agent.v_min_m_per_s (0)") && error.contains("robot.residual_follower"), "{error}");
        load(&["robot.residual_follower=true", "agent.v_min_m_per_s=-0.4"]).expect("a full-range correction");
        let half = ["robot.residual_follower=true", "robot.residual_scale=0.5", "agent.v_min_m_per_s=-0.2"];
        let error = load(&half).unwrap_err().to_string();
        assert!(error.contains("agent.v_max_m_per_s (0.4)") && error.contains("(0.2)"), "{error}");
    }
}
