//! Simulator configuration: one serde struct per section of the TOML file, defaults from the
//! paper (docs/paper.md), every field with its unit, and range checks that name the file,
//! the field and the allowed range.
//!
//! The run's TOML file is shared by every process; the simulator owns the sections
//! `[world]`, `[robot]`, `[laser]`, `[occupancy]`, `[reward]` and `[episode]`. Other crates own the
//! other sections and pass their names to [`SimConfig::from_toml_str`], so a misspelt section is
//! still rejected.

use serde::{Deserialize, Serialize};

/// Names of the top-level sections the simulator reads.
pub const SIM_SECTIONS: &[&str] = &["world", "robot", "laser", "occupancy", "reward", "episode", "observation"];

/// Fields that were options once and have been removed (dotted names): a config that still
/// sets one is rejected with an error that names it, rather than as an unknown field.
pub const REMOVED_FIELDS: &[&str] = &[
    "robot.residual_follower",
    "robot.residual_scale",
    "robot.turn_slows",
    "reward.range_term",
    "reward.heading_penalty",
    "reward.clearance_from",
    "observation.frontier_sectors",
];

/// Observation entries added by `observation.frontier`.
pub const FRONTIER_FEATURES: usize = 3;
/// The frontier features when there is no frontier left to go to: bearing 0 (sin 0, cos 1) and
/// the longest distance.
pub const NO_FRONTIER_FEATURES: [f32; FRONTIER_FEATURES] = [0.0, 1.0, 1.0];
/// Observation entries added by `observation.previous_action`.
pub const PREVIOUS_ACTION_FEATURES: usize = 2;

/// A configuration error: which file, which field, and what is wrong (with the allowed range).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {message}")]
pub struct ConfigError {
    /// The file the configuration came from (or `<string>`).
    pub file: String,
    /// The dotted field name, e.g. `robot.radius_m`.
    pub field: String,
    /// What is wrong, with the allowed range where there is one.
    pub message: String,
}

/// All simulator sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The ground-truth map.
    pub world: WorldConfig,
    /// The differential-drive robot.
    pub robot: RobotConfig,
    /// The laser range finder.
    pub laser: LaserConfig,
    /// The occupancy map the robot builds.
    pub occupancy: OccupancyConfig,
    /// The reward of paper Eq. 9.
    pub reward: RewardConfig,
    /// Episode rules.
    pub episode: EpisodeConfig,
    /// What the agent observes beyond the laser (off by default: the paper's 50 ranges).
    pub observation: ObservationConfig,
}

