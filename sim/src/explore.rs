//! Classical explorers on the same robot, laser, map and limits as the learned policy (paper.md,
//! "Comparison methods"): frontier-based exploration (nearest and largest frontier), the GWO
//! waypoint explorer and a random walk with collision avoidance. Each sees only what the policy
//! could: the robot's pose, its latest scan and the occupancy map it built ([`crate::plan`]).
//!
//! All of them drive through [`PathFollower`], which respects the robot's v and w limits.

use crate::env::Env;
use crate::plan::{GoalProgress, Planner};
use crate::robot::Pose;
use nalgebra::{Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Something that chooses the robot's `[v, w]` from what the robot knows.
pub trait Explorer: Send {
    /// A short name (`frontier-nearest`, `gwo`, ...).
    fn name(&self) -> &'static str;
    /// Called after every `env.reset`.
    fn reset(&mut self, env: &Env, seed: u64);
    /// The next action.
    fn act(&mut self, env: &Env) -> [f32; 2];
}

/// The explorers by name, for command lines.
pub const EXPLORERS: &[&str] = &["frontier-nearest", "frontier-largest", "frontier-gain", "gwo", "random", "follower"];

/// Builds an explorer by name (see [`EXPLORERS`]).
pub fn by_name(name: &str, env: &Env) -> Option<Box<dyn Explorer>> {
    Some(match name {
        "frontier-nearest" | "frontier" => Box::new(FrontierExplorer::new(env, FrontierChoice::Nearest)),
        "frontier-largest" => Box::new(FrontierExplorer::new(env, FrontierChoice::Largest)),
        "frontier-gain" => Box::new(FrontierExplorer::new(env, FrontierChoice::Gain)),
        "gwo" => Box::new(GwoExplorer::new(env, GwoParams::default())),
        "random" => Box::new(RandomWalk::default()),
        "follower" => Box::new(FeatureFollower),
        _ => return None,
    })
}

/// Wraps an angle into (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Turns towards a target point and drives at it within the robot's limits: w steers the
/// heading error away within one control period (clamped to w_max); v is v_max scaled by the
/// cosine of the error, zero when the error exceeds `turn_in_place_rad`, and slowed so the robot
/// does not overshoot the target or close on an obstacle ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathFollower {
    /// Heading error above which the robot turns on the spot, radians.
    pub turn_in_place_rad: f64,
    /// Ahead-of-robot clearance below which v drops to zero, metres (beyond the radius).
    pub stop_clearance_m: f64,
}

impl Default for PathFollower {
    fn default() -> Self {
        Self { turn_in_place_rad: 0.7, stop_clearance_m: 0.04 }
    }
}

impl PathFollower {
    /// The action towards `target` from the env's current pose.
    pub fn action(&self, env: &Env, target: &Point2<f64>) -> [f32; 2] {
        let robot = &env.config().robot;
        let pose = env.pose();
        let offset = target - Point2::from(pose.translation.vector);
        let distance = offset.norm();
        let error = bearing(pose, target);
        let (mut v, w) = self.steer(robot, error, distance);
        if v > 1e-6 && !arc_is_clear(env, v, w, self.stop_clearance_m) {
            // Blocked: among a small window of slower and more turning arcs, take the clear one
            // that ends nearest the target (it slides along the obstacle).
            let (local_x, local_y) = {
                let (c, s) = (pose.rotation.cos_angle(), pose.rotation.sin_angle());
                (c * offset.x + s * offset.y, -s * offset.x + c * offset.y)
            };
            let mut best: Option<(f64, f64, f64)> = None;
            for vi in 1..=8 {
                let cv = robot.v_max_mps * vi as f64 / 8.0;
                for wi in -4..=4 {
                    let cw = robot.w_max_radps * wi as f64 / 4.0;
                    if !arc_is_clear(env, cv, cw, self.stop_clearance_m) {
                        continue;
                    }
                    let (x, y) = arc_end(cv, cw, robot.step_s);
                    let d = ((local_x - x).powi(2) + (local_y - y).powi(2)).sqrt();
                    if best.is_none_or(|(bd, _, _)| d < bd) {
                        best = Some((d, cv, cw));
                    }
                }
            }
            match best {
                Some((d, cv, cw)) if d < distance => return [cv as f32, cw as f32],
                _ => v = robot.v_min_mps.max(0.0).min(robot.v_max_mps),
            }
        }
        never_still(robot, v, w, error)
    }

