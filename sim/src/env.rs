//! The exploration environment the actor drives: reset, step, and a batch of K envs.
//!
//! One step: clamp the action to the robot's bounds, drive for one control period in sub-steps
//! (a sub-step into an obstacle is refused), cast the laser, insert the scan into the occupancy
//! map, compute the reward of paper Eq. 9, and apply the episode rules (bumped after
//! `bump_identical_poses` identical poses, explored at `explored_coverage`, truncated at
//! `max_steps`). No I/O, no allocation per step, deterministic given the reset seed.

use crate::config::ProceduralConfig;
use crate::config::{FrontierGoal, RobotConfig, SimConfig, StartConfig, FRONTIER_FEATURES, PREVIOUS_ACTION_FEATURES};
use crate::follow::Sensing;
use crate::grid::{GridError, GroundTruth};
use crate::laser::{cast, BeamLayout};
use crate::maps;
use crate::occupancy::OccupancyMap;
use crate::plan::{GoalProgress, Planner};
use crate::reward::{reward, RewardInputs};
use crate::robot::{drive, pose, CollisionGrid, Pose};
use nalgebra::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::sync::Arc;

/// The recovery's "held" period (`robot.recovery_after_held_steps`): a drive of at least this
/// commanded (m/s) that the safety layer cut to under half and that moved the robot under
/// [`HELD_MOVED_M`].
const HELD_COMMAND_MPS: f64 = 0.05;
/// See [`HELD_COMMAND_MPS`], metres.
const HELD_MOVED_M: f64 = 0.01;

/// A ground truth with its collision mask for the configured robot radius.
#[derive(Debug, Clone)]
pub struct World {
    /// The ground-truth grid.
    pub truth: Arc<GroundTruth>,
    /// Its collision mask.
    pub collision: Arc<CollisionGrid>,
}

impl World {
    /// Wraps a ground truth for a robot of `radius_m`.
    pub fn new(truth: GroundTruth, radius_m: f64) -> Self {
        let collision = Arc::new(CollisionGrid::new(&truth, radius_m));
        Self { truth: Arc::new(truth), collision }
    }
}

/// Where the env's maps come from.
#[derive(Debug, Clone)]
pub enum MapSource {
    /// One fixed map for every episode.
    Fixed(World),
    /// A new procedural room at every reset, drawn from the reset seed.
    Procedural { config: ProceduralConfig, resolution_m: f64 },
}

/// Where an episode starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Start {
    /// A uniformly drawn collision-free pose in the map's largest free region.
    Random,
    /// A given pose.
    Pose(Pose),
}

impl From<&StartConfig> for Start {
    fn from(start: &StartConfig) -> Self {
        match start {
            StartConfig::Pose([x, y, theta]) => Start::Pose(pose(*x, *y, *theta)),
            StartConfig::Named(_) => Start::Random,
        }
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EndReason {
    /// Coverage reached `explored_coverage` (terminal).
    Explored,
    /// `bump_identical_poses` identical poses in a row (terminal, with the collision penalty).
    Bumped,
    /// The step budget ran out (truncated: not terminal).
    StepLimit,
}

impl EndReason {
    /// Lower-case name, as used in logs and files.
    pub fn as_str(&self) -> &'static str {
        match self {
            EndReason::Explored => "explored",
            EndReason::Bumped => "bumped",
            EndReason::StepLimit => "step_limit",
        }
    }
}

/// Diagnostics of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepInfo {
    /// Share of the reachable free cells observed so far, 0..1.
    pub coverage: f64,
    /// E_t, the explored segment (fall of total map probability mass), in cells.
    pub explored: f64,
    /// Shortest beam range this step (max range if nothing returned), metres.
    pub shortest_range_m: f64,
    /// Distance driven this step, metres.
    pub distance_m: f64,
    /// Whether a sub-step was refused because of a collision.
    pub blocked: bool,
    /// Steps taken in this episode, including this one.
    pub step_index: u32,
    /// Why the episode ended, if it did.
    pub end: Option<EndReason>,
}