/// `[observation]`: features beyond the paper's beam ranges, derived from the robot's own map
/// (never the ground truth). Off by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    /// Append three frontier features after the ranges: sin and cos of the bearing (relative to
    /// the heading) of the point `lookahead_m` along the shortest path to the nearest frontier of
    /// the robot's map, and that path's length over `distance_scale_m`, clamped to 1 (with no
    /// reachable frontier: 0, 1, 1). See `plan.rs`.
    pub frontier: bool,
    /// Cell of the planning grid, metres (a whole number of map cells).
    pub planning_cell_m: f64,
    /// How far along the path the bearing looks, metres.
    pub lookahead_m: f64,
    /// Path length that maps to feature value 1, metres.
    pub distance_scale_m: f64,
    /// A frontier the robot stays within `planning_cell_m` of for this many steps without it
    /// clearing is dropped for the rest of the episode (steps).
    pub frontier_patience_steps: u32,
    /// A frontier whose path length has not shrunk by 5 cm for this many steps is dropped for the
    /// rest of the episode, as the frontier explorer drops a goal it makes no progress to
    /// (steps; 0 = never). Turning on the spot to face a frontier takes at most 8 steps at the
    /// default w_max.
    pub frontier_stall_steps: u32,
    /// A dropped frontier takes the planning cells within this many cells of it (Chebyshev)
    /// with it: 1 drops a 3 x 3 block, 2 a 5 x 5 block as the frontier explorer does.
    pub frontier_drop_radius_cells: u32,
    /// Which frontier the three features (and `reward.frontier_progress`) point at: `nearest`,
    /// the one with the shortest path, kept while no other is 1 m nearer (the nearest-frontier
    /// explorer's choice), or `gain`, the cluster with the most unobserved cells in laser range
    /// of its goal per metre of path plus `frontier_gain_offset_m`, chosen afresh every step
    /// (the `frontier-gain` explorer's choice; `Planner::gain_frontier`).
    pub frontier_goal: FrontierGoal,
    /// The gain choice's path-length offset, metres.
    pub frontier_gain_offset_m: f64,
    /// The gain choice chooses every this many steps and keeps its goal in between while it is
    /// a reachable frontier (1: every step, as the `frontier-gain` explorer does). Each choice
    /// searches the whole room; a kept goal needs only the search the nearest choice makes.
    pub frontier_gain_every_steps: u32,
    /// When the robot has not got 0.15 m from where it was for more than this many steps, the
    /// first 0.6 m of the features' path are closed for the episode and the frontier chosen
    /// again, as the frontier explorer closes a passage it does not fit through (steps; 0 =
    /// never). Turning on the spot to face a frontier takes at most 8 steps at the default w_max.
    pub frontier_close_still_steps: u32,
    /// Append the previous step's command after the other features: v / v_max and w / w_max,
    /// as commanded (clamped to the robot's limits, before the collision monitor), both 0 after
    /// a reset. A deterministic policy sees only the current scan; with its last turn it can
    /// keep turning one way instead of alternating around a heading.
    pub previous_action: bool,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self {
            frontier: false,
            planning_cell_m: 0.2,
            lookahead_m: 1.0,
            distance_scale_m: 10.0,
            frontier_patience_steps: 3,
            frontier_stall_steps: 0,
            frontier_drop_radius_cells: 1,
            frontier_goal: FrontierGoal::Nearest,
            frontier_gain_offset_m: 1.0,
            frontier_gain_every_steps: 1,
            frontier_close_still_steps: 0,
            previous_action: false,
        }
    }
}

/// `observation.frontier_goal`: how the frontier features choose their frontier.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrontierGoal {
    /// The nearest by path length, sticky (`Planner::nearest_frontier_sticky`).
    Nearest,
    /// The most unobserved cells in view per metre of path (`Planner::gain_frontier`).
    Gain,
}

/// `[world]`: which ground-truth map the robot explores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// `"simple"` (20 x 15 m room), `"obstacles"` (the same room with boxes), `"procedural"` (a new
    /// seeded room every episode, see `[world.procedural]`), or a path to a ROS map_server YAML
    /// file (relative paths are resolved against the config file's folder).
    pub map: String,
    /// Cell size of the sim's grid, metres: built-in and procedural maps are made at it, a map
    /// file of another cell size is resampled onto it at load (`sim::load_ros_map_at`).
    pub resolution_m: f64,
    /// The procedural room generator.
    pub procedural: ProceduralConfig,
}

/// `[world.procedural]`: the seeded generator of rooms with walls and box obstacles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProceduralConfig {
    /// Smallest room width, metres.
    pub width_min_m: f64,
    /// Largest room width, metres.
    pub width_max_m: f64,
    /// Smallest room height, metres.
    pub height_min_m: f64,
    /// Largest room height, metres.
    pub height_max_m: f64,
    /// Share of the room's floor covered by box obstacles, 0..0.4 (a target; placement may fall
    /// short when boxes do not fit).
    pub obstacle_density: f64,
    /// Smallest side of a box obstacle, metres.
    pub obstacle_side_min_m: f64,
    /// Largest side of a box obstacle, metres.
    pub obstacle_side_max_m: f64,
    /// Largest number of interior walls (each with a door), count.
    pub interior_walls_max: u32,
    /// Width of the door in an interior wall, metres.
    pub door_width_m: f64,
    /// Clear gap kept between obstacles, walls and each other, metres (at least the robot's
    /// diameter, so every room stays connected).
    pub clearance_m: f64,
}

