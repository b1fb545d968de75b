//! Classical explorers on the same robot, laser, map and limits as the learned policy (paper.md,
//! "Comparison methods"): frontier-based exploration (nearest and largest frontier), the GWO
//! waypoint explorer and a random walk with collision avoidance. Each sees only what the policy
//! could: the robot's pose, its latest scan and the occupancy map it built ([`crate::plan`]).
//!
//! All of them drive through [`PathFollower`], which respects the robot's v and w limits.

use crate::env::Env;
pub use crate::follow::{arc_is_clear, bearing, wrap, FeatureGuide, PathFollower, GUIDE_CLEAR_M, GUIDE_CONE_RAD};
use crate::plan::{GoalProgress, Planner};
pub use crate::plan::{GAIN_OFFSET_M, GAIN_RAYS, GAIN_SAME_GOAL_CELLS, STICKY_MARGIN_M};
use nalgebra::{Point2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
            // A full search's choice, searching as far as it needs.
            FrontierChoice::Gain => {
                self.planner.gain_choice(&at, None, env.beams().max_range_m(), GAIN_RAYS, GAIN_OFFSET_M)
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
            let Some(goal) = self.choose(env) else {
                // Only dropped or closed frontiers left: choose again among them (as the env's
                // features do) rather than spin for the rest of the episode.
                if self.planner.give_back_dropped(env.occupancy()) {
                    self.goal = None;
                    self.progress.reset();
                    continue;
                }
                break;
            };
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