    /// The control law without the obstacle check: `(v, w)` for a heading error `error_rad` and
    /// a target `distance_m` away. w takes the error away within one period (clamped to
    /// w_max); v is v_max by the error's cosine, slowed not to overshoot, 0 past
    /// `turn_in_place_rad`.
    pub fn steer(&self, robot: &crate::config::RobotConfig, error_rad: f64, distance_m: f64) -> (f64, f64) {
        let w = (error_rad / robot.step_s).clamp(-robot.w_max_radps, robot.w_max_radps);
        let v = if error_rad.abs() > self.turn_in_place_rad {
            0.0
        } else {
            robot.v_max_mps * error_rad.cos() * (distance_m / (robot.v_max_mps * robot.step_s)).min(1.0)
        };
        (v.clamp(robot.v_min_mps, robot.v_max_mps), w)
    }
}

/// `[v, w]`, except that standing still (a bump after a few periods) becomes a turn towards the
/// error's side at full w.
fn never_still(robot: &crate::config::RobotConfig, v: f64, w: f64, error_rad: f64) -> [f32; 2] {
    if v <= 1e-6 && w.abs() < 1e-3 {
        let turn = if error_rad < 0.0 { -robot.w_max_radps } else { robot.w_max_radps };
        return [v as f32, turn as f32];
    }
    [v as f32, w as f32]
}

/// Half-angle of the cone ahead checked by [`FeatureGuide::is_clear`], radians (45 degrees).
pub const GUIDE_CONE_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// Range below which a beam in the cone makes an observation not clear, metres: the robot's
/// radius plus a period at full speed, and a few centimetres.
pub const GUIDE_CLEAR_M: f64 = 0.6;

/// The [`PathFollower`]'s command read back from an observation's frontier features (bearing to
/// the lookahead point on the path to the nearest frontier, and the path length): a guide action
/// for every stored transition, computed where only the observation is at hand (the learner's
/// behaviour-cloning term, `agent.guide_weight`). It leaves out what the features do not carry:
/// the follower's check of the arc ahead (the env's collision monitor slows v anyway) and the
/// frontier explorer's look into the unknown at an arrived goal. Where those matter, near an
/// obstacle ahead, [`FeatureGuide::is_clear`] is false.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureGuide {
    /// Index of the first frontier feature (the beams come first).
    first: usize,
    /// The beams within [`GUIDE_CONE_RAD`] of the heading, `[low, high)`.
    cone: (usize, usize),
    /// A beam's range, metres, per observation unit (the observation is range / max range).
    max_range_m: f64,
    /// Observation length.
    obs_dim: usize,
    lookahead_m: f64,
    distance_scale_m: f64,
    robot: crate::config::RobotConfig,
    follower: PathFollower,
}

impl FeatureGuide {
    /// The guide for observations of `config`; `None` without frontier features.
    pub fn new(config: &crate::config::SimConfig) -> Option<Self> {
        let o = &config.observation;
        let beams =
            crate::laser::BeamLayout::new(config.laser.beams as usize, config.laser.fov_deg, config.laser.max_range_m);
        let inside: Vec<usize> = (0..beams.beams()).filter(|&k| beams.offset_rad(k).abs() <= GUIDE_CONE_RAD).collect();
        let cone = (inside.first().copied().unwrap_or(0), inside.last().map_or(0, |k| k + 1));
        o.frontier.then(|| Self {
            first: config.laser.beams as usize,
            cone,
            max_range_m: config.laser.max_range_m,
            obs_dim: config.observation_dim(),
            lookahead_m: o.lookahead_m,
            distance_scale_m: o.distance_scale_m,
            robot: config.robot.clone(),
            follower: PathFollower::default(),
        })
    }