/// `[robot]`: unicycle (differential-drive) kinematics and the robot's disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// Robot disk radius, metres (TurtleBot2: 0.18).
    pub radius_m: f64,
    /// Lowest linear velocity command, metres per second (paper Table 2: 0).
    pub v_min_mps: f64,
    /// Highest linear velocity command, metres per second (paper Table 2: 0.4).
    pub v_max_mps: f64,
    /// Largest angular velocity magnitude, radians per second (paper Table 2: 0.4).
    pub w_max_radps: f64,
    /// Control period: how long one action is applied, seconds (paper: 0.1; see paper.md).
    pub step_s: f64,
    /// Physics sub-step of the kinematics integration, seconds (MATLAB example: 0.05).
    pub substep_s: f64,
    /// Safety layer (0 = off, the paper): before each period the robot slows its commanded v
    /// (halving, down to v_min) until the arc it would drive keeps this far beyond its radius
    /// from every point the latest scan hit, as a mobile base's collision monitor does. Metres.
    pub safety_margin_m: f64,
    /// Recovery (0 = off, the paper): after this many periods in a row in which the safety layer
    /// held back a commanded drive and the robot moved under 1 cm, the base turns on the spot
    /// away from the nearest return until a straight arc at full speed is clear (half a turn at
    /// most), then drives it: a base's recovery behaviour for a robot pinned beside a box.
    /// Needs the safety layer. Periods.
    pub recovery_after_held_steps: u32,
}

/// `[laser]`: the Hokuyo URG-04LX-UG01 model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaserConfig {
    /// Number of beams, count.
    pub beams: u32,
    /// Maximum range, metres; a beam that hits nothing closer is a "no return".
    pub max_range_m: f64,
    /// Field of view, degrees, centred on the robot's heading.
    pub fov_deg: f64,
    /// Standard deviation of Gaussian range noise, metres (0 = off).
    pub range_noise_std_m: f64,
}

/// `[occupancy]`: the log-odds map update, as MATLAB's `insertRay`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccupancyConfig {
    /// Probability given to a cell a beam passes through ("miss"), 0..0.5.
    pub p_miss: f64,
    /// Probability given to the end cell of a beam that hit ("hit"), 0.5..1.
    pub p_hit: f64,
    /// Lower clamp of a cell's probability.
    pub p_min: f64,
    /// Upper clamp of a cell's probability.
    pub p_max: f64,
}

/// `[reward]`: r_t = k v_t + q w_t^2 + d s_t + f E_t (paper Eq. 9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// k: weight of the linear velocity v_t (m/s), per m/s.
    pub k_linear: f64,
    /// q: weight of the squared angular velocity w_t^2 (rad^2/s^2).
    pub q_angular: f64,
    /// d: weight of the range term s_t, the shortest beam range this step (metres), per metre.
    pub d_range: f64,
    /// f: weight of the explored segment E_t (probability mass, in cells).
    pub f_explored: f64,
    /// Reward of the step on which the robot is found bumped (the episode ends), unitless.
    pub collision_penalty: f64,
    /// Extra reward on the step that reaches `episode.explored_coverage` (paper: 0).
    pub explored_bonus: f64,
    /// Subtracted from every step's reward (paper: 0): makes finishing sooner worth more.
    pub step_cost: f64,
    /// Shortest-beam distance below which the clearance penalty applies, metres (paper: 0, off).
    pub clearance_m: f64,
    /// Penalty at zero clearance, falling linearly to 0 at `clearance_m` (paper: 0).
    pub clearance_penalty: f64,
    /// Reward per full-speed period of progress along the path to the frontier the features
    /// pointed at in the previous step (needs `observation.frontier`; paper: 0).
    pub frontier_progress: f64,
    /// Penalty per period of driving at full v while turning at full w, scaled by
    /// (v / v_max) x (|w| / w_max): a turn made on the spot costs no metres, the same turn made
    /// driving costs the arc (paper: 0).
    pub arc_penalty: f64,
}

/// Where an episode starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StartConfig {
    /// `"random"`: a uniformly drawn collision-free pose.
    Named(String),
    /// `[x_m, y_m, theta_rad]`: a fixed pose.
    Pose([f64; 3]),
}

