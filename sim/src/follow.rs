//! The path follower every explorer drives through ([`PathFollower`]): its control law, the
//! check of the arc ahead against the latest scan ([`arc_is_clear`], also the env's collision
//! monitor), and the same control law read back from an observation's frontier features
//! ([`FeatureGuide`]). It sees the robot through [`Sensing`] (what an [`crate::env::Env`]
//! knows: limits, pose, beams), so the env and the explorers both use it without depending on
//! each other.

use crate::config::RobotConfig;
use crate::laser::BeamLayout;
use crate::robot::Pose;
use nalgebra::Point2;
use std::f64::consts::PI;

/// What the follower reads of the robot: its limits, its pose and its latest scan.
/// [`crate::env::Env`] implements it.
pub trait Sensing {
    /// The robot's limits.
    fn robot(&self) -> &RobotConfig;
    /// The robot's pose.
    fn pose(&self) -> &Pose;
    /// The beam layout.
    fn beams(&self) -> &BeamLayout;
    /// The latest beam ranges, metres (no return = max range).
    fn ranges_m(&self) -> &[f64];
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

/// The heading from `pose` to `target`, relative to the robot's heading, radians.
pub fn bearing(pose: &Pose, target: &Point2<f64>) -> f64 {
    let offset = target - Point2::from(pose.translation.vector);
    wrap(offset.y.atan2(offset.x) - pose.rotation.angle())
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
    /// The action towards `target` from the robot's current pose (an [`crate::env::Env`]).
    pub fn action(&self, env: &(impl Sensing + ?Sized), target: &Point2<f64>) -> [f32; 2] {
        let robot = env.robot();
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
    pub fn steer(&self, robot: &RobotConfig, error_rad: f64, distance_m: f64) -> (f64, f64) {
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
fn never_still(robot: &RobotConfig, v: f64, w: f64, error_rad: f64) -> [f32; 2] {
    if v <= 1e-6 && w.abs() < 1e-3 {
        let turn = if error_rad < 0.0 { -robot.w_max_radps } else { robot.w_max_radps };
        return [v as f32, turn as f32];
    }
    [v as f32, w as f32]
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
pub fn arc_is_clear(env: &(impl Sensing + ?Sized), v: f64, w: f64, margin_m: f64) -> bool {
    let robot = env.robot();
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
    robot: RobotConfig,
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