    /// Whether the guide is worth following here: nothing within [`GUIDE_CLEAR_M`] of the robot
    /// in the laser's cone of [`GUIDE_CONE_RAD`] either side of the heading (closer to an
    /// obstacle the follower would slide along it or stop), and the path not behind the robot
    /// (more than 90 degrees off, where the turn's side flips with the least change of heading:
    /// left, right, left, ... on the spot).
    pub fn is_clear(&self, obs: &[f32]) -> bool {
        let ahead = obs[self.first + 1] >= 0.0; // cos of the bearing
        ahead && self.is_clear_ahead(obs)
    }

    /// The first half of [`FeatureGuide::is_clear`]: nothing within [`GUIDE_CLEAR_M`] in the
    /// cone, wherever the path is.
    pub fn is_clear_ahead(&self, obs: &[f32]) -> bool {
        obs[self.cone.0..self.cone.1].iter().all(|&r| r as f64 * self.max_range_m >= GUIDE_CLEAR_M)
    }

    /// The follower's `[v, w]` for one observation, `None` when the features show no frontier
    /// ([`crate::config::NO_FRONTIER_FEATURES`]). Panics when `obs` is not of the config's length.
    pub fn action(&self, obs: &[f32]) -> Option<[f32; 2]> {
        assert_eq!(obs.len(), self.obs_dim, "an observation of the guide's config");
        let features = &obs[self.first..self.first + crate::config::FRONTIER_FEATURES];
        if features == crate::config::NO_FRONTIER_FEATURES {
            return None;
        }
        let error = (features[0] as f64).atan2(features[1] as f64);
        let distance_m = (features[2] as f64 * self.distance_scale_m).min(self.lookahead_m);
        let (v, w) = self.follower.steer(&self.robot, error, distance_m);
        Some(never_still(&self.robot, v, w, error))
    }
}

/// Robot-frame position after driving `[v, w]` for `t` seconds from the origin, heading +x.
fn arc_end(v: f64, w: f64, t: f64) -> (f64, f64) {
    if w.abs() < 1e-9 {
        (v * t, 0.0)
    } else {
        ((v / w) * (w * t).sin(), (v / w) * (1.0 - (w * t).cos()))
    }
}

/// Whether driving `[v, w]` for one period keeps the robot's disk (plus `margin_m`) off every
/// point the latest scan hit, checked at eight points along the arc. Where the robot is already
/// closer than that, the arc may close in by at most 3 cm and never within 2 cm of contact (so
/// it can slide along an obstacle or turn away from it).
pub fn arc_is_clear(env: &Env, v: f64, w: f64, margin_m: f64) -> bool {
    let robot = &env.config().robot;
    let layout = env.beams();
    let max_range = layout.max_range_m();
    let mut hits = [(0.0f64, 0.0f64); 1024];
    let mut n = 0;
    let mut now = f64::INFINITY;
    for (b, &r) in env.ranges_m().iter().enumerate().take(hits.len()) {
        if r < max_range - 1e-9 && r < robot.v_max_mps.abs() * robot.step_s + robot.radius_m + margin_m + 0.5 {
            let a = layout.offset_rad(b);
            hits[n] = (r * a.cos(), r * a.sin());
            n += 1;
            now = now.min(r);
        }
    }
    // Closer than the margin already: allow a little closing, never contact.
    let bound = (robot.radius_m + margin_m).min((now - 0.03).max(robot.radius_m + 0.02));
    for k in 1..=8 {
        let (x, y) = arc_end(v, w, robot.step_s * k as f64 / 8.0);
        for &(px, py) in &hits[..n] {
            if (px - x).powi(2) + (py - y).powi(2) < bound * bound {
                return false;
            }
        }
    }
    true
}

/// The shortest beam within `half_angle_rad` of the heading, metres.
pub fn front_range_m(env: &Env, half_angle_rad: f64) -> f64 {
    let layout = env.beams();
    let mut best = layout.max_range_m();
    for (k, r) in env.ranges_m().iter().enumerate() {
        if layout.offset_rad(k).abs() <= half_angle_rad {
            best = best.min(*r);
        }
    }
    best
}