/// `[episode]`: when an episode ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Step budget; reaching it truncates the episode, steps (paper: 150).
    pub max_steps: u32,
    /// Coverage at which the map counts as explored and the episode ends, fraction 0..1.
    pub explored_coverage: f64,
    /// This many identical poses in a row mean the robot is bumped (paper Algorithm 1: 3), count.
    pub bump_identical_poses: u32,
    /// Start pose: `"random"` or `[x_m, y_m, theta_rad]`.
    pub start: StartConfig,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self { map: "simple".into(), resolution_m: 0.1, procedural: ProceduralConfig::default() }
    }
}

impl Default for ProceduralConfig {
    fn default() -> Self {
        Self {
            width_min_m: 12.0,
            width_max_m: 22.0,
            height_min_m: 10.0,
            height_max_m: 16.0,
            obstacle_density: 0.06,
            obstacle_side_min_m: 0.6,
            obstacle_side_max_m: 2.2,
            interior_walls_max: 1,
            door_width_m: 1.5,
            clearance_m: 0.8,
        }
    }
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.18,
            v_min_mps: 0.0,
            v_max_mps: 0.4,
            w_max_radps: 0.4,
            step_s: 1.0,
            substep_s: 0.05,
            safety_margin_m: 0.0,
            recovery_after_held_steps: 0,
        }
    }
}

impl Default for LaserConfig {
    fn default() -> Self {
        Self { beams: 50, max_range_m: 4.095, fov_deg: 240.0, range_noise_std_m: 0.0 }
    }
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        Self { p_miss: 0.4, p_hit: 0.7, p_min: 0.001, p_max: 0.999 }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            k_linear: 0.75,
            q_angular: -1.25,
            d_range: 0.07,
            f_explored: 0.0013,
            collision_penalty: -10.0,
            explored_bonus: 0.0,
            step_cost: 0.0,
            clearance_m: 0.0,
            clearance_penalty: 0.0,
            frontier_progress: 0.0,
            arc_penalty: 0.0,
        }
    }
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self {
            max_steps: 300,
            explored_coverage: 0.99,
            bump_identical_poses: 3,
            start: StartConfig::Named("random".into()),
        }
    }
}

/// Collects the first violated bound, naming the field and the allowed range.
struct Checker<'a> {
    file: &'a str,
    error: Option<ConfigError>,
}

impl Checker<'_> {
    fn fail(&mut self, field: &str, message: String) {
        if self.error.is_none() {
            self.error = Some(ConfigError { file: self.file.into(), field: field.into(), message });
        }
    }

    /// `lo <= value <= hi`, finite.
    fn range(&mut self, field: &str, value: f64, lo: f64, hi: f64) {
        if !(value.is_finite() && value >= lo && value <= hi) {
            self.fail(field, format!("must be in [{lo}, {hi}], got {value}"));
        }
    }

    /// `lo < value <= hi`, finite.
    fn range_open_low(&mut self, field: &str, value: f64, lo: f64, hi: f64) {
        if !(value.is_finite() && value > lo && value <= hi) {
            self.fail(field, format!("must be in ({lo}, {hi}], got {value}"));
        }
    }

    fn range_u32(&mut self, field: &str, value: u32, lo: u32, hi: u32) {
        if !(lo..=hi).contains(&value) {
            self.fail(field, format!("must be in [{lo}, {hi}], got {value}"));
        }
    }

    fn ordered(&mut self, low_field: &str, low: f64, high_field: &str, high: f64) {
        if low > high {
            self.fail(low_field, format!("must be at most {high_field} ({high}), got {low}"));
        }
    }
}

impl SimConfig {
    /// The paper's own settings: the defaults with its 0.1 s period and 150 steps.
    pub fn paper() -> Self {
        let mut config = Self::default();
        config.robot.step_s = 0.1;
        config.episode.max_steps = 150;
        config
    }

