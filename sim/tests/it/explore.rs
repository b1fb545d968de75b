//! The planner on the robot's map, the frontier features and the classical explorers.

use crate::small_room;
use nalgebra::Point2;
use sim::config::{FrontierGoal, SimConfig};
use sim::env::{EndReason, Env, Start};
use sim::explore::{self, Explorer, PathFollower};
use sim::grid::GroundTruth;
use sim::occupancy::OccupancyMap;
use sim::plan::{GoalProgress, Planner, STALL_PROGRESS_M};

/// An empty room of `w x h` metres inside 0.2 m walls, 0.1 m cells.
fn open_room(w: f64, h: f64) -> GroundTruth {
    let (cw, ch) = ((w / 0.1).round() as usize + 4, (h / 0.1).round() as usize + 4);
    let mut occupied = vec![false; cw * ch];
    for y in 0..ch {
        for x in 0..cw {
            if x < 2 || y < 2 || x >= cw - 2 || y >= ch - 2 {
                occupied[y * cw + x] = true;
            }
        }
    }
    GroundTruth::new("open", cw, ch, 0.1, [-0.2, -0.2], occupied).unwrap()
}

fn run(env: &mut Env, explorer: &mut dyn Explorer, seed: u64) -> (f64, u32, Option<EndReason>) {
    env.reset(seed, &Start::Random).unwrap();
    explorer.reset(env, seed);
    while env.episode().end.is_none() {
        let a = explorer.act(env);
        env.step(a).unwrap();
    }
    (env.coverage(), env.episode().blocked_steps, env.episode().end)
}

#[test]
fn chamfer_distances_are_close_to_euclidean_in_a_seen_room() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, open_room(6.0, 4.0));
    let mut frontier = explore::by_name("frontier-nearest", &env).unwrap();
    let (coverage, _, _) = run(&mut env, frontier.as_mut(), 3);
    assert!(coverage >= 0.99, "room not explored: {coverage}");
    let mut planner = Planner::new(&env.world().truth, 0.2);
    planner.update(env.occupancy());
    let from = Point2::new(1.1, 1.1);
    assert_eq!(planner.search(&from, false), None);
    for to in [Point2::new(4.9, 1.1), Point2::new(4.5, 3.1), Point2::new(1.1, 3.1), Point2::new(3.1, 2.5)] {
        let cell = planner.cell_of(&to).unwrap();
        let geodesic = planner.distance_m(cell).expect("reachable in an empty room");
        let straight = (planner.center(cell) - planner.center(planner.cell_of(&from).unwrap())).norm();
        assert!(geodesic >= 0.99 * straight && geodesic <= 1.09 * straight, "{to}: {geodesic} vs {straight}");
    }
}

#[test]
fn a_seen_room_has_no_frontier_and_an_unseen_one_does() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, open_room(6.0, 4.0));
    env.reset(1, &Start::Random).unwrap();
    let mut planner = Planner::new(&env.world().truth, 0.2);
    planner.update(env.occupancy());
    let at = Point2::from(env.pose().translation.vector);
    let first = planner.search(&at, true).expect("a fresh map has frontiers");
    assert!(planner.is_frontier(first));
    planner.search(&at, false);
    assert!(!planner.frontiers().is_empty());
    // With the episode's explored rule off, the explorer keeps going until no frontier is left:
    // by then it has seen the whole room.
    let mut config = SimConfig::default();
    config.episode.explored_coverage = 1.0;
    config.episode.max_steps = 400;
    let mut env = Env::with_map(&config, open_room(6.0, 4.0));
    let mut frontier = explore::by_name("frontier-nearest", &env).unwrap();
    let (coverage, collisions, _) = run(&mut env, frontier.as_mut(), 1);
    assert_eq!(collisions, 0);
    assert!(coverage >= 0.995, "coverage {coverage}");
}