/// A frontier goal is kept until another is this much nearer, metres.
pub const STICKY_MARGIN_M: f64 = 1.0;

/// The gain choice's path-length offset, metres ([`Planner::gain_frontier`]).
pub const GAIN_OFFSET_M: f64 = 1.0;

/// Rays of the gain choice's visibility scan from each frontier goal.
pub const GAIN_RAYS: usize = 32;

/// In the frontier features, a gain choice within this many planning cells (Chebyshev) of the
/// last goal is the same goal for the stall and arrival rules.
pub const GAIN_SAME_GOAL_CELLS: usize = 2;

/// How the frontier explorer picks among frontier clusters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrontierChoice {
    /// The cluster with the shortest path (Yamauchi 1997).
    Nearest,
    /// The cluster with the most frontier cells (ties: nearer).
    Largest,
    /// The cluster with the most unobserved cells in laser range of its goal per metre of path
    /// ([`Planner::gain_frontier`], offset [`GAIN_OFFSET_M`]), chosen afresh every period.
    Gain,
}

/// Frontier-based exploration (Yamauchi 1997, as explore_lite does it): replans every period on
/// the robot's map, drives along the path to the chosen frontier, and blacklists a goal it
/// cannot get closer to within `patience` periods or that stays a frontier once reached.
#[derive(Debug, Clone)]
pub struct FrontierExplorer {
    planner: Planner,
    choice: FrontierChoice,
    follower: PathFollower,
    path: Vec<usize>,
    goal: Option<usize>,
    progress: GoalProgress,
    anchor: Point2<f64>,
    still: u32,
    /// Periods without getting closer to the goal before it is blacklisted.
    pub patience: u32,
    /// Path lookahead of the follower, metres.
    pub lookahead_m: f64,
}

impl FrontierExplorer {
    /// A frontier explorer for `env`'s map.
    pub fn new(env: &Env, choice: FrontierChoice) -> Self {
        Self {
            planner: Planner::new(&env.world().truth, 0.2),
            choice,
            follower: PathFollower::default(),
            path: Vec::new(),
            goal: None,
            progress: GoalProgress::default(),
            anchor: Point2::origin(),
            still: 0,
            patience: 8,
            lookahead_m: 0.8,
        }
    }

    fn choose(&mut self, env: &Env) -> Option<usize> {
        let at = Point2::from(env.pose().translation.vector);
        match self.choice {
            FrontierChoice::Nearest => {
                self.planner.search_near(&at, self.goal, STICKY_MARGIN_M);
                self.planner.nearest_frontier_sticky(self.goal, STICKY_MARGIN_M)
            }
            FrontierChoice::Largest => {
                self.planner.search(&at, false);
                let frontiers = self.planner.frontiers();
                frontiers
                    .iter()
                    .max_by(|a, b| a.size.cmp(&b.size).then(b.distance_m.total_cmp(&a.distance_m)))
                    .map(|f| f.goal)
            }
            FrontierChoice::Gain => {
                self.planner.search(&at, false);
                self.planner.gain_frontier(env.beams().max_range_m(), GAIN_RAYS, GAIN_OFFSET_M)
            }
        }
    }
}