    /// Parses the simulator sections of a TOML document. `file` names the source in errors;
    /// `other_sections` are the top-level sections owned by other crates, which are skipped. Any
    /// other top-level key is an error, as is an unknown field inside a section.
    pub fn from_toml_str(text: &str, file: &str, other_sections: &[&str]) -> Result<Self, ConfigError> {
        let error = |field: &str, message: String| ConfigError { file: file.into(), field: field.into(), message };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| error("(syntax)", e.to_string()))?;
        for key in table.keys() {
            if !SIM_SECTIONS.contains(&key.as_str()) && !other_sections.contains(&key.as_str()) {
                let mut known: Vec<&str> = SIM_SECTIONS.to_vec();
                known.extend_from_slice(other_sections);
                return Err(error(key, format!("unknown section, expected one of: {}", known.join(", "))));
            }
        }
        for removed in REMOVED_FIELDS {
            let (section, field) = removed.split_once('.').expect("a dotted name");
            if table.get(section).and_then(toml::Value::as_table).is_some_and(|t| t.contains_key(field)) {
                return Err(error(removed, "this option was removed; delete it from the config".into()));
            }
        }
        let mut config = SimConfig::default();
        for (key, value) in table.iter_mut() {
            let value = std::mem::replace(value, toml::Value::Boolean(false));
            let section = |e: toml::de::Error| error(key, e.message().to_string());
            match key.as_str() {
                "world" => config.world = WorldConfig::deserialize(value).map_err(section)?,
                "robot" => config.robot = RobotConfig::deserialize(value).map_err(section)?,
                "laser" => config.laser = LaserConfig::deserialize(value).map_err(section)?,
                "occupancy" => config.occupancy = OccupancyConfig::deserialize(value).map_err(section)?,
                "reward" => config.reward = RewardConfig::deserialize(value).map_err(section)?,
                "episode" => config.episode = EpisodeConfig::deserialize(value).map_err(section)?,
                "observation" => config.observation = ObservationConfig::deserialize(value).map_err(section)?,
                _ => {}
            }
        }
        config.validate(file)?;
        Ok(config)
    }

    /// Length of the observation vector: the beams, plus 3 with `observation.frontier`, plus 2
    /// with `observation.previous_action`.
    pub fn observation_dim(&self) -> usize {
        let o = &self.observation;
        self.laser.beams as usize
            + if o.frontier { FRONTIER_FEATURES } else { 0 }
            + if o.previous_action { PREVIOUS_ACTION_FEATURES } else { 0 }
    }

    /// The command bounds the policy outputs, `(v_min, v_max, w_max)`: the robot's. The agent's
    /// bounds must equal these.
    pub fn policy_bounds(&self) -> (f64, f64, f64) {
        let r = &self.robot;
        (r.v_min_mps, r.v_max_mps, r.w_max_radps)
    }

    /// The agent's action-bound fields with the value each must have and the robot field it
    /// comes from ([`SimConfig::policy_bounds`]), for the processes' start-up checks.
    pub fn policy_bound_rules(&self) -> [(&'static str, f64, String); 3] {
        let (v_min, v_max, w_max) = self.policy_bounds();
        [
            ("agent.v_min_m_per_s", v_min, "robot.v_min_mps".to_string()),
            ("agent.v_max_m_per_s", v_max, "robot.v_max_mps".to_string()),
            ("agent.w_max_rad_per_s", w_max, "robot.w_max_radps".to_string()),
        ]
    }

    /// Reads and parses a TOML file (see [`SimConfig::from_toml_str`]).
    pub fn from_file(path: &std::path::Path, other_sections: &[&str]) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: file.clone(),
            field: "(file)".into(),
            message: format!("cannot read: {e}"),
        })?;
        Self::from_toml_str(&text, &file, other_sections)
    }

    /// Checks every bound. The error names `file`, the field and the allowed range.
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let mut c = Checker { file, error: None };
        let w = &self.world;
        if w.map.trim().is_empty() {
            c.fail("world.map", "must name a map: simple, obstacles, procedural or a .yaml path".into());
        }
        c.range("world.resolution_m", w.resolution_m, 0.01, 1.0);
        let p = &w.procedural;
        c.range("world.procedural.width_min_m", p.width_min_m, 4.0, 100.0);
        c.range("world.procedural.width_max_m", p.width_max_m, 4.0, 100.0);
        c.ordered("world.procedural.width_min_m", p.width_min_m, "world.procedural.width_max_m", p.width_max_m);
        c.range("world.procedural.height_min_m", p.height_min_m, 4.0, 100.0);
        c.range("world.procedural.height_max_m", p.height_max_m, 4.0, 100.0);
        c.ordered("world.procedural.height_min_m", p.height_min_m, "world.procedural.height_max_m", p.height_max_m);
        c.range("world.procedural.obstacle_density", p.obstacle_density, 0.0, 0.4);
        c.range("world.procedural.obstacle_side_min_m", p.obstacle_side_min_m, 0.1, 10.0);
        c.range("world.procedural.obstacle_side_max_m", p.obstacle_side_max_m, 0.1, 10.0);
        c.ordered(
            "world.procedural.obstacle_side_min_m",
            p.obstacle_side_min_m,
            "world.procedural.obstacle_side_max_m",
            p.obstacle_side_max_m,
        );
        c.range_u32("world.procedural.interior_walls_max", p.interior_walls_max, 0, 4);
        c.range("world.procedural.door_width_m", p.door_width_m, 0.2, 10.0);
        c.range("world.procedural.clearance_m", p.clearance_m, 0.0, 10.0);
        let r = &self.robot;
        c.range_open_low("robot.radius_m", r.radius_m, 0.0, 2.0);
        c.range("robot.v_min_mps", r.v_min_mps, -5.0, 5.0);
        c.range("robot.v_max_mps", r.v_max_mps, -5.0, 5.0);
        c.ordered("robot.v_min_mps", r.v_min_mps, "robot.v_max_mps", r.v_max_mps);
        c.range("robot.w_max_radps", r.w_max_radps, 0.0, 10.0);
        c.range_open_low("robot.substep_s", r.substep_s, 0.0, 1.0);
        c.range("robot.safety_margin_m", r.safety_margin_m, 0.0, 1.0);
        c.range_u32("robot.recovery_after_held_steps", r.recovery_after_held_steps, 0, 1000);
        if r.recovery_after_held_steps > 0 && r.safety_margin_m <= 0.0 {
            c.fail(
                "robot.recovery_after_held_steps",
                "needs robot.safety_margin_m > 0 (the safety layer that holds the robot)".into(),
            );
        }
        c.range_open_low("robot.step_s", r.step_s, 0.0, 60.0);
        if r.step_s / r.substep_s > 10_000.0 {
            c.fail("robot.step_s", format!("must be at most 10000 sub-steps of robot.substep_s ({})", r.substep_s));
        }
        // Largest move in one sub-step must stay below a cell, or collision checks could skip one.
        if r.v_max_mps.abs().max(r.v_min_mps.abs()) * r.substep_s >= w.resolution_m {
            c.fail(
                "robot.substep_s",
                format!(
                    "must keep one sub-step's move below a cell: |v| * substep_s < world.resolution_m ({})",
                    w.resolution_m
                ),
            );
        }
        let l = &self.laser;
        c.range_u32("laser.beams", l.beams, 1, 1024);
        c.range_open_low("laser.max_range_m", l.max_range_m, 0.0, 100.0);
        c.range_open_low("laser.fov_deg", l.fov_deg, 0.0, 360.0);
        c.range("laser.range_noise_std_m", l.range_noise_std_m, 0.0, 1.0);
        let o = &self.occupancy;
        c.range_open_low("occupancy.p_miss", o.p_miss, 0.0, 0.5);
        if o.p_miss >= 0.5 {
            c.fail("occupancy.p_miss", format!("must be in (0, 0.5), got {}", o.p_miss));
        }
        c.range("occupancy.p_hit", o.p_hit, 0.5, 1.0);
        if o.p_hit <= 0.5 || o.p_hit >= 1.0 {
            c.fail("occupancy.p_hit", format!("must be in (0.5, 1), got {}", o.p_hit));
        }
        if !(o.p_min > 0.0 && o.p_min < o.p_miss) {
            c.fail("occupancy.p_min", format!("must be in (0, occupancy.p_miss = {}), got {}", o.p_miss, o.p_min));
        }
        if !(o.p_max > o.p_hit && o.p_max < 1.0) {
            c.fail("occupancy.p_max", format!("must be in (occupancy.p_hit = {}, 1), got {}", o.p_hit, o.p_max));
        }
        let rw = &self.reward;
        c.range("reward.k_linear", rw.k_linear, -100.0, 100.0);
        c.range("reward.q_angular", rw.q_angular, -100.0, 100.0);
        c.range("reward.d_range", rw.d_range, -100.0, 100.0);
        c.range("reward.f_explored", rw.f_explored, -100.0, 100.0);
        c.range("reward.collision_penalty", rw.collision_penalty, -1.0e6, 0.0);
        c.range("reward.explored_bonus", rw.explored_bonus, 0.0, 1.0e6);
        c.range("reward.step_cost", rw.step_cost, 0.0, 1.0e6);
        c.range("reward.clearance_m", rw.clearance_m, 0.0, 100.0);
        c.range("reward.clearance_penalty", rw.clearance_penalty, 0.0, 1.0e6);
        c.range("reward.frontier_progress", rw.frontier_progress, 0.0, 1.0e6);
        c.range("reward.arc_penalty", rw.arc_penalty, 0.0, 1.0e6);
        if rw.frontier_progress > 0.0 && !self.observation.frontier {
            c.fail("reward.frontier_progress", "needs observation.frontier = true".into());
        }
        let ob = &self.observation;
        c.range("observation.planning_cell_m", ob.planning_cell_m, w.resolution_m, 2.0);
        c.range_open_low("observation.lookahead_m", ob.lookahead_m, 0.0, 100.0);
        c.range_open_low("observation.distance_scale_m", ob.distance_scale_m, 0.0, 10_000.0);
        c.range_u32("observation.frontier_patience_steps", ob.frontier_patience_steps, 1, 1_000_000);
        c.range_u32("observation.frontier_stall_steps", ob.frontier_stall_steps, 0, 1_000_000);
        c.range_u32("observation.frontier_drop_radius_cells", ob.frontier_drop_radius_cells, 0, 10);
        c.range_open_low("observation.frontier_gain_offset_m", ob.frontier_gain_offset_m, 0.0, 100.0);
        c.range_u32("observation.frontier_gain_every_steps", ob.frontier_gain_every_steps, 1, 1000);
        c.range_u32("observation.frontier_close_still_steps", ob.frontier_close_still_steps, 0, 1_000_000);
        if ob.frontier_goal == FrontierGoal::Gain && !ob.frontier {
            c.fail("observation.frontier_goal", "\"gain\" needs observation.frontier = true".into());
        }
        let e = &self.episode;
        c.range_u32("episode.max_steps", e.max_steps, 1, 1_000_000);
        c.range_open_low("episode.explored_coverage", e.explored_coverage, 0.0, 1.0);
        c.range_u32("episode.bump_identical_poses", e.bump_identical_poses, 2, 100);
        match &e.start {
            StartConfig::Named(name) if name == "random" => {}
            StartConfig::Named(name) => {
                c.fail("episode.start", format!("must be \"random\" or [x_m, y_m, theta_rad], got \"{name}\""))
            }
            StartConfig::Pose(pose) => {
                if !pose.iter().all(|v| v.is_finite()) {
                    c.fail("episode.start", format!("must be finite, got {pose:?}"));
                }
            }
        }
        // Cross-section bounds last, so a field's own range is reported first.
        let p = &self.world.procedural;
        if p.clearance_m < 2.0 * self.robot.radius_m + w.resolution_m {
            c.fail(
                "world.procedural.clearance_m",
                format!(
                    "must be at least the robot's diameter plus a cell (2 * robot.radius_m + world.resolution_m = {}), got {}",
                    2.0 * self.robot.radius_m + w.resolution_m,
                    p.clearance_m
                ),
            );
        }
        if p.door_width_m < 2.0 * self.robot.radius_m + w.resolution_m {
            c.fail(
                "world.procedural.door_width_m",
                format!(
                    "must let the robot through: at least 2 * robot.radius_m + world.resolution_m = {}, got {}",
                    2.0 * self.robot.radius_m + w.resolution_m,
                    p.door_width_m
                ),
            );
        }
        match c.error {
            Some(error) => Err(error),
            None => Ok(()),
        }
    }
}
