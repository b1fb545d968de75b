//! The learner's view of the run file: `[run]`, `[learner]`, `[replay]` (for the prefetch bound),
//! `[agent]` and `[noise]`, plus the simulator's sections, read only to check that the agent's
//! observation length and action bounds are the simulator's.

use std::path::Path;

use ddpg::{AgentConfig, NoiseConfig};
use proto::runfile::{RunFile, RunFileError};
use proto::sections::{LearnerSection, ReplaySection, RunSection, ALL_SECTIONS};
use sim::config::SimConfig;

/// A bad config: the file, the dotted field and what is wrong. Displays as
/// `<file>: <field>: <message>`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {message}")]
pub struct ConfigError {
    /// The run file.
    pub file: String,
    /// Section or dotted field.
    pub field: String,
    /// What is wrong, with the allowed range or the value it must match.
    pub message: String,
}

impl From<RunFileError> for ConfigError {
    fn from(error: RunFileError) -> Self {
        Self { file: error.file, field: error.field, message: error.message }
    }
}

impl From<sim::config::ConfigError> for ConfigError {
    fn from(error: sim::config::ConfigError) -> Self {
        Self { file: error.file, field: error.field, message: error.message }
    }
}

/// Everything the learner process reads from the run file, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerConfig {
    /// The run file's name (for errors and logs).
    pub file: String,
    /// The run file with overrides applied, as TOML text (written to the run directory).
    pub resolved_toml: String,
    /// `[run]`.
    pub run: RunSection,
    /// `[learner]`.
    pub learner: LearnerSection,
    /// `[replay]`: the learner uses `prefetch_max` as its prefetch request and queue bound.
    pub replay: ReplaySection,
    /// `[agent]`.
    pub agent: AgentConfig,
    /// `[noise]` (part of the checkpoint's config hash).
    pub noise: NoiseConfig,
    /// Reads guide actions for the behaviour-cloning term off the observations' frontier
    /// features: `Some` when `agent.guide_weight` is above 0.
    pub guide: Option<sim::explore::FeatureGuide>,
}

impl LearnerConfig {
    /// Reads `path`, applies `overrides` (`section.field=value`) and checks everything.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_run_file(&RunFile::load(path, overrides)?)
    }

    /// Parses TOML text (`file` names it in errors) and checks everything.
    pub fn parse(text: &str, file: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_run_file(&RunFile::parse(text, file, overrides)?)
    }

    /// Deserialises and checks the learner's sections of a parsed run file.
    pub fn from_run_file(run_file: &RunFile) -> Result<Self, ConfigError> {
        let run: RunSection = run_file.section("run")?;
        run.validate().map_err(|e| run_file.invalid(e))?;
        let learner: LearnerSection = run_file.section("learner")?;
        learner.validate().map_err(|e| run_file.invalid(e))?;
        let replay: ReplaySection = run_file.section("replay")?;
        replay.validate().map_err(|e| run_file.invalid(e))?;
        let ddpg_error = |e: ddpg::ConfigError| ConfigError {
            file: run_file.file.clone(),
            field: e.field.to_string(),
            message: format!("must be {}, got {}", e.allowed, e.got),
        };
        let agent: AgentConfig = run_file.section("agent")?;
        agent.validate().map_err(ddpg_error)?;
        let noise: NoiseConfig = run_file.section("noise")?;
        noise.validate().map_err(ddpg_error)?;
        let resolved_toml = run_file.to_toml();
        let sim = SimConfig::from_toml_str(&resolved_toml, &run_file.file, ALL_SECTIONS)?;
        check_agent_matches_sim(&agent, &sim, &run_file.file)?;
        let guide = if agent.guide_weight > 0.0 {
            let refuse = |why: &str| ConfigError {
                file: run_file.file.clone(),
                field: "agent.guide_weight".into(),
                message: format!("is {}, but {why}", agent.guide_weight),
            };
            if agent.action_dim != 2 {
                return Err(refuse("guide actions are (v, w): needs agent.action_dim = 2"));
            }
            let why = "the guide actions come from the frontier features: set observation.frontier = true or agent.guide_weight = 0";
            Some(sim::explore::FeatureGuide::new(&sim).ok_or_else(|| refuse(why))?)
        } else {
            None
        };
        Ok(Self { file: run_file.file.clone(), resolved_toml, run, learner, replay, agent, noise, guide })
    }
}

/// Checks that `[agent]` describes the simulator's robot: `obs_dim` equals the observation size, and the
/// action bounds equal the robot's velocity bounds. The error names both fields.
pub fn check_agent_matches_sim(agent: &AgentConfig, sim: &SimConfig, file: &str) -> Result<(), ConfigError> {
    let error = |field: &str, message: String| ConfigError { file: file.into(), field: field.into(), message };
    if agent.obs_dim != sim.observation_dim() {
        return Err(error(
            "agent.obs_dim",
            format!(
                "must equal the observation size {} (laser.beams {} + observation features), got {}",
                sim.observation_dim(),
                sim.laser.beams,
                agent.obs_dim
            ),
        ));
    }
    // The simulator's bounds are f64, the agent's f32: compare in f32, the agent's precision.
    let agent_bounds = [agent.v_min_m_per_s, agent.v_max_m_per_s, agent.w_max_rad_per_s];
    let checked = if agent.action_dim == 2 { 3 } else { 2 };
    for ((agent_field, sim_value, from), agent_value) in
        sim.policy_bound_rules().into_iter().zip(agent_bounds).take(checked)
    {
        if agent_value != sim_value as f32 {
            return Err(error(agent_field, format!("must equal {from} ({sim_value}), got {agent_value}")));
        }
    }
    Ok(())
}