impl Explorer for FrontierExplorer {
    fn name(&self) -> &'static str {
        match self.choice {
            FrontierChoice::Nearest => "frontier-nearest",
            FrontierChoice::Largest => "frontier-largest",
            FrontierChoice::Gain => "frontier-gain",
        }
    }

    fn reset(&mut self, env: &Env, _seed: u64) {
        if !self.planner.fits(&env.world().truth) {
            self.planner = Planner::new(&env.world().truth, self.planner.cell_m());
        }
        self.planner.clear_blacklist();
        self.goal = None;
        self.progress.reset();
    }

    fn act(&mut self, env: &Env) -> [f32; 2] {
        self.planner.update(env.occupancy());
        let at = Point2::from(env.pose().translation.vector);
        if (at - self.anchor).norm() > 0.15 {
            self.anchor = at;
            self.still = 0;
        } else {
            self.still += 1;
        }
        if self.still > self.patience {
            // Going nowhere: the way ahead is too tight. Close it and plan around it.
            self.planner.close_path_ahead(&self.path, 0.6);
            self.goal = None;
            self.still = 0;
        }
        // Bounded: each round blacklists a goal or returns.
        for _ in 0..4 {
            let Some(goal) = self.choose(env) else { break };
            if self.goal != Some(goal) {
                self.goal = Some(goal);
                self.progress.reset();
            }
            let distance_m = self.planner.distance_m(goal).unwrap_or(f64::INFINITY);
            let stalled = self.progress.observe(distance_m);
            let reached = distance_m < 0.5 * self.planner.cell_m();
            if stalled > self.patience || (reached && stalled > 2) {
                self.planner.blacklist(goal, 2);
                self.goal = None;
                continue;
            }
            if let Some(target) = self.planner.lookahead(goal, self.lookahead_m, &mut self.path) {
                let target = if reached { frontier_view_point(&self.planner, goal) } else { target };
                return self.follower.action(env, &target);
            }
        }
        spin(env)
    }
}

/// At a frontier goal, look at its unknown side: the centroid of unknown neighbours.
fn frontier_view_point(planner: &Planner, goal: usize) -> Point2<f64> {
    let w = planner.width();
    let c = planner.center(goal);
    let mut sum = Vector2::zeros();
    let mut n = 0.0;
    for m in [goal - 1, goal + 1, goal - w, goal + w] {
        if planner.unknown_cells(m) > 0 && !planner.is_occupied(m) {
            sum += planner.center(m) - c;
            n += 1.0;
        }
    }
    if n == 0.0 {
        return c;
    }
    c + sum / n * 4.0
}

/// The path follower steering at the point the env's frontier features point at
/// ([`Env::follower_command`]), nothing learned: what the features alone are worth. Needs
/// `observation.frontier`; with no frontier to go to it turns on the spot.
#[derive(Debug, Clone, Copy, Default)]
pub struct FeatureFollower;

impl Explorer for FeatureFollower {
    fn name(&self) -> &'static str {
        "follower"
    }

    fn reset(&mut self, _env: &Env, _seed: u64) {}

    fn act(&mut self, env: &Env) -> [f32; 2] {
        match env.follower_command() {
            Some([v, w]) => [v as f32, w as f32],
            None => spin(env),
        }
    }
}

/// Turning on the spot (never a bump): what an explorer does with nothing left to explore.
fn spin(env: &Env) -> [f32; 2] {
    let robot = &env.config().robot;
    [robot.v_min_mps as f32, robot.w_max_radps as f32]
}

/// Grey wolf optimiser settings of the GWO explorer.
#[derive(Debug, Clone, Copy)]
pub struct GwoParams {
    /// Wolves (candidate waypoints).
    pub wolves: usize,
    /// Iterations per waypoint choice.
    pub iterations: usize,
    /// Fitness lost per metre of path, in unknown map cells.
    pub cells_per_metre: f64,
    /// Rays of the simulated scan from a candidate waypoint.
    pub rays: usize,
    /// Periods without getting closer before the waypoint is abandoned.
    pub patience: u32,
}

impl Default for GwoParams {
    fn default() -> Self {
        Self { wolves: 20, iterations: 25, cells_per_metre: 30.0, rays: 24, patience: 8 }
    }
}

/// GWO waypoint exploration (the paper's comparison): grey wolves are candidate waypoints; a
/// wolf's fitness is the unknown map cells a scan from it would see on the robot's map minus
/// `cells_per_metre` times the path length to it (unreachable wolves score nothing); the robot
/// drives to the alpha wolf's waypoint and repeats once there.
#[derive(Debug, Clone)]
pub struct GwoExplorer {
    planner: Planner,
    params: GwoParams,
    follower: PathFollower,
    rng: ChaCha8Rng,
    path: Vec<usize>,
    goal: Option<usize>,
    progress: GoalProgress,
}