#[test]
fn the_gain_choice_passes_a_small_pocket_for_the_unseen_room_beyond() {
    // A 12 x 4 m room seen up to x = 3 m (its walls all seen), but for a 0.4 m pocket 1.2 m
    // from the robot: the nearest frontier is the pocket, the most unseen cells per metre lie
    // past x = 3 m, 2 m away.
    let config = SimConfig::default();
    let truth = open_room(12.0, 4.0);
    let mut map = OccupancyMap::new(&truth, &config.occupancy);
    let pocket = |x: f64, y: f64| (0.8..1.2).contains(&x) && (3.0..3.4).contains(&y);
    for iy in 0..truth.height() {
        for ix in 0..truth.width() {
            let c = truth.cell_center(ix, iy);
            let index = truth.index(ix, iy);
            if truth.is_occupied(index) {
                map.mark_hit(index);
            } else if c.x < 3.0 && !pocket(c.x, c.y) {
                map.mark_miss(index);
            }
        }
    }
    map.apply_scan();
    let mut planner = Planner::new(&truth, 0.2);
    planner.update(&map);
    let at = Point2::new(1.0, 2.0);
    planner.search(&at, false);
    let nearest = planner.nearest_frontier_sticky(None, 0.0).expect("frontiers");
    let near = planner.center(nearest);
    assert!(pocket(near.x, near.y + 0.2) || pocket(near.x, near.y), "nearest at {near}");
    for offset_m in [0.1, 1.0, 10.0] {
        let goal = planner.gain_frontier(4.0, 32, offset_m).expect("frontiers");
        let g = planner.center(goal);
        assert!(g.x >= 2.6, "offset {offset_m}: gain goal at {g}");
        let d = planner.distance_m(goal).unwrap();
        assert!(d > planner.distance_m(nearest).unwrap(), "{d}");
    }
    // Once the room is seen there is nothing to choose.
    let mut seen = OccupancyMap::new(&truth, &config.occupancy);
    for index in 0..truth.cell_count() {
        if truth.is_occupied(index) {
            seen.mark_hit(index);
        } else {
            seen.mark_miss(index);
        }
    }
    seen.apply_scan();
    planner.update(&seen);
    planner.search(&at, false);
    assert_eq!(planner.gain_frontier(4.0, 32, 1.0), None);
    // The features' switch needs the features, and the offset must be positive.
    let mut bad = SimConfig::default();
    bad.observation.frontier_goal = FrontierGoal::Gain;
    let error = bad.validate("run.toml").unwrap_err().to_string();
    assert!(error.contains("observation.frontier_goal") && error.contains("needs observation.frontier"), "{error}");
    bad.observation.frontier = true;
    bad.observation.frontier_gain_offset_m = 0.0;
    let error = bad.validate("run.toml").unwrap_err().to_string();
    assert!(error.contains("observation.frontier_gain_offset_m"), "{error}");
    bad.observation.frontier_gain_offset_m = 1.0;
    bad.validate("run.toml").unwrap();
}

#[test]
fn a_robot_that_stays_put_has_the_path_ahead_closed_and_the_features_point_elsewhere() {
    // Driven by the features for 20 steps, then standing still for 12 (commanded nothing): with
    // the rule off the features do not change (no stall or arrival rule either); with
    // frontier_close_still_steps 8 the path's first 0.6 m are closed by the 9th still step
    // (sooner if the robot was turning on the spot before) and the features describe another
    // path.
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    config.observation.frontier_goal = FrontierGoal::Gain;
    config.observation.frontier_gain_every_steps = 4;
    // Not a bump, nor an arrival at a frontier the robot stands on: the rule under test is the
    // only one a still robot meets.
    config.episode.bump_identical_poses = 100;
    config.observation.frontier_patience_steps = 1000;
    let follower = PathFollower::default();
    let mut checked = 0;
    for seed in 1..=12 {
        let still = |close: u32| {
            let mut c = config.clone();
            c.observation.frontier_close_still_steps = close;
            let mut env = Env::with_map(&c, small_room(seed));
            env.reset(seed, &Start::Random).unwrap();
            for _ in 0..20 {
                let f = env.frontier_observation().unwrap();
                let bearing = (f[0] as f64).atan2(f[1] as f64) + env.pose().rotation.angle();
                let target =
                    Point2::from(env.pose().translation.vector) + nalgebra::Vector2::new(bearing.cos(), bearing.sin());
                let a = follower.action(&env, &target);
                env.step(a).unwrap();
            }
            let mut seen = vec![env.frontier_observation().unwrap().to_vec()];
            for _ in 0..12 {
                if env.episode().end.is_some() {
                    return None;
                }
                env.step([0.0, 0.0]).unwrap();
                seen.push(env.frontier_observation().unwrap().to_vec());
            }
            Some(seen)
        };
        let (Some(off), Some(on)) = (still(0), still(8)) else { continue };
        assert!(off.windows(2).all(|w| w[0] == w[1]), "room {seed}: {off:?}");
        // A path of 1 m or more has cells to close (a frontier under the robot has none).
        if on[0][2] as f64 * config.observation.distance_scale_m >= 1.0 {
            assert_ne!(on[12], on[0], "room {seed}: the path was not closed");
            checked += 1;
        }
    }
    assert!(checked >= 2, "only {checked} rooms had a path to close");
}