/// What `step` returns.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOutcome {
    /// r_t of paper Eq. 9, or the collision penalty.
    pub reward: f64,
    /// The episode ended for good (bumped or explored): do not bootstrap.
    pub terminal: bool,
    /// The episode was cut by the step limit: bootstrap from the next observation.
    pub truncated: bool,
    /// Diagnostics.
    pub info: StepInfo,
}

/// Running totals of the current episode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpisodeStats {
    /// Return G = sum of rewards.
    pub return_sum: f64,
    /// Steps taken.
    pub steps: u32,
    /// Metres driven.
    pub distance_m: f64,
    /// Coverage so far, 0..1.
    pub coverage: f64,
    /// Steps in which a sub-step was refused by a collision.
    pub blocked_steps: u32,
    /// Why it ended, once it has.
    pub end: Option<EndReason>,
}

impl EpisodeStats {
    /// Whether the episode counts as a collision: a sub-step refused by an obstacle, or a bump.
    /// Evaluation and the learner's validation both use this rule.
    pub fn collided(&self) -> bool {
        self.blocked_steps > 0 || self.end == Some(EndReason::Bumped)
    }
}

/// Errors of `reset`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ResetError {
    /// The given start pose is not finite or outside the map.
    #[error("start pose ({x_m}, {y_m}) is outside map `{map}`")]
    StartOutsideMap { map: String, x_m: f64, y_m: f64 },
    /// The robot's disk at the given start pose overlaps an occupied cell.
    #[error("start pose ({x_m}, {y_m}) on map `{map}` overlaps an obstacle (robot radius {radius_m} m)")]
    StartInCollision { map: String, x_m: f64, y_m: f64, radius_m: f64 },
    /// No collision-free pose was found by random draws.
    #[error("map `{map}`: no collision-free start pose found in {attempts} random draws")]
    NoFreePose { map: String, attempts: u32 },
    /// A procedural map could not be built.
    #[error("procedural map: {0}")]
    Map(#[from] GridError),
}

/// Errors of `step`.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum StepError {
    /// `step` before the first `reset`.
    #[error("step called before reset")]
    NotReset,
    /// `step` after the episode ended; call `reset`.
    #[error("step called after the episode ended ({0:?}); call reset")]
    EpisodeOver(EndReason),
    /// The action has a NaN or infinite component.
    #[error("action must be finite, got ({0}, {1})")]
    NonFiniteAction(f32, f32),
}

/// Random start draws before giving up.
pub const START_DRAWS_MAX: u32 = 100_000;

/// One simulated robot exploring one map.
#[derive(Debug, Clone)]
pub struct Env {
    config: SimConfig,
    source: MapSource,
    world: World,
    layout: BeamLayout,
    map: OccupancyMap,
    substeps: u32,
    pose: Pose,
    same_pose_run: u32,
    /// Periods in a row the safety layer held the robot (`robot.recovery_after_held_steps`).
    held_run: u32,
    /// A recovery under way: the turn's direction and the turning periods left.
    recovery: Option<(f64, u32)>,
    started: bool,
    reachable_cells: u32,
    ranges_m: Vec<f64>,
    observation: Vec<f32>,
    rng: ChaCha8Rng,
    range_noise: Option<Normal<f64>>,
    path: Vec<Pose>,
    episode: EpisodeStats,
    /// The frontier features' planner and state (with `observation.frontier`).
    frontier: Option<Box<FrontierFeatures>>,
}

