//! The whole run file, loaded and checked once: the simulator's sections ([`SimConfig`]),
//! ddpg's `[agent]` and `[noise]`, proto's `[run]`, `[actor]`, `[replay]` and `[learner]`, the
//! fields that were removed ([`REMOVED_FIELDS`]) and the one agent-versus-simulator check
//! ([`check_agent_matches_sim`]). Every error is one [`ConfigError`], displayed as
//! `<file>: <field>: <message>`, whichever crate's rule it broke.

use std::path::{Path, PathBuf};

use ddpg::{AgentConfig, NoiseConfig};
use proto::runfile::{RunFile, RunFileError};
use proto::sections::{ActorSection, LearnerSection, ReplaySection, RunSection, SectionError, ALL_SECTIONS};
use sim::config::SimConfig;
use sim::explore::FeatureGuide;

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

impl ConfigError {
    fn new(file: &str, field: &str, message: String) -> Self {
        Self { file: file.into(), field: field.into(), message }
    }

    /// A proto section's bound, in `file`.
    pub fn section(file: &str, error: SectionError) -> Self {
        Self { file: file.into(), field: error.field, message: error.message }
    }

    /// A ddpg section's bound, in `file`.
    pub fn ddpg(file: &str, error: ddpg::ConfigError) -> Self {
        Self::new(file, error.field, format!("must be {}, got {}", error.allowed, error.got))
    }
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

/// Fields of the process and ddpg sections that were removed: a run file that still names one
/// is refused with [`REMOVED_MESSAGE`] (not a bare "unknown field"). The simulator's removed
/// fields are `sim::config`'s to refuse.
pub const REMOVED_FIELDS: &[&str] = &[
    // Scoring each validation round's mean of the newest N actors: measured, not kept (1 = off).
    "learner.validate_average_rounds",
    // A floor under the exploration noise's sigma: tried, not kept.
    "noise.sigma_min",
    // The behaviour-cloning weight's decay to 0: tried, not kept.
    "agent.guide_decay_updates",
];

/// Fields replaced by others: (old, what to write instead). Named in the error, so an old run
/// file says what to change.
pub const RENAMED_FIELDS: &[(&str, &str)] = &[
    ("run.replay_address", "run.replay_addresses, a list of host:port (one per replay shard)"),
    ("learner.validate_every_s", "learner.validate_every_updates (rounds follow the updates, not the clock)"),
];

/// The message of a removed field.
pub const REMOVED_MESSAGE: &str = "this option was removed; delete it from the config";

/// Refuses a run file (overrides applied) that names a field of [`REMOVED_FIELDS`].
pub fn check_removed_fields(run_file: &RunFile) -> Result<(), ConfigError> {
    for dotted in REMOVED_FIELDS {
        let (section, field) = dotted.split_once('.').expect("section.field");
        if run_file.table.get(section).and_then(|s| s.get(field)).is_some() {
            return Err(ConfigError::new(&run_file.file, dotted, REMOVED_MESSAGE.into()));
        }
    }
    for (dotted, instead) in RENAMED_FIELDS {
        let (section, field) = dotted.split_once('.').expect("section.field");
        if run_file.table.get(section).and_then(|s| s.get(field)).is_some() {
            return Err(ConfigError::new(&run_file.file, dotted, format!("replaced: use {instead}")));
        }
    }
    Ok(())
}

/// The whole run file, every section checked and the agent checked against the simulator.
#[derive(Debug, Clone, PartialEq)]
pub struct RunConfig {
    /// The run file's name (for errors and logs).
    pub file: String,
    /// The run file with overrides applied, as TOML text (the learner writes it to the run
    /// directory as `learner-config.toml`).
    pub resolved_toml: String,
    /// `[run]`.
    pub run: RunSection,
    /// `[actor]`.
    pub actor: ActorSection,
    /// `[replay]`.
    pub replay: ReplaySection,
    /// `[learner]`.
    pub learner: LearnerSection,
    /// `[agent]`.
    pub agent: AgentConfig,
    /// `[noise]` (part of the checkpoint's config hash).
    pub noise: NoiseConfig,
    /// The simulator sections.
    pub sim: SimConfig,
    /// Reads guide actions for the behaviour-cloning term off the observations' frontier
    /// features: `Some` when `agent.guide_weight` is above 0.
    pub guide: Option<FeatureGuide>,
}

impl RunConfig {
    /// Reads `path`, applies `overrides` (`section.field=value`) and checks everything.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_run_file(&RunFile::load(path, overrides)?)
    }

    /// Parses TOML text (`file` names it in errors) and checks everything.
    pub fn parse(text: &str, file: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_run_file(&RunFile::parse(text, file, overrides)?)
    }

    /// Deserialises and checks every section of a parsed run file.
    pub fn from_run_file(run_file: &RunFile) -> Result<Self, ConfigError> {
        let file = run_file.file.as_str();
        check_removed_fields(run_file)?;
        let section = |e| ConfigError::section(file, e);
        let run: RunSection = run_file.section("run")?;
        run.validate().map_err(section)?;
        let actor: ActorSection = run_file.section("actor")?;
        actor.validate().map_err(section)?;
        let learner: LearnerSection = run_file.section("learner")?;
        learner.validate().map_err(section)?;
        let replay: ReplaySection = run_file.section("replay")?;
        replay.validate().map_err(section)?;
        let agent: AgentConfig = run_file.section("agent")?;
        agent.validate().map_err(|e| ConfigError::ddpg(file, e))?;
        let noise: NoiseConfig = run_file.section("noise")?;
        noise.validate().map_err(|e| ConfigError::ddpg(file, e))?;
        let resolved_toml = run_file.to_toml();
        let sim = SimConfig::from_toml_str(&resolved_toml, file, ALL_SECTIONS)?;
        let guide = check_agent_matches_sim(&agent, &sim, file)?;
        Ok(Self { file: file.into(), resolved_toml, run, actor, replay, learner, agent, noise, sim, guide })
    }

