//! Episode rules and determinism: bumped after identical poses (with the penalty), terminal vs
//! truncated, explored, the reward of Eq. 9, errors, batches, and same seed = same trajectory.

use super::{builtin, env_on, small_room};
use rand::{Rng, SeedableRng};
use sim::config::SimConfig;
use sim::env::{BatchEnv, EndReason, Env, Start, StepError};
use sim::robot::pose;

#[test]
fn three_identical_poses_end_the_episode_with_the_penalty() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, builtin("simple"));
    env.reset(1, &Start::Pose(pose(6.0, 4.0, 0.0))).unwrap();
    let first = env.step([0.0, 0.0]).unwrap(); // second identical pose
    assert_eq!(first.info.end, None);
    assert!(!first.terminal && !first.truncated);
    let second = env.step([0.0, 0.0]).unwrap(); // third identical pose
    assert_eq!(second.info.end, Some(EndReason::Bumped));
    assert!(second.terminal && !second.truncated);
    assert_eq!(second.reward, config.reward.collision_penalty);
    assert_eq!(env.step([0.4, 0.0]), Err(StepError::EpisodeOver(EndReason::Bumped)));
}

#[test]
fn turning_on_the_spot_is_not_a_bump() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, builtin("simple"));
    env.reset(1, &Start::Pose(pose(6.0, 4.0, 0.0))).unwrap();
    for _ in 0..10 {
        let outcome = env.step([0.0, 0.4]).unwrap();
        assert_eq!(outcome.info.end, None);
    }
}

#[test]
fn driving_into_a_wall_is_blocked_then_bumped() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, builtin("simple"));
    // Facing the wall at x = 20 from 1 m away.
    env.reset(1, &Start::Pose(pose(19.0, 7.5, 0.0))).unwrap();
    let mut outcomes = Vec::new();
    loop {
        let outcome = env.step([0.4, 0.0]).unwrap();
        outcomes.push(outcome);
        if outcome.terminal || outcome.truncated {
            break;
        }
    }
    let last = outcomes.last().unwrap();
    assert_eq!(last.info.end, Some(EndReason::Bumped));
    assert!(outcomes.iter().any(|o| o.info.blocked));
    let x = env.pose().translation.vector.x;
    assert!(x <= 20.0 - config.robot.radius_m + 1e-9 && x > 20.0 - config.robot.radius_m - 0.03, "x = {x}");
    // Two steps go by after the last move before the third identical pose.
    assert!(outcomes.len() >= 4, "{} steps", outcomes.len());
}

#[test]
fn the_step_limit_truncates_and_is_not_terminal() {
    let mut config = SimConfig::default();
    config.episode.max_steps = 5;
    let mut env = Env::with_map(&config, builtin("simple"));
    env.reset(1, &Start::Pose(pose(6.0, 4.0, 0.0))).unwrap();
    for step in 1..=5 {
        let outcome = env.step([0.1, 0.4]).unwrap();
        assert_eq!(outcome.truncated, step == 5, "step {step}");
        assert!(!outcome.terminal);
    }
    assert_eq!(env.episode().end, Some(EndReason::StepLimit));
}

#[test]
fn reaching_the_explored_coverage_is_terminal_with_the_normal_reward() {
    let mut config = SimConfig::default();
    config.episode.explored_coverage = 0.05;
    let mut env = Env::with_map(&config, builtin("simple"));
    env.reset(1, &Start::Pose(pose(10.0, 7.5, 0.0))).unwrap();
    let outcome = env.step([0.4, 0.0]).unwrap();
    assert_eq!(outcome.info.end, Some(EndReason::Explored));
    assert!(outcome.terminal && !outcome.truncated);
    assert!(outcome.reward > 0.0);
}

#[test]
fn the_reward_is_equation_nine() {
    let config = SimConfig::default();
    let mut env = env_on(&config, builtin("obstacles"), 3);
    let r = config.reward.clone();
    for (v, w) in [(0.4f32, 0.0f32), (0.2, 0.3), (0.9, -0.7), (0.0, 0.1)] {
        let outcome = env.step([v, w]).unwrap();
        let (v, w) = ((v as f64).clamp(0.0, 0.4), (w as f64).clamp(-0.4, 0.4));
        let ranges = env.ranges_m();
        let s = ranges.iter().copied().fold(f64::INFINITY, f64::min);
        let want = r.k_linear * v + r.q_angular * w * w + r.d_range * s + r.f_explored * outcome.info.explored;
        assert!((outcome.reward - want).abs() < 1e-12, "{} vs {want}", outcome.reward);
        let obs = env.observation();
        for (o, range) in obs.iter().zip(ranges) {
            assert!((*o as f64 - range / config.laser.max_range_m).abs() < 1e-6);
        }
    }
}