/// State of the frontier observation features (see [`crate::config::ObservationConfig`]).
#[derive(Debug, Clone)]
struct FrontierFeatures {
    planner: Planner,
    path: Vec<usize>,
    goal: Option<usize>,
    steps_at_goal: u32,
    /// Progress towards `goal` (`observation.frontier_stall_steps`).
    progress: GoalProgress,
    /// Path-length progress towards the previous step's goal, metres (0 without one).
    progress_m: f64,
    /// The path point the features point at (`None` with no frontier to go to).
    target: Option<Point2<f64>>,
    /// Steps since the gain choice last chose (`observation.frontier_gain_every_steps`).
    since_choice: u32,
    /// Where the robot last was 0.15 m or more from, and the steps since
    /// (`observation.frontier_close_still_steps`); `None` after a reset.
    anchor: Option<Point2<f64>>,
    still: u32,
    /// Whether `planner` holds the map as of the last scan, so the next scan's cells suffice
    /// to update it (`Planner::update_cells`); cleared by `reset`.
    synced: bool,
}

impl Env {
    /// An env over `source`; `config` must have passed `validate`.
    pub fn new(config: &SimConfig, source: MapSource) -> Result<Self, GridError> {
        let world = match &source {
            MapSource::Fixed(world) => world.clone(),
            MapSource::Procedural { config: p, resolution_m } => {
                World::new(maps::procedural(p, *resolution_m, 0)?, config.robot.radius_m)
            }
        };
        let beams = config.laser.beams as usize;
        let map = OccupancyMap::new(&world.truth, &config.occupancy);
        let range_noise = (config.laser.range_noise_std_m > 0.0)
            .then(|| Normal::new(0.0, config.laser.range_noise_std_m).expect("validated std"));
        let frontier = config.observation.frontier.then(|| {
            Box::new(FrontierFeatures {
                planner: Planner::new(&world.truth, config.observation.planning_cell_m),
                path: Vec::new(),
                goal: None,
                steps_at_goal: 0,
                progress: GoalProgress::default(),
                progress_m: 0.0,
                since_choice: 0,
                anchor: None,
                still: 0,
                target: None,
                synced: false,
            })
        });
        Ok(Self {
            substeps: (config.robot.step_s / config.robot.substep_s).round().max(1.0) as u32,
            layout: BeamLayout::new(beams, config.laser.fov_deg, config.laser.max_range_m),
            config: config.clone(),
            source,
            world,
            map,
            pose: Pose::identity(),
            same_pose_run: 1,
            held_run: 0,
            recovery: None,
            started: false,
            reachable_cells: 1,
            ranges_m: vec![config.laser.max_range_m; beams],
            observation: vec![1.0; config.observation_dim()],
            rng: ChaCha8Rng::seed_from_u64(0),
            range_noise,
            path: Vec::with_capacity(config.episode.max_steps as usize + 1),
            episode: EpisodeStats::default(),
            frontier,
        })
    }

    /// An env on one fixed ground truth.
    pub fn with_map(config: &SimConfig, truth: GroundTruth) -> Self {
        let world = World::new(truth, config.robot.radius_m);
        Self::new(config, MapSource::Fixed(world)).expect("a fixed map needs no generation")
    }

