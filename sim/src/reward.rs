//! The step reward: paper Eq. 9 and this project's extra terms, in one pure function.

use crate::config::{RewardConfig, RobotConfig};

/// What one step's reward depends on, gathered by [`crate::env::Env::step`] after the step's
/// scan.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RewardInputs {
    /// v_t: the linear velocity driven, m/s (the command clamped to the robot's bounds and
    /// slowed by the collision monitor, `robot.safety_margin_m`).
    pub v_mps: f64,
    /// w_t: the angular velocity driven, rad/s (clamped to +-w_max).
    pub w_radps: f64,
    /// s_t: the shortest beam range this step, metres (max range when nothing returned).
    pub shortest_range_m: f64,
    /// E_t: the explored segment this step (fall of the map's probability mass), in cells.
    pub explored: f64,
    /// Path-length progress towards the frontier the features pointed at in the previous step,
    /// metres (0 without `observation.frontier` or without a frontier).
    pub frontier_progress_m: f64,
    /// The robot is found bumped on this step (the episode ends).
    pub bumped: bool,
    /// This step reached `episode.explored_coverage` (and did not bump).
    pub explored_now: bool,
}

/// The reward r_t of one step, term by term (`robot` gives v_max, w_max and the period):
///
/// 1. paper Eq. 9, r = k v_t + q w_t^2 + d s_t + f E_t (`k_linear`, `q_angular`, `d_range`,
///    `f_explored`), or r = `collision_penalty` instead when `bumped`;
/// 2. r -= `step_cost`;
/// 3. with `frontier_progress` > 0: r += `frontier_progress` x progress / (|v_max| x step_s),
///    the progress in full-speed periods (the divisor at least 1e-9);
/// 4. with `arc_penalty` > 0: r -= `arc_penalty` x |v / v_max| x |w / w_max| (|v_max| and
///    |w_max| at least 1e-9);
/// 5. with `clearance_m` > 0 and s_t < `clearance_m`: r -= `clearance_penalty` x
///    (`clearance_m` - s_t) / `clearance_m`;
/// 6. when `explored_now`: r += `explored_bonus`.
///
/// The paper's preset has every term beyond Eq. 9 at 0. The floating-point operations are
/// those of the step as it always computed them, in the same order: rewards (and trained
/// policies) do not change.
pub fn reward(config: &RewardConfig, robot: &RobotConfig, terms: &RewardInputs) -> f64 {
    let r = config;
    let (v, w) = (terms.v_mps, terms.w_radps);
    // Paper Eq. 9: r_t = k v_t + q w_t^2 + d s_t + f E_t; a bump ends the episode with the penalty.
    let mut reward = if terms.bumped {
        r.collision_penalty
    } else {
        r.k_linear * v + r.q_angular * w * w + r.d_range * terms.shortest_range_m + r.f_explored * terms.explored
    };
    // Extensions beyond Eq. 9 (all 0 in the paper's preset).
    reward -= r.step_cost;
    if r.frontier_progress > 0.0 {
        let full = robot.v_max_mps.abs() * robot.step_s;
        reward += r.frontier_progress * terms.frontier_progress_m / full.max(1e-9);
    }
    if r.arc_penalty > 0.0 {
        let (v_max, w_max) = (robot.v_max_mps.abs().max(1e-9), robot.w_max_radps.abs().max(1e-9));
        reward -= r.arc_penalty * (v / v_max).abs() * (w / w_max).abs();
    }
    if r.clearance_m > 0.0 && terms.shortest_range_m < r.clearance_m {
        reward -= r.clearance_penalty * (r.clearance_m - terms.shortest_range_m) / r.clearance_m;
    }
    if terms.explored_now {
        reward += r.explored_bonus;
    }
    reward
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }

    #[test]
    fn the_papers_terms_alone() {
        // Paper weights: 0.75 v - 1.25 w^2 + 0.07 s + 0.0013 E, nothing else.
        let (reward_config, robot) = (RewardConfig::default(), RobotConfig::default());
        let terms =
            RewardInputs { v_mps: 0.4, w_radps: 0.2, shortest_range_m: 2.0, explored: 100.0, ..Default::default() };
        // 0.3 - 0.05 + 0.14 + 0.13
        close(reward(&reward_config, &robot, &terms), 0.52);
        // A bump is the collision penalty alone.
        close(reward(&reward_config, &robot, &RewardInputs { bumped: true, ..terms }), -10.0);
    }

    #[test]
    fn every_extra_term_on_hand_computed_numbers() {
        let robot = RobotConfig { v_max_mps: 0.4, w_max_radps: 0.4, step_s: 1.0, ..RobotConfig::default() };
        let config = RewardConfig {
            k_linear: -0.8,
            q_angular: -0.2,
            d_range: 0.0,
            f_explored: 0.005,
            collision_penalty: -10.0,
            explored_bonus: 20.0,
            step_cost: 0.08,
            clearance_m: 0.35,
            clearance_penalty: 0.3,
            frontier_progress: 0.5,
            arc_penalty: 0.2,
        };
        let terms = RewardInputs {
            v_mps: 0.2,
            w_radps: -0.1,
            shortest_range_m: 0.21,
            explored: 40.0,
            frontier_progress_m: 0.3,
            bumped: false,
            explored_now: false,
        };
        // Eq. 9: -0.16 - 0.002 + 0 + 0.2 = 0.038; step cost 0.08 -> -0.042; progress 0.5 x 0.3 /
        // 0.4 = 0.375 -> 0.333; arc 0.2 x 0.5 x 0.25 = 0.025 -> 0.308; clearance 0.3 x 0.14 /
        // 0.35 = 0.12 -> 0.188.
        close(reward(&config, &robot, &terms), 0.188);
        // The step that finishes the room adds the bonus.
        close(reward(&config, &robot, &RewardInputs { explored_now: true, ..terms }), 20.188);
        // Clear of the clearance distance, no clearance term: 0.308 (s does not enter Eq. 9 at d 0).
        close(reward(&config, &robot, &RewardInputs { shortest_range_m: 0.35, ..terms }), 0.308);
        // Bumped: -10 - 0.08 + 0.375 - 0.025 - 0.12 = -9.85 (the extra terms still apply).
        close(reward(&config, &robot, &RewardInputs { bumped: true, ..terms }), -9.85);
    }
}
