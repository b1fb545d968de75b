//! Recording cost: sim steps alone against sim steps recorded with `EpisodeRecorder` (the
//! `obstacles` room, 50 beams, 0.1 m cells, the default 300-step episodes, files in a temporary
//! folder, create and finish included). Prints `BENCH <name> <median>` lines, per CPU-second of
//! the stepping thread and per wall-second, and what recording one episode in
//! `record_every_episodes` of env 0 of an actor with `envs` envs costs on its step rate.
//!
//! Run: `cargo bench -p recording --bench record_step`

use benchkit::{fixed, median, print, thread_cpu_s, wander};
use recording::{EpisodeMeta, EpisodeRecorder, RecorderConfig};
use sim::config::SimConfig;
use sim::env::{Env, Start};
use std::time::Instant;

/// Per-step and per-episode costs of one configuration.
#[derive(Default)]
struct Run {
    cpu_us_per_step: f64,
    wall_us_per_step: f64,
    create_cpu_us: f64,
    finish_cpu_us: f64,
    finish_wall_us: f64,
    bytes_per_episode: u64,
    steps_per_episode: u64,
}

/// Runs `episodes` episodes, recording them with `config` if given.
fn run(env: &mut Env, episodes: u64, config: Option<&RecorderConfig>, dir: &std::path::Path) -> Run {
    let (cpu0, wall0) = (thread_cpu_s(), Instant::now());
    let mut out = Run::default();
    let mut steps = 0u64;
    for episode in 0..episodes {
        env.reset(episode, &Start::Random).expect("free start");
        let create0 = thread_cpu_s();
        let mut recorder = config.map(|config| {
            let meta = EpisodeMeta {
                actor_id: 0,
                env_id: 0,
                episode_id: episode,
                seed: episode,
                map_name: "obstacles".into(),
                policy_version: 0,
                start_time_ns: recording::unix_time_ns(),
            };
            EpisodeRecorder::create(&dir.join(format!("episode-{episode}.mcap")), env, config, &meta).expect("create")
        });
        out.create_cpu_us += (thread_cpu_s() - create0) * 1e6;
        loop {
            let action = wander(env.observation(), steps);
            let outcome = env.step(action).expect("step");
            steps += 1;
            if let Some(recorder) = recorder.as_mut() {
                recorder.record_step(env, action, &outcome).expect("record");
            }
            if outcome.terminal || outcome.truncated {
                break;
            }
        }
        if let Some(recorder) = recorder {
            let (finish0, finish_wall0) = (thread_cpu_s(), Instant::now());
            out.bytes_per_episode += recorder.finish().expect("finish").bytes;
            out.finish_cpu_us += (thread_cpu_s() - finish0) * 1e6;
            out.finish_wall_us += finish_wall0.elapsed().as_secs_f64() * 1e6;
        }
    }
    out.cpu_us_per_step = (thread_cpu_s() - cpu0) * 1e6 / steps as f64;
    out.wall_us_per_step = wall0.elapsed().as_secs_f64() * 1e6 / steps as f64;
    out.create_cpu_us /= episodes as f64;
    out.finish_cpu_us /= episodes as f64;
    out.finish_wall_us /= episodes as f64;
    out.bytes_per_episode /= episodes;
    out.steps_per_episode = steps / episodes;
    out
}

fn main() {
    let sim = SimConfig::default();
    let truth = sim::maps::builtin("obstacles", sim.world.resolution_m).expect("known").expect("builds");
    let mut env = Env::with_map(&sim, truth);
    let dir = std::env::temp_dir().join(format!("recording-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let episodes = 10;
    let repeats = 5;
    for grid_every_steps in [0, 10, 1] {
        let config = RecorderConfig { grid_every_steps, ..RecorderConfig::default() };
        let (mut plain, mut recorded) = (Vec::new(), Vec::new());
        for _ in 0..repeats {
            plain.push(run(&mut env, episodes, None, &dir));
            recorded.push(run(&mut env, episodes, Some(&config), &dir));
        }
        let pick = |runs: &[Run], f: fn(&Run) -> f64| median(runs.iter().map(f).collect());
        let plain_cpu = pick(&plain, |r| r.cpu_us_per_step);
        let recorded_cpu = pick(&recorded, |r| r.cpu_us_per_step);
        let extra_cpu = recorded_cpu - plain_cpu;
        let name = format!("grid_every_{grid_every_steps}");
        print(format_args!("{name}.sim_step_cpu_us"), fixed(plain_cpu, 2));
        print(format_args!("{name}.recorded_step_cpu_us"), fixed(recorded_cpu, 2));
        print(format_args!("{name}.recording_cpu_us_per_step"), fixed(extra_cpu, 2));
        print(format_args!("{name}.sim_step_wall_us"), fixed(pick(&plain, |r| r.wall_us_per_step), 2));
        print(format_args!("{name}.recorded_step_wall_us"), fixed(pick(&recorded, |r| r.wall_us_per_step), 2));
        print(format_args!("{name}.create_cpu_us"), fixed(pick(&recorded, |r| r.create_cpu_us), 0));
        print(format_args!("{name}.finish_cpu_us"), fixed(pick(&recorded, |r| r.finish_cpu_us), 0));
        print(format_args!("{name}.finish_wall_us"), fixed(pick(&recorded, |r| r.finish_wall_us), 0));
        print(format_args!("{name}.file_bytes_per_episode"), recorded[0].bytes_per_episode);
        print(format_args!("{name}.steps_per_episode"), recorded[0].steps_per_episode);
        // An actor records one episode in `every` of env 0 among its `envs` envs: that share of
        // its steps pays `extra_cpu`. Against sim steps alone (the actor's steps also carry the
        // policy and publishing), so an upper bound.
        for (envs, every) in [(4, 20), (4, 10), (1, 1)] {
            let percent = 100.0 * extra_cpu / plain_cpu / (envs * every) as f64;
            print(format_args!("{name}.actor_cost_percent_envs_{envs}_every_{every}"), fixed(percent, 2));
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