#[test]
fn every_baseline_explores_a_small_room_without_collision() {
    let mut config = SimConfig::default();
    // The follower steers by the frontier features.
    config.observation.frontier = true;
    // The random walk needs the most steps.
    config.episode.max_steps = 3000;
    for seed in [5, 11] {
        let truth = small_room(seed);
        for name in explore::EXPLORERS {
            let mut env = Env::with_map(&config, truth.clone());
            let mut explorer = explore::by_name(name, &env).unwrap();
            let (coverage, collisions, end) = run(&mut env, explorer.as_mut(), seed);
            assert_eq!(collisions, 0, "{name} on room {seed} collided");
            assert_eq!(end, Some(EndReason::Explored), "{name} on room {seed}: coverage {coverage}");
        }
    }
}

#[test]
fn explorers_are_deterministic_given_the_seed() {
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    let truth = small_room(4);
    for name in explore::EXPLORERS {
        let mut paths = Vec::new();
        for _ in 0..2 {
            let mut env = Env::with_map(&config, truth.clone());
            let mut explorer = explore::by_name(name, &env).unwrap();
            run(&mut env, explorer.as_mut(), 9);
            paths.push(env.path().to_vec());
        }
        assert_eq!(paths[0], paths[1], "{name}");
    }
}

#[test]
fn frontier_features_lead_a_scripted_follower_through_the_room() {
    // Steering by the three features alone (bearing and distance to the chosen frontier, either
    // choice) explores the room: the features carry what a reactive policy needs.
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    config.episode.max_steps = 400;
    for (seed, goal) in
        [(2, FrontierGoal::Nearest), (8, FrontierGoal::Nearest), (2, FrontierGoal::Gain), (8, FrontierGoal::Gain)]
    {
        config.observation.frontier_goal = goal;
        let mut env = Env::with_map(&config, small_room(seed));
        assert_eq!(env.observation_len(), config.laser.beams as usize + 3);
        env.reset(seed, &Start::Random).unwrap();
        let follower = PathFollower::default();
        while env.episode().end.is_none() {
            let o = env.observation();
            assert!(o.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)), "{o:?}");
            let f = env.frontier_observation().expect("frontier features on");
            let bearing = (f[0] as f64).atan2(f[1] as f64) + env.pose().rotation.angle();
            let target =
                Point2::from(env.pose().translation.vector) + nalgebra::Vector2::new(bearing.cos(), bearing.sin());
            let a = follower.action(&env, &target);
            env.step(a).unwrap();
        }
        assert_eq!(env.episode().end, Some(EndReason::Explored), "room {seed}, {goal:?}: {}", env.coverage());
    }
}