#[test]
fn bad_calls_are_errors() {
    let config = SimConfig::default();
    let mut env = Env::with_map(&config, builtin("obstacles"));
    assert_eq!(env.step([0.1, 0.0]), Err(StepError::NotReset));
    env.reset(1, &Start::Random).unwrap();
    assert!(matches!(env.step([f32::NAN, 0.0]), Err(StepError::NonFiniteAction(..))));
    assert!(matches!(env.step([0.1, f32::INFINITY]), Err(StepError::NonFiniteAction(..))));
    let in_box = env.reset(1, &Start::Pose(pose(3.5, 10.0, 0.0))).unwrap_err();
    assert!(in_box.to_string().contains("overlaps an obstacle"), "{in_box}");
    let outside = env.reset(1, &Start::Pose(pose(50.0, 10.0, 0.0))).unwrap_err();
    assert!(outside.to_string().contains("outside map"), "{outside}");
    // The paper's start poses are free.
    env.reset(1, &Start::Pose(pose(13.0, 5.0, 0.0))).unwrap();
    let mut simple = Env::with_map(&config, builtin("simple"));
    simple.reset(1, &Start::Pose(pose(6.0, 4.0, 0.0))).unwrap();
}

/// Runs one episode of seeded random actions; returns every observation and reward.
fn trajectory(config: &SimConfig, seed: u64) -> (Vec<Vec<f32>>, Vec<f64>, Vec<[f64; 3]>) {
    let source = sim::load_map_source(config, "procedural", std::path::Path::new(".")).unwrap();
    let mut env = Env::new(config, source).unwrap();
    let mut observations = vec![env.reset(seed, &Start::Random).unwrap().to_vec()];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut rewards, mut poses) = (Vec::new(), Vec::new());
    loop {
        let outcome = env.step([rng.random_range(0.0..0.4), rng.random_range(-0.4..0.4)]).unwrap();
        observations.push(env.observation().to_vec());
        rewards.push(outcome.reward);
        let p = env.pose();
        poses.push([p.translation.vector.x, p.translation.vector.y, p.rotation.angle()]);
        if outcome.terminal || outcome.truncated {
            break;
        }
    }
    (observations, rewards, poses)
}

#[test]
fn the_same_seed_gives_the_same_trajectory() {
    let mut config = SimConfig::default();
    config.laser.range_noise_std_m = 0.02;
    config.episode.max_steps = 120;
    let a = trajectory(&config, 42);
    let b = trajectory(&config, 42);
    assert_eq!(a, b);
    let c = trajectory(&config, 43);
    assert_ne!(a.2, c.2, "another seed, another map and start");
}

#[test]
fn a_batch_steps_like_single_envs_on_one_or_two_threads() {
    let config = SimConfig::default();
    let make = || (0..4).map(|i| env_on(&config, small_room(i), 100 + i)).collect::<Vec<_>>();
    let mut singles = make();
    let mut batch = BatchEnv::new(make(), 2).unwrap();
    let mut serial = BatchEnv::new(make(), 1).unwrap();
    let mut outcomes = vec![Ok(Default::default()); 4];
    let mut serial_outcomes = vec![Ok(Default::default()); 4];
    let mut observations = vec![0.0f32; 4 * 50];
    for tick in 0..30 {
        let actions: Vec<[f32; 2]> = (0..4).map(|i| [0.3, 0.1 * ((tick + i) % 5) as f32 - 0.2]).collect();
        batch.step(&actions, &mut outcomes);
        serial.step(&actions, &mut serial_outcomes);
        for (i, env) in singles.iter_mut().enumerate() {
            let single = env.step(actions[i]);
            assert_eq!(single, outcomes[i], "env {i} tick {tick}");
            assert_eq!(single, serial_outcomes[i]);
        }
        batch.observations(&mut observations);
        for (i, env) in singles.iter().enumerate() {
            assert_eq!(&observations[i * 50..(i + 1) * 50], env.observation());
        }
        if outcomes.iter().any(|o| o.as_ref().map_or(true, |o| o.terminal || o.truncated)) {
            break;
        }
    }
}