impl GwoExplorer {
    /// A GWO explorer for `env`'s map.
    pub fn new(env: &Env, params: GwoParams) -> Self {
        Self {
            planner: Planner::new(&env.world().truth, 0.2),
            params,
            follower: PathFollower::default(),
            rng: ChaCha8Rng::seed_from_u64(0),
            path: Vec::new(),
            goal: None,
            progress: GoalProgress::default(),
        }
    }

    fn fitness(&self, p: &Point2<f64>, range_m: f64) -> f64 {
        let Some(c) = self.planner.cell_of(p) else { return f64::NEG_INFINITY };
        let Some(d) = self.planner.distance_m(c) else { return f64::NEG_INFINITY };
        if !self.planner.is_traversable(c) {
            return f64::NEG_INFINITY;
        }
        self.planner.visible_unknown(p, range_m, self.params.rays) as f64 - self.params.cells_per_metre * d
    }

    /// Runs the optimiser; returns the alpha wolf's cell if it sees anything unknown.
    fn optimise(&mut self, env: &Env) -> Option<usize> {
        let range_m = env.beams().max_range_m();
        let (low, high) = env.world().truth.bounds_m();
        let at = Point2::from(env.pose().translation.vector);
        let n = self.params.wolves.max(3);
        let mut wolves: Vec<Point2<f64>> = (0..n)
            .map(|_| Point2::new(self.rng.random_range(low.x..high.x), self.rng.random_range(low.y..high.y)))
            .collect();
        let mut leaders = [(f64::NEG_INFINITY, at); 3];
        for t in 0..self.params.iterations {
            for w in &wolves {
                let f = self.fitness(w, range_m);
                if f > leaders[0].0 {
                    leaders = [(f, *w), leaders[0], leaders[1]];
                } else if f > leaders[1].0 {
                    leaders = [leaders[0], (f, *w), leaders[1]];
                } else if f > leaders[2].0 {
                    leaders[2] = (f, *w);
                }
            }
            let a = 2.0 - 2.0 * t as f64 / self.params.iterations as f64;
            for w in wolves.iter_mut() {
                let mut next = Vector2::zeros();
                for (_, leader) in &leaders {
                    let r1: f64 = self.rng.random();
                    let r2: f64 = self.rng.random();
                    let (a1, c1) = (2.0 * a * r1 - a, 2.0 * r2);
                    let r3: f64 = self.rng.random();
                    let r4: f64 = self.rng.random();
                    let (a2, c2) = (2.0 * a * r3 - a, 2.0 * r4);
                    let d = Vector2::new((c1 * leader.x - w.x).abs(), (c2 * leader.y - w.y).abs());
                    next += Vector2::new(leader.x - a1 * d.x, leader.y - a2 * d.y);
                }
                let next = next / 3.0;
                *w = Point2::new(next.x.clamp(low.x, high.x - 1e-9), next.y.clamp(low.y, high.y - 1e-9));
            }
        }
        let (f, best) = leaders[0];
        if !f.is_finite() || self.planner.visible_unknown(&best, range_m, self.params.rays) == 0 {
            return None;
        }
        self.planner.cell_of(&best)
    }
}

impl Explorer for GwoExplorer {
    fn name(&self) -> &'static str {
        "gwo"
    }

    fn reset(&mut self, env: &Env, seed: u64) {
        if !self.planner.fits(&env.world().truth) {
            self.planner = Planner::new(&env.world().truth, self.planner.cell_m());
        }
        self.rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6777_6f00);
        self.goal = None;
    }

    fn act(&mut self, env: &Env) -> [f32; 2] {
        self.planner.update(env.occupancy());
        let at = Point2::from(env.pose().translation.vector);
        self.planner.search(&at, false);
        let range_m = env.beams().max_range_m();
        if let Some(goal) = self.goal {
            let d = self.planner.distance_m(goal).unwrap_or(f64::INFINITY);
            let stalled = self.progress.observe(d);
            let seen = self.planner.visible_unknown(&self.planner.center(goal), range_m, self.params.rays) == 0;
            if d < 0.3 || d == f64::INFINITY || stalled > self.params.patience || seen {
                self.goal = None;
            }
        }
        if self.goal.is_none() {
            self.goal = self.optimise(env);
            self.progress.reset();
            if self.goal.is_none() {
                // Nothing unknown in view of any wolf: fall back to the nearest frontier.
                self.goal = self.planner.search(&at, true);
                self.planner.search(&at, false);
            }
        }
        if let Some(goal) = self.goal {
            if let Some(target) = self.planner.lookahead(goal, 0.8, &mut self.path) {
                return self.follower.action(env, &target);
            }
        }
        spin(env)
    }
}