#[test]
fn the_feature_guide_alone_explores_the_room_and_reads_the_features_as_the_follower_does() {
    let mut config = SimConfig::default();
    assert!(explore::FeatureGuide::new(&config).is_none(), "no frontier features, no guide");
    config.observation.frontier = true;
    config.observation.previous_action = true;
    config.episode.max_steps = 400;
    let guide = explore::FeatureGuide::new(&config).expect("frontier features on");
    let beams = config.laser.beams as usize;
    let with_features = |features: [f32; 3]| {
        let mut obs = vec![0.5f32; config.observation_dim()];
        obs[beams..beams + 3].copy_from_slice(&features);
        obs
    };
    let (v_max, w_max) = (config.robot.v_max_mps as f32, config.robot.w_max_radps as f32);
    // No frontier: the env writes [0, 1, 1], and there is nothing to guide to.
    assert_eq!(guide.action(&with_features([0.0, 1.0, 1.0])), None);
    // Straight ahead and far: full speed, no turn.
    assert_eq!(guide.action(&with_features([0.0, 1.0, 0.5])), Some([v_max, 0.0]));
    // Beside the robot (90 degrees left): turn on the spot at full w.
    assert_eq!(guide.action(&with_features([1.0, 0.0, 0.5])), Some([0.0, w_max]));
    // 0.3 rad right (step_s 1 s): w takes the error away in one period, v by its cosine.
    let [v, w] = guide.action(&with_features([-(0.3f32.sin()), 0.3f32.cos(), 0.5])).unwrap();
    assert!((w + 0.3).abs() < 1e-5 && (v - v_max * 0.3f32.cos()).abs() < 1e-5, "{v} {w}");
    // Clear: beams at half range (2 m) in the cone; the path behind only fails is_clear.
    let behind = with_features([-0.5, -0.866, 0.5]);
    assert!(guide.is_clear(&with_features([0.0, 1.0, 0.5])));
    assert!(!guide.is_clear(&behind) && guide.is_clear_ahead(&behind));
    let mut blocked = with_features([0.0, 1.0, 0.5]);
    blocked[beams / 2] = 0.1; // 0.41 m straight ahead
    assert!(!guide.is_clear(&blocked) && !guide.is_clear_ahead(&blocked));
    // Driving by the guide alone (observation in, action out) explores the room.
    for seed in [2, 8] {
        let mut env = Env::with_map(&config, small_room(seed));
        env.reset(seed, &Start::Random).unwrap();
        while env.episode().end.is_none() {
            let a = guide.action(env.observation()).unwrap_or([0.0, w_max]);
            env.step(a).unwrap();
        }
        assert_eq!(env.episode().end, Some(EndReason::Explored), "room {seed}: {}", env.coverage());
    }
}

#[test]
fn observation_without_features_is_the_papers() {
    let config = SimConfig::default();
    assert_eq!(config.observation_dim(), 50);
    let env = Env::with_map(&config, small_room(1));
    assert_eq!(env.observation_len(), 50);
}

#[test]
fn the_safety_layer_stops_the_robot_before_a_wall() {
    // Full speed straight at a wall: without the layer the motion is blocked (and, after a few
    // periods, bumped); with it the robot stops short and is never blocked.
    for margin in [0.0, 0.04] {
        let mut config = SimConfig::default();
        config.robot.safety_margin_m = margin;
        config.episode.max_steps = 40;
        let mut env = Env::with_map(&config, open_room(6.0, 4.0));
        env.reset(1, &Start::Pose(sim::robot::pose(1.0, 2.0, 0.0))).unwrap();
        while env.episode().end.is_none() {
            env.step([0.4, 0.0]).unwrap();
        }
        let x = env.pose().translation.x;
        // Either way pushing on ends as the paper's bump (identical poses).
        assert_eq!(env.episode().end, Some(EndReason::Bumped));
        if margin == 0.0 {
            assert!(env.episode().blocked_steps > 0);
        } else {
            assert_eq!(env.episode().blocked_steps, 0, "the layer stops the robot before contact");
            assert!(x > 5.0 && x < 6.0 - 0.18, "stopped at x = {x}");
        }
    }
}