    /// Starts an episode: draws the map (procedural source), places the robot, clears the
    /// occupancy map and takes the first scan. Everything random in the episode follows `seed`.
    pub fn reset(&mut self, seed: u64, start: &Start) -> Result<&[f32], ResetError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let mut truth_changed = false;
        if let MapSource::Procedural { config, resolution_m } = &self.source {
            truth_changed = true;
            let truth = maps::procedural(config, *resolution_m, seed)?;
            self.world = World::new(truth, self.config.robot.radius_m);
            if self.map.width() != self.world.truth.width() || self.map.height() != self.world.truth.height() {
                self.map = OccupancyMap::new(&self.world.truth, &self.config.occupancy);
            }
        }
        self.pose = self.start_pose(start)?;
        let truth = &self.world.truth;
        let (ix, iy) = truth.cell_of(&Point2::from(self.pose.translation.vector)).expect("checked start");
        let start_component = truth.component(truth.index(ix, iy));
        self.reachable_cells = truth.component_cells(start_component);
        self.map.reset_for(truth, start_component, truth_changed);
        self.same_pose_run = 1;
        self.held_run = 0;
        self.recovery = None;
        self.path.clear();
        self.path.push(self.pose);
        self.episode = EpisodeStats::default();
        self.started = true;
        if let Some(f) = &mut self.frontier {
            if !f.planner.fits(&self.world.truth) {
                f.planner = Planner::new(&self.world.truth, self.config.observation.planning_cell_m);
            }
            f.planner.clear_blacklist();
            f.goal = None;
            f.steps_at_goal = 0;
            f.progress.reset();
            f.progress_m = 0.0;
            f.since_choice = 0;
            f.anchor = None;
            f.still = 0;
            f.path.clear();
            f.synced = false;
        }
        self.scan();
        self.set_previous_action(0.0, 0.0);
        self.episode.coverage = self.coverage();
        Ok(&self.observation)
    }

    fn start_pose(&mut self, start: &Start) -> Result<Pose, ResetError> {
        let truth = &self.world.truth;
        let radius_m = self.config.robot.radius_m;
        match start {
            Start::Pose(p) => {
                let center = Point2::from(p.translation.vector);
                if !center.coords.iter().all(|v| v.is_finite()) || truth.cell_of(&center).is_none() {
                    return Err(ResetError::StartOutsideMap { map: truth.name().into(), x_m: center.x, y_m: center.y });
                }
                if self.world.collision.overlaps(truth, &center) {
                    return Err(ResetError::StartInCollision {
                        map: truth.name().into(),
                        x_m: center.x,
                        y_m: center.y,
                        radius_m,
                    });
                }
                Ok(*p)
            }
            Start::Random => {
                let (low, high) = truth.bounds_m();
                for _ in 0..START_DRAWS_MAX {
                    let x = self.rng.random_range(low.x..high.x);
                    let y = self.rng.random_range(low.y..high.y);
                    let theta = self.rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
                    let center = Point2::new(x, y);
                    let Some((ix, iy)) = truth.cell_of(&center) else {
                        continue;
                    };
                    if truth.component(truth.index(ix, iy)) != truth.largest_component()
                        || self.world.collision.overlaps(truth, &center)
                    {
                        continue;
                    }
                    return Ok(pose(x, y, theta));
                }
                Err(ResetError::NoFreePose { map: truth.name().into(), attempts: START_DRAWS_MAX })
            }
        }
    }

    /// Casts every beam, inserts the scan into the map and refreshes the observation.
    /// Returns E_t.
    fn scan(&mut self) -> f64 {
        let truth = &*self.world.truth;
        let origin = Point2::from(self.pose.translation.vector);
        let max_range_m = self.layout.max_range_m();
        for k in 0..self.layout.beams() {
            let direction = self.layout.direction(&self.pose.rotation, k);
            let range_m = match self.range_noise {
                // One traversal: the beam marks the cells it passes as it goes.
                None => self.map.insert_beam(truth, &origin, direction, max_range_m).range_m,
                Some(noise) => {
                    let reading = cast(truth, &origin, direction, max_range_m, |_| {});
                    let noisy = reading.range_m.map(|r| (r + noise.sample(&mut self.rng)).clamp(0.0, max_range_m));
                    self.map.insert_ray(truth, &origin, direction, noisy.unwrap_or(max_range_m), noisy.is_some());
                    noisy
                }
            };
            let range = range_m.unwrap_or(max_range_m);
            self.ranges_m[k] = range;
            self.observation[k] = (range / max_range_m) as f32;
        }
        // The frontier features' planner updates from the cells whose class changed.
        let explored = if self.frontier.is_some() {
            self.map.apply_scan_tracking_changes().explored
        } else {
            self.map.apply_scan().explored
        };
        if self.frontier.is_some() {
            self.frontier_features();
        }
        explored
    }

    /// Writes the previous-command features (see `ObservationConfig::previous_action`).
    fn set_previous_action(&mut self, v_mps: f64, w_radps: f64) {
        if !self.config.observation.previous_action {
            return;
        }
        let robot = &self.config.robot;
        let at = self.observation.len() - PREVIOUS_ACTION_FEATURES;
        self.observation[at] = (v_mps / robot.v_max_mps.abs().max(1e-9)) as f32;
        self.observation[at + 1] = (w_radps / robot.w_max_radps.abs().max(1e-9)) as f32;
    }

    /// The recovery's command this period, if one is due or under way (see
    /// `RobotConfig::recovery_after_held_steps`): turn on the spot away from the nearest return
    /// while a straight arc at full speed is blocked, then drive it once.
    fn recovery_command(&mut self) -> Option<(f64, f64)> {
        let robot = &self.config.robot;
        let after = robot.recovery_after_held_steps;
        if self.recovery.is_none() && (after == 0 || self.held_run < after) {
            return None;
        }
        let (v_max, w_max, margin) = (robot.v_max_mps, robot.w_max_radps, robot.safety_margin_m);
        let (sign, left) = match self.recovery {
            Some(state) => state,
            None => {
                // Away from the nearest return: it lies at a positive offset (left), turn right.
                let nearest = (0..self.ranges_m.len()).min_by(|&a, &b| self.ranges_m[a].total_cmp(&self.ranges_m[b]));
                let offset = nearest.map_or(0.0, |k| self.layout.offset_rad(k));
                let turns = (std::f64::consts::PI / (w_max * robot.step_s).max(1e-9)).ceil() as u32;
                self.held_run = 0;
                (if offset > 0.0 { -1.0 } else { 1.0 }, turns)
            }
        };
        if crate::follow::arc_is_clear(self, v_max, 0.0, margin) || left == 0 {
            self.recovery = None;
            return Some((v_max, 0.0));
        }
        self.recovery = Some((sign, left - 1));
        Some((robot.v_min_mps.max(0.0), sign * w_max))
    }

    /// The safety layer: `v` halved (at most four times, then v_min) until the arc is clear.
    fn safe_speed(&self, v: f64, w: f64) -> f64 {
        let (margin, v_min) = (self.config.robot.safety_margin_m, self.config.robot.v_min_mps);
        let mut v = v;
        for _ in 0..4 {
            if v <= v_min.max(0.0) || crate::follow::arc_is_clear(self, v, w, margin) {
                return v;
            }
            v = (0.5 * v).max(v_min);
        }
        if crate::follow::arc_is_clear(self, v, w, margin) {
            v
        } else {
            v_min.max(0.0).min(v)
        }
    }

    /// Writes the three frontier features after the ranges (see `ObservationConfig`).
    fn frontier_features(&mut self) {
        let Some(f) = self.frontier.as_deref_mut() else { return };
        let o = &self.config.observation;
        let at = Point2::from(self.pose.translation.vector);
        if f.synced {
            f.planner.update_cells(&self.map, self.map.last_scan_changed());
        } else {
            f.planner.update(&self.map);
            f.synced = true;
        }
        let mut features = crate::config::NO_FRONTIER_FEATURES;
        f.target = None;
        let mut before = f.goal.and_then(|g| f.planner.distance_m(g));
        f.progress_m = 0.0;
        f.since_choice = f.since_choice.saturating_add(1);
        if o.frontier_close_still_steps > 0 {
            // The frontier explorer's rule: a robot that has not got 0.15 m from where it was
            // in this many steps does not fit along its path; close the path's first 0.6 m
            // (last step's path, from where the robot still is) and choose again around it.
            match f.anchor {
                Some(a) if (at - a).norm() <= 0.15 => f.still += 1,
                _ => {
                    f.anchor = Some(at);
                    f.still = 0;
                }
            }
            if f.still > o.frontier_close_still_steps {
                f.planner.close_path_ahead(&f.path, 0.6);
                f.goal = None;
                f.still = 0;
            }
        }
        // Bounded: each round drops a frontier or ends the loop.
        for _ in 0..4 {
            let gain = o.frontier_goal == FrontierGoal::Gain;
            // The gain choice's goal, kept for `frontier_gain_every_steps` while a frontier.
            let keep =
                f.goal.filter(|&g| gain && f.since_choice < o.frontier_gain_every_steps && f.planner.is_frontier(g));
            let range_m = self.layout.max_range_m();
            let offset_m = o.frontier_gain_offset_m;
            // A full search's choice (and the previous goal's distance), searching as far as
            // they need: the gain choice; the kept goal's distance and path; the sticky choice.
            let mut chosen = None;
            match keep {
                None if gain => {
                    chosen = Some(f.planner.gain_choice(&at, f.goal, range_m, crate::plan::GAIN_RAYS, offset_m));
                }
                Some(k) => f.planner.search_to(&at, k),
                None => f.planner.search_near(&at, f.goal, crate::plan::STICKY_MARGIN_M),
            }
            if let Some(before) = before.take() {
                // The previous goal's distance now, bounded by one period at full speed.
                let bound = self.config.robot.v_max_mps.abs() * self.config.robot.step_s;
                let now = f.goal.and_then(|g| f.planner.distance_m(g)).unwrap_or(before);
                f.progress_m = (before - now).clamp(-bound, bound);
            }
            let choice = match o.frontier_goal {
                FrontierGoal::Nearest => f.planner.nearest_frontier_sticky(f.goal, crate::plan::STICKY_MARGIN_M),
                // search_to searched everything when the kept goal is unreachable.
                FrontierGoal::Gain => match keep.filter(|&g| f.planner.distance_m(g).is_some()) {
                    Some(g) => Some(g),
                    None => {
                        f.since_choice = 0;
                        match chosen {
                            Some(choice) => choice,
                            None => f.planner.gain_choice(&at, None, range_m, crate::plan::GAIN_RAYS, offset_m),
                        }
                    }
                },
            };
            let Some(goal) = choice else {
                f.goal = None;
                // Nothing left to go to but frontiers this episode dropped or closed off (a
                // robot wedged beside a box can close every way out): forget those and choose
                // again, rather than say "explored" to a robot that has seen a quarter of it.
                if f.planner.give_back_dropped(&self.map) {
                    f.progress.reset();
                    continue;
                }
                break;
            };
            // A cluster's goal is its cell nearest the robot, so it moves as the robot does: the
            // gain choice keeps counting the steps and the stall of a goal chosen again within
            // GAIN_SAME_GOAL_CELLS of the last one (else a robot stuck beside its frontier
            // would never drop it).
            let same = f.goal.is_some_and(|g| {
                g == goal
                    || (o.frontier_goal == FrontierGoal::Gain
                        && f.planner.chebyshev_cells(g, goal) <= crate::plan::GAIN_SAME_GOAL_CELLS)
            });
            if same {
                f.steps_at_goal += 1;
            } else {
                f.steps_at_goal = 0;
                f.progress.reset();
            }
            f.goal = Some(goal);
            let distance_m = f.planner.distance_m(goal).unwrap_or(f64::INFINITY);
            let stalled_steps = f.progress.observe(distance_m);
            let arrived = distance_m <= f.planner.cell_m() && f.steps_at_goal >= o.frontier_patience_steps;
            let stalled = o.frontier_stall_steps > 0 && stalled_steps >= o.frontier_stall_steps;
            if arrived || stalled {
                f.planner.blacklist(goal, o.frontier_drop_radius_cells as usize);
                f.goal = None;
                continue;
            }
            let target = f.planner.lookahead(goal, o.lookahead_m, &mut f.path).unwrap_or(at);
            let bearing = if (target - at).norm() < 1e-9 { 0.0 } else { crate::follow::bearing(&self.pose, &target) };
            features = [bearing.sin() as f32, bearing.cos() as f32, (distance_m / o.distance_scale_m).min(1.0) as f32];
            f.target = Some(target);
            break;
        }
        let beams = self.layout.beams();
        self.observation[beams..beams + FRONTIER_FEATURES].copy_from_slice(&features);
    }

    /// Applies `action = [v_mps, w_radps]` (clamped to the robot's bounds) for one control period.
    pub fn step(&mut self, action: [f32; 2]) -> Result<StepOutcome, StepError> {
        if !self.started {
            return Err(StepError::NotReset);
        }
        if let Some(end) = self.episode.end {
            return Err(StepError::EpisodeOver(end));
        }
        if !(action[0].is_finite() && action[1].is_finite()) {
            return Err(StepError::NonFiniteAction(action[0], action[1]));
        }
        let (v, w) = (action[0] as f64, action[1] as f64);
        let robot = &self.config.robot;
        let v = v.clamp(robot.v_min_mps, robot.v_max_mps);
        let w = w.clamp(-robot.w_max_radps, robot.w_max_radps);
        self.set_previous_action(v, w);
        let (v_command, w) = self.recovery_command().unwrap_or((v, w));
        let v = if self.config.robot.safety_margin_m > 0.0 { self.safe_speed(v_command, w) } else { v_command };
        let robot = &self.config.robot;
        let before = self.pose;
        let motion = drive(&mut self.pose, v, w, robot.step_s, self.substeps, &self.world.truth, &self.world.collision);
        let held = v_command > HELD_COMMAND_MPS && v < 0.5 * v_command && motion.distance_m < HELD_MOVED_M;
        self.held_run = if held { self.held_run + 1 } else { 0 };
        self.same_pose_run = if self.pose == before { self.same_pose_run + 1 } else { 1 };
        self.path.push(self.pose);
        let explored = self.scan();
        let coverage = self.coverage();

        let shortest_range_m = self.ranges_m.iter().copied().fold(f64::INFINITY, f64::min);
        let episode_rules = &self.config.episode;
        let bumped = self.same_pose_run >= episode_rules.bump_identical_poses;
        let explored_now = !bumped && coverage >= episode_rules.explored_coverage;
        let terms = RewardInputs {
            v_mps: v,
            w_radps: w,
            shortest_range_m,
            explored,
            frontier_progress_m: self.frontier.as_ref().map_or(0.0, |f| f.progress_m),
            bumped,
            explored_now,
        };
        let reward = reward(&self.config.reward, &self.config.robot, &terms);
        let steps = self.episode.steps + 1;
        let end = if bumped {
            Some(EndReason::Bumped)
        } else if explored_now {
            Some(EndReason::Explored)
        } else if steps >= episode_rules.max_steps {
            Some(EndReason::StepLimit)
        } else {
            None
        };
        self.episode.return_sum += reward;
        self.episode.steps = steps;
        self.episode.distance_m += motion.distance_m;
        self.episode.coverage = coverage;
        self.episode.blocked_steps += motion.blocked as u32;
        self.episode.end = end;
        Ok(StepOutcome {
            reward,
            terminal: matches!(end, Some(EndReason::Bumped | EndReason::Explored)),
            truncated: end == Some(EndReason::StepLimit),
            info: StepInfo {
                coverage,
                explored,
                shortest_range_m,
                distance_m: motion.distance_m,
                blocked: motion.blocked,
                step_index: steps,
                end,
            },
        })
    }

    /// The path follower's command towards the path point the frontier features point at (eval's
    /// `follower` baseline); `None` with no frontier to go to or the features off.
    pub fn follower_command(&self) -> Option<[f64; 2]> {
        let target = self.frontier.as_ref()?.target?;
        let [v, w] = crate::follow::PathFollower::default().action(self, &target);
        Some([v as f64, w as f64])
    }

    /// The latest observation: each beam's range divided by max range (no return = 1), then the
    /// three frontier features when `observation.frontier` is on, then
    /// the previous command when `observation.previous_action` is on.
    pub fn observation(&self) -> &[f32] {
        &self.observation
    }
    /// The frontier features of the latest observation (sin and cos of the bearing, scaled path
    /// length), or `None` with `observation.frontier` off.
    pub fn frontier_observation(&self) -> Option<&[f32]> {
        let beams = self.layout.beams();
        self.frontier.as_ref().map(|_| &self.observation[beams..beams + FRONTIER_FEATURES])
    }
    /// Length of the observation vector.
    pub fn observation_len(&self) -> usize {
        self.observation.len()
    }
    /// The latest beam ranges, metres (no return = max range).
    pub fn ranges_m(&self) -> &[f64] {
        &self.ranges_m
    }
    /// The robot's pose.
    pub fn pose(&self) -> &Pose {
        &self.pose
    }
    /// Poses since the reset, the start first.
    pub fn path(&self) -> &[Pose] {
        &self.path
    }
    /// Share of reachable free cells observed, 0..1.
    pub fn coverage(&self) -> f64 {
        self.map.covered_cells() as f64 / self.reachable_cells as f64
    }
    /// Free cells reachable from the start (the coverage denominator).
    pub fn reachable_cells(&self) -> u32 {
        self.reachable_cells
    }
    /// Running totals of this episode.
    pub fn episode(&self) -> &EpisodeStats {
        &self.episode
    }
    /// The occupancy map built so far.
    pub fn occupancy(&self) -> &OccupancyMap {
        &self.map
    }
    /// The current world.
    pub fn world(&self) -> &World {
        &self.world
    }
    /// The beam layout.
    pub fn beams(&self) -> &BeamLayout {
        &self.layout
    }
    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }
}