/// A random walk with collision avoidance: straight at full speed with a little heading noise;
/// when the way ahead is short, turn on the spot towards the more open side for a few periods.
#[derive(Debug, Clone)]
pub struct RandomWalk {
    rng: ChaCha8Rng,
    turning: u32,
    direction: f64,
    /// Ahead clearance that triggers a turn, metres beyond the robot's radius.
    pub clearance_m: f64,
}

impl Default for RandomWalk {
    fn default() -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(0), turning: 0, direction: 1.0, clearance_m: 0.45 }
    }
}

impl Explorer for RandomWalk {
    fn name(&self) -> &'static str {
        "random"
    }

    fn reset(&mut self, _env: &Env, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7261_6e64);
        self.turning = 0;
    }

    fn act(&mut self, env: &Env) -> [f32; 2] {
        let robot = &env.config().robot;
        let ahead = front_range_m(env, 0.6);
        if self.turning == 0 && ahead < robot.radius_m + self.clearance_m + robot.v_max_mps * robot.step_s {
            let layout = env.beams();
            let (mut left, mut right) = (0.0, 0.0);
            for (k, r) in env.ranges_m().iter().enumerate() {
                if layout.offset_rad(k) > 0.0 {
                    left += r;
                } else {
                    right += r;
                }
            }
            self.direction = if left >= right { 1.0 } else { -1.0 };
            self.turning = self.rng.random_range(2..=6);
        }
        if self.turning > 0 {
            self.turning -= 1;
            return [robot.v_min_mps as f32, (self.direction * robot.w_max_radps) as f32];
        }
        let w = self.rng.random_range(-0.5..=0.5) * robot.w_max_radps;
        [robot.v_max_mps as f32, w as f32]
    }
}

/// The heading from `pose` to `target`, relative to the robot's heading, radians.
pub fn bearing(pose: &Pose, target: &Point2<f64>) -> f64 {
    let offset = target - Point2::from(pose.translation.vector);
    wrap(offset.y.atan2(offset.x) - pose.rotation.angle())
}

/// Why an episode could not run.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The reset failed (a start in collision, say).
    #[error(transparent)]
    Reset(#[from] crate::env::ResetError),
    /// A step failed (cannot happen with finite actions on a reset env).
    #[error(transparent)]
    Step(#[from] crate::env::StepError),
}

/// Resets `env` with `seed` and `start`, resets `controller`, and steps until the episode ends
/// (bounded by the step budget). `on_step` is called after the reset with `None` and after
/// every step with the action and its outcome. Non-finite actions become `[0, 0]`.
pub fn run_episode_with(
    env: &mut Env,
    seed: u64,
    start: &crate::env::Start,
    controller: &mut dyn Explorer,
    mut on_step: impl FnMut(&Env, Option<([f32; 2], &crate::env::StepOutcome)>),
) -> Result<crate::env::EpisodeStats, EpisodeError> {
    env.reset(seed, start)?;
    controller.reset(env, seed);
    on_step(env, None);
    while env.episode().end.is_none() {
        let action = controller.act(env);
        let action = if action.iter().all(|a| a.is_finite()) { action } else { [0.0, 0.0] };
        let outcome = env.step(action)?;
        on_step(env, Some((action, &outcome)));
    }
    Ok(*env.episode())
}

/// [`run_episode_with`] without a per-step hook.
pub fn run_episode(
    env: &mut Env,
    seed: u64,
    start: &crate::env::Start,
    controller: &mut dyn Explorer,
) -> Result<crate::env::EpisodeStats, EpisodeError> {
    run_episode_with(env, seed, start, controller, |_, _| {})
}