#[test]
fn a_robot_the_safety_layer_holds_is_turned_away_and_driven_on_by_the_recovery() {
    // Full speed at a wall 2.5 cm beyond the robot's disk for 30 periods, with a trace of turn
    // that alternates (so the poses differ and no bump ends it, as with a policy pushing on):
    // without the recovery the layer holds the robot all along; with it the base turns on the
    // spot away from the wall after 4 held periods and drives on, never touching the wall.
    for after in [0, 4] {
        let mut config = SimConfig::default();
        config.robot.safety_margin_m = 0.04;
        config.robot.recovery_after_held_steps = after;
        config.episode.max_steps = 30;
        let mut env = Env::with_map(&config, open_room(6.0, 4.0));
        env.reset(1, &Start::Pose(sim::robot::pose(0.205, 2.0, std::f64::consts::PI))).unwrap();
        let mut k = 0;
        while env.episode().end.is_none() {
            k += 1;
            env.step([0.4, if k % 2 == 0 { 0.001 } else { -0.001 }]).unwrap();
        }
        assert_eq!(env.episode().blocked_steps, 0, "recovery {after}: never in contact");
        if after == 0 {
            assert_eq!(env.episode().end, Some(EndReason::StepLimit));
            assert!(env.episode().distance_m < 0.05, "held: {} m", env.episode().distance_m);
        } else {
            assert_eq!(env.episode().end, Some(EndReason::StepLimit), "no bump: {:?}", env.episode());
            assert!(env.episode().distance_m > 1.0, "drove on: {} m", env.episode().distance_m);
        }
    }
    let mut bad = SimConfig::default();
    bad.robot.recovery_after_held_steps = 4;
    let error = bad.validate("run.toml").unwrap_err().to_string();
    assert!(error.contains("robot.recovery_after_held_steps") && error.contains("safety_margin_m"), "{error}");
}

#[test]
fn frontier_progress_rewards_heading_for_the_frontier() {
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    config.reward = sim::config::RewardConfig {
        k_linear: 0.0,
        q_angular: 0.0,
        d_range: 0.0,
        f_explored: 0.0,
        frontier_progress: 1.0,
        ..config.reward
    };
    let mut toward = 0.0;
    let mut away = 0.0;
    for seed in 0..6 {
        let mut env = Env::with_map(&config, small_room(seed));
        env.reset(seed, &Start::Random).unwrap();
        // Turn on the spot until facing the features' bearing (or its opposite: the goal may
        // change while turning, so re-read it each period), then drive one period.
        let mut a = env.clone();
        let bearing = |env: &Env| {
            let f = env.frontier_observation().expect("frontier features on");
            (f[0] as f64).atan2(f[1] as f64)
        };
        let drive = |env: &mut Env, flip: f64| {
            for _ in 0..40 {
                let left = sim::explore::wrap(bearing(env) + flip);
                if left.abs() < 0.05 {
                    break;
                }
                env.step([0.0, left.clamp(-0.4, 0.4) as f32]).unwrap();
            }
            env.step([0.4, 0.0]).unwrap().reward
        };
        toward += drive(&mut a, 0.0);
        away += drive(&mut env, std::f64::consts::PI);
    }
    assert!(toward > 0.0 && away < toward, "toward {toward}, away {away}");
}

#[test]
fn arc_penalty_charges_turning_while_driving_in_proportion() {
    let mut config = SimConfig::default();
    config.reward = sim::config::RewardConfig { f_explored: 0.0, ..config.reward };
    let mut charged = config.clone();
    charged.reward.arc_penalty = 0.5;
    let (v_max, w_max) = (config.robot.v_max_mps as f32, config.robot.w_max_radps as f32);
    // The same actions from the same start in the middle of an empty room, with and without
    // the penalty: the rewards differ by 0.5 x (v / v_max) x (|w| / w_max).
    for (v, w, expected) in [(v_max, w_max, 0.5), (v_max, -0.5 * w_max, 0.25), (0.0, w_max, 0.0), (v_max, 0.0, 0.0)] {
        let mut plain = Env::with_map(&config, open_room(8.0, 8.0));
        let mut with = Env::with_map(&charged, open_room(8.0, 8.0));
        let start = Start::Pose(sim::robot::pose(4.0, 4.0, 0.0));
        plain.reset(1, &start).unwrap();
        with.reset(1, &start).unwrap();
        let a = plain.step([v, w]).unwrap().reward;
        let b = with.step([v, w]).unwrap().reward;
        assert!((a - b - expected).abs() < 1e-6, "v {v} w {w}: {a} vs {b}");
    }
}