/// What the path follower and the collision monitor read of the env.
impl Sensing for Env {
    fn robot(&self) -> &RobotConfig {
        &self.config.robot
    }
    fn pose(&self) -> &Pose {
        &self.pose
    }
    fn beams(&self) -> &BeamLayout {
        &self.layout
    }
    fn ranges_m(&self) -> &[f64] {
        &self.ranges_m
    }
}

/// K envs stepped together, on the calling thread or across a rayon pool.
pub struct BatchEnv {
    envs: Vec<Env>,
    pool: Option<rayon::ThreadPool>,
}

impl BatchEnv {
    /// `envs` stepped on `threads` threads (1 = the calling thread, no pool).
    pub fn new(envs: Vec<Env>, threads: usize) -> Result<Self, rayon::ThreadPoolBuildError> {
        let pool = if threads > 1 { Some(rayon::ThreadPoolBuilder::new().num_threads(threads).build()?) } else { None };
        Ok(Self { envs, pool })
    }
    /// Number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }
    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }
    /// The envs.
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }
    /// The envs, mutably (to reset one).
    pub fn envs_mut(&mut self) -> &mut [Env] {
        &mut self.envs
    }
    /// Steps env `i` with `actions[i]`, writing its result to `outcomes[i]` (an env's error
    /// does not stop the others).
    pub fn step(&mut self, actions: &[[f32; 2]], outcomes: &mut [Result<StepOutcome, StepError>]) {
        assert_eq!(actions.len(), self.envs.len(), "one action per env");
        assert_eq!(outcomes.len(), self.envs.len(), "one outcome slot per env");
        match &self.pool {
            None => {
                for ((env, action), out) in self.envs.iter_mut().zip(actions).zip(outcomes.iter_mut()) {
                    *out = env.step(*action);
                }
            }
            Some(pool) => {
                use rayon::prelude::*;
                let envs = &mut self.envs;
                pool.install(|| {
                    envs.par_iter_mut().zip(actions.par_iter()).zip(outcomes.par_iter_mut()).for_each(
                        |((env, action), out)| {
                            *out = env.step(*action);
                        },
                    )
                });
            }
        }
    }
    /// Copies every env's observation into `out` (K x observation length, env-major).
    pub fn observations(&self, out: &mut [f32]) {
        let mut offset = 0;
        for env in &self.envs {
            let obs = env.observation();
            out[offset..offset + obs.len()].copy_from_slice(obs);
            offset += obs.len();
        }
    }
}