    /// The folder relative paths of the run file (map files) are resolved against: the file's.
    pub fn base_dir(&self) -> PathBuf {
        Path::new(&self.file).parent().unwrap_or(Path::new(".")).to_path_buf()
    }
}

/// The simulator sections of the run file at `path` with `overrides`, the other sections left
/// unread (beyond [`REMOVED_FIELDS`]): for runs without an agent, such as `eval`'s baselines.
pub fn load_sim(path: &Path, overrides: &[String]) -> Result<SimConfig, ConfigError> {
    let run_file = RunFile::load(path, overrides)?;
    check_removed_fields(&run_file)?;
    Ok(SimConfig::from_toml_str(&run_file.to_toml(), &run_file.file, ALL_SECTIONS)?)
}

/// Checks that `[agent]` describes the simulator's robot: `obs_dim` equals the observation size,
/// the action bounds equal the robot's velocity bounds (`w` only with `agent.action_dim` = 2),
/// and a guide weight above 0 has the frontier features to read guide actions from (returned).
/// The error names the agent's field and the simulator's.
pub fn check_agent_matches_sim(
    agent: &AgentConfig,
    sim: &SimConfig,
    file: &str,
) -> Result<Option<FeatureGuide>, ConfigError> {
    let error = |field: &str, message: String| ConfigError::new(file, field, message);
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
    let r = &sim.robot;
    let bounds = [
        ("agent.v_min_m_per_s", agent.v_min_m_per_s, "robot.v_min_mps", r.v_min_mps),
        ("agent.v_max_m_per_s", agent.v_max_m_per_s, "robot.v_max_mps", r.v_max_mps),
        ("agent.w_max_rad_per_s", agent.w_max_rad_per_s, "robot.w_max_radps", r.w_max_radps),
    ];
    let checked = if agent.action_dim == 2 { 3 } else { 2 };
    for (agent_field, agent_value, sim_field, sim_value) in bounds.into_iter().take(checked) {
        if agent_value != sim_value as f32 {
            return Err(error(agent_field, format!("must equal {sim_field} ({sim_value}), got {agent_value}")));
        }
    }
    if agent.guide_weight <= 0.0 {
        return Ok(None);
    }
    let refuse = |why: &str| error("agent.guide_weight", format!("is {}, but {why}", agent.guide_weight));
    if agent.action_dim != 2 {
        return Err(refuse("guide actions are (v, w): needs agent.action_dim = 2"));
    }
    let why =
        "the guide actions come from the frontier features: set observation.frontier = true or agent.guide_weight = 0";
    Ok(Some(FeatureGuide::new(sim).ok_or_else(|| refuse(why))?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_removed_field_is_named_with_what_to_do() {
        let tiny = "[laser]\nbeams = 4\n[agent]\nobs_dim = 4\n";
        RunConfig::parse(tiny, "run.toml", &[]).expect("the tiny config");
        let expected = |dotted: &str| format!("run.toml: {dotted}: this option was removed; delete it from the config");
        for dotted in REMOVED_FIELDS {
            let error = RunConfig::parse(tiny, "run.toml", &[format!("{dotted}=1")]).unwrap_err().to_string();
            assert_eq!(error, expected(dotted));
        }
        let text = format!("{tiny}[learner]\nvalidate_average_rounds = 1\n");
        let error = RunConfig::parse(&text, "run.toml", &[]).unwrap_err().to_string();
        assert_eq!(error, expected("learner.validate_average_rounds"));
        // Runs without an agent (eval's baselines) are refused the same way.
        let dir = std::env::temp_dir().join(format!("run-removed-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.toml");
        std::fs::write(&path, &text).unwrap();
        let error = load_sim(&path, &[]).unwrap_err();
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(error.field, "learner.validate_average_rounds");
    }

    #[test]
    fn every_section_reports_file_field_message() {
        let tiny = "[laser]\nbeams = 4\n[agent]\nobs_dim = 4\n";
        let error = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            RunConfig::parse(tiny, "run.toml", &sets).map(|_| ()).unwrap_err().to_string()
        };
        assert_eq!(error(&["run.actors_max=0"]), "run.toml: run.actors_max: must be in [1, 256], got 0");
        assert!(error(&["actor.envs=0"]).starts_with("run.toml: actor.envs: "));
        assert!(error(&["replay.capacity=5"]).starts_with("run.toml: replay.capacity: "));
        assert!(error(&["learner.episode_budget=0"]).starts_with("run.toml: learner.episode_budget: "));
        assert!(error(&["agent.tau=2.0"]).starts_with("run.toml: agent.tau: must be "));
        assert!(error(&["noise.sigma=-1"]).starts_with("run.toml: noise.sigma: "));
        assert!(error(&["laser.beams=0"]).starts_with("run.toml: laser.beams"));
        assert_eq!(
            error(&["robot.v_max_mps=0.3"]),
            "run.toml: agent.v_max_m_per_s: must equal robot.v_max_mps (0.3), got 0.4"
        );
        assert!(error(&["bogus.x=1"]).starts_with("run.toml: bogus: unknown section"));
    }
}