#[test]
fn previous_action_features_carry_the_last_command() {
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    let mut with_config = config.clone();
    with_config.observation.previous_action = true;
    assert_eq!(with_config.observation_dim(), config.laser.beams as usize + 3 + 2);
    // The same actions from the same start with and without the switch, in lockstep.
    let mut plain = Env::with_map(&config, open_room(8.0, 8.0));
    let mut with = Env::with_map(&with_config, open_room(8.0, 8.0));
    let start = Start::Pose(sim::robot::pose(4.0, 4.0, 0.0));
    plain.reset(1, &start).unwrap();
    let o = with.reset(1, &start).unwrap();
    assert_eq!(&o[o.len() - 2..], [0.0, 0.0]);
    // Each step's command, clamped to the limits (v_max 0.4, w_max 0.4) and divided by them;
    // everything before the two features is what the env without them observes.
    for (action, expected) in [([0.2, -0.1], [0.5, -0.25]), ([9.0, 9.0], [1.0, 1.0]), ([-1.0, -9.0], [0.0, -1.0])] {
        let a = plain.step(action).unwrap().reward;
        let b = with.step(action).unwrap().reward;
        assert_eq!(a, b, "{action:?}");
        let o = with.observation();
        assert_eq!(&o[o.len() - 2..], expected, "{action:?}");
        assert_eq!(&o[..o.len() - 2], plain.observation(), "{action:?}");
        // The frontier features stay where they were: after the ranges, before the command.
        let beams = config.laser.beams as usize;
        assert_eq!(with.frontier_observation(), Some(&plain.observation()[beams..beams + 3]), "{action:?}");
    }
    // A reset clears them.
    let o = with.reset(2, &start).unwrap();
    assert_eq!(&o[o.len() - 2..], [0.0, 0.0]);
}

/// Frontier features on, a robot that may stand still for 100 steps, and a frontier never
/// dropped for being reached (only the stall rule drops one); the start faces +x in the middle
/// of the 8 m room, with the nearest frontier behind it (the laser's blind 120 degrees).
fn standing_still() -> (SimConfig, Start) {
    let mut config = SimConfig::default();
    config.observation.frontier = true;
    config.episode.bump_identical_poses = 100;
    config.observation.frontier_patience_steps = 1000;
    (config, Start::Pose(sim::robot::pose(4.0, 4.0, 0.0)))
}

#[test]
fn a_frontier_the_robot_makes_no_progress_to_is_dropped_after_the_stall_steps() {
    // The robot stands still: the frontier behind it never gets closer and never clears.
    let (config, start) = standing_still();
    let mut stalling = config.clone();
    stalling.observation.frontier_stall_steps = 4;
    let mut plain = Env::with_map(&config, open_room(8.0, 8.0));
    let mut with = Env::with_map(&stalling, open_room(8.0, 8.0));
    plain.reset(1, &start).unwrap();
    with.reset(1, &start).unwrap();
    let first = plain.frontier_observation().unwrap().to_vec();
    assert!(first[1] < 0.0, "the nearest frontier is behind: {first:?}");
    assert_eq!(with.frontier_observation().unwrap(), first);
    let mut changed_at = None;
    for step in 1..=30u32 {
        plain.step([0.0, 0.0]).unwrap();
        with.step([0.0, 0.0]).unwrap();
        // Without the rule the goal stays for good.
        assert_eq!(plain.frontier_observation().unwrap(), first, "step {step}");
        if changed_at.is_none() && with.frontier_observation().unwrap() != first.as_slice() {
            changed_at = Some(step);
        }
    }
    // Dropped on the 4th step without progress (the reset sets the goal's best distance).
    assert_eq!(changed_at, Some(4));
}

