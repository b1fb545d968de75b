//! The recorder's integration tests: one binary (see matklad, "Delete Cargo Integration Tests").
//! Each test runs a seeded sim episode, records it, reads the file back and checks it against
//! what the env did.

mod bounds;
mod episode;

use recording::{EpisodeMeta, EpisodeRecorder, RecordError, RecorderConfig};
use sim::config::SimConfig;
use sim::env::{Env, Start, StepOutcome};
use sim::robot::Pose;
use std::path::PathBuf;

/// A fresh, empty temporary folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("recording-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The sim settings of the tests: a short episode and a step that is not a whole second.
pub fn sim_config(max_steps: u32) -> SimConfig {
    let mut config = SimConfig::default();
    config.robot.step_s = 0.25;
    config.episode.max_steps = max_steps;
    config.validate("test").expect("valid test config");
    config
}

/// An env on the built-in `simple` room, reset with `seed`.
pub fn env_for(config: &SimConfig, seed: u64) -> Env {
    let truth = sim::maps::builtin("simple", config.world.resolution_m).expect("known").expect("builds");
    let mut env = Env::with_map(config, truth);
    env.reset(seed, &Start::Random).expect("free start");
    env
}

/// A deterministic wandering action for step `k` (drives, turns, sometimes stops).
pub fn action(k: u32) -> [f32; 2] {
    let k = k as f32;
    [0.25 + 0.15 * (0.37 * k).sin(), 0.4 * (0.21 * k).sin()]
}

/// What the env did at one state (0 = after reset), kept to compare with the file.
#[derive(Debug, Clone)]
pub struct State {
    pub ranges_m: Vec<f64>,
    pub pose: Pose,
    pub outcome: Option<(StepOutcome, [f32; 2])>,
}

/// Metadata of a test episode.
pub fn meta(seed: u64) -> EpisodeMeta {
    EpisodeMeta {
        actor_id: 3,
        env_id: 1,
        episode_id: 17,
        seed,
        map_name: "simple".into(),
        policy_version: 42,
        start_time_ns: 1_700_000_000_123_456_789,
    }
}

/// Records an episode of at most `steps_max` steps (it stops earlier if the episode ends) and
/// returns the states seen, the recorder's summary and the env at the end.
pub fn record_episode(
    path: &std::path::Path,
    sim: &SimConfig,
    recorder_config: &RecorderConfig,
    seed: u64,
    steps_max: u32,
) -> Result<(Vec<State>, recording::RecordingSummary, Env), RecordError> {
    let mut env = env_for(sim, seed);
    let mut states = vec![State { ranges_m: env.ranges_m().to_vec(), pose: *env.pose(), outcome: None }];
    let mut recorder = EpisodeRecorder::create(path, &env, recorder_config, &meta(seed))?;
    for k in 1..=steps_max {
        let a = action(k);
        let outcome = env.step(a).expect("step");
        recorder.record_step(&env, a, &outcome)?;
        states.push(State { ranges_m: env.ranges_m().to_vec(), pose: *env.pose(), outcome: Some((outcome, a)) });
        if outcome.terminal || outcome.truncated {
            break;
        }
    }
    let summary = recorder.finish()?;
    Ok((states, summary, env))
}