#[test]
fn a_dropped_frontier_takes_its_drop_radius_of_planning_cells_with_it() {
    // As above, the frontier behind a robot standing still is dropped after 4 steps; the next
    // one lies outside the dropped block, so a wider block sends the features farther.
    let (mut config, start) = standing_still();
    config.observation.frontier_stall_steps = 4;
    let next_distance = |radius: u32| {
        let mut c = config.clone();
        c.observation.frontier_drop_radius_cells = radius;
        let mut env = Env::with_map(&c, open_room(8.0, 8.0));
        env.reset(1, &start).unwrap();
        let first = env.frontier_observation().unwrap()[2];
        for _ in 0..4 {
            env.step([0.0, 0.0]).unwrap();
        }
        let next = env.frontier_observation().unwrap()[2];
        (first, next)
    };
    let (first, r0) = next_distance(0);
    let (_, r1) = next_distance(1);
    let (_, r2) = next_distance(2);
    assert!(first <= r0 && r0 < r1 && r1 < r2, "path lengths {first} then {r0} / {r1} / {r2} for radius 0 / 1 / 2");
    let mut bad = config.clone();
    bad.observation.frontier_drop_radius_cells = 11;
    let error = bad.validate("run.toml").unwrap_err().to_string();
    assert!(error.contains("observation.frontier_drop_radius_cells"), "{error}");
}

#[test]
fn frontiers_left_only_among_the_dropped_ones_are_given_back_not_reported_as_none() {
    // A robot standing still in the middle of the 8 m room drops one frontier after another (4
    // steps each, 10 planning cells around each): within the 95 steps (a bump at 100 identical
    // poses) every frontier it can see is dropped. The room is a quarter seen, so the features must keep pointing somewhere: once
    // nothing but dropped frontiers is left, the episode's drops are forgotten.
    let (mut config, start) = standing_still();
    config.observation.frontier_stall_steps = 4;
    config.observation.frontier_drop_radius_cells = 10;
    config.episode.max_steps = 300;
    let mut env = Env::with_map(&config, open_room(8.0, 8.0));
    env.reset(1, &start).unwrap();
    let mut seen = std::collections::BTreeSet::new();
    for step in 1..=95u32 {
        env.step([0.0, 0.0]).unwrap();
        let f = env.frontier_observation().unwrap();
        assert_ne!(
            f,
            sim::config::NO_FRONTIER_FEATURES.as_slice(),
            "step {step}: no frontier at {:.2} coverage",
            env.coverage()
        );
        seen.insert(f.iter().map(|x| x.to_bits()).collect::<Vec<_>>());
    }
    assert!(env.coverage() < 0.9, "the robot saw only from where it stands: {}", env.coverage());
    // The goal moved on several times (the stall rule kept dropping them) and came back round.
    assert!(seen.len() >= 3, "features {seen:?}");
}

#[test]
fn goal_progress_counts_periods_without_5_cm_of_progress() {
    let mut p = GoalProgress::default();
    // The first finite distance is progress; an unreachable goal never is.
    assert_eq!(p.observe(f64::INFINITY), 1);
    assert_eq!(p.observe(3.0), 0);
    // Less than STALL_PROGRESS_M closer is a stall, and so is getting farther.
    assert_eq!(p.observe(3.0 - 0.5 * STALL_PROGRESS_M), 1);
    assert_eq!(p.observe(4.0), 2);
    // Progress is measured from the best distance so far, not the last one.
    assert_eq!(p.observe(3.0 - 1.5 * STALL_PROGRESS_M), 0);
    assert_eq!(p.observe(3.0 - 1.5 * STALL_PROGRESS_M), 1);
    p.reset();
    assert_eq!(p, GoalProgress::default());
    assert_eq!(p.observe(10.0), 0);
}
