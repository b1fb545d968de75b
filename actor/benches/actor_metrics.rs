//! What the Prometheus metrics and the MCAP recordings cost the actor's step rate (target: under
//! 5 %).
//!
//! The actor's tick as `actor::run` does it, minus the shared-memory send: K envs of
//! `configs/default.toml`, one batched policy call, exploration noise, `BatchEnv::step`, a checked
//! `Transition` per env, episode ends with resets from `episode_seed`. Four variants, the same
//! seeds and the same work, interleaved, several repetitions:
//!
//! - `off`: no metric calls at all;
//! - `noop`: the actor's [`ActorMetrics`] calls with no exporter installed (metrics off in the
//!   config);
//! - `prometheus`: the same calls into a Prometheus recorder built as the actor's exporter is
//!   (labels, buckets), with a second thread rendering the text exposition every second (what a
//!   1-s scrape costs the process) and running the exporter's upkeep;
//! - `prometheus_recording`: as `prometheus`, plus the actor's [`Recordings`] with
//!   `actor.record_every_episodes = N` (`--record-every N`, default 10): every Nth episode of env 0
//!   written as MCAP into a temporary folder (episode ids run on across repetitions, so one in N
//!   is recorded; a recording cut by the end of a repetition is finished outside the timing).
//!
//! Prints `BENCH <name> <value>` lines: env steps per CPU-second of the stepping thread (robust
//! to other load on the machine), per wall-second, the ratios to `off` (the median of the
//! repetitions' paired ratios, and the ratio of the totals, which counts rare costs such as a
//! recording's start and finish at their average), and the cost of the metric calls alone.
//!
//! Run: `cargo bench -p actor --bench actor_metrics` (`-- --reps N --ticks N --record-every N`).

use actor::config::ActorConfig;
use actor::metrics::ActorMetrics;
use actor::recordings::{Recordings, RECORDED_ENV};
use actor::{end_code, episode_seed};
use benchkit::{fixed, median, print, thread_cpu_s};
use ddpg::{ExplorationNoise, Policy};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder};
use proto::records::{self, Transition};
use sim::env::{BatchEnv, Env, Start, StepOutcome};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Episode recordings of a variant and the id of env 0's next episode (run on across
/// repetitions).
struct Recording {
    recordings: Recordings,
    next_episode_id: u64,
}

/// One repetition: `ticks` ticks from the same seeds; `metrics` None = no metric calls,
/// `recording` None = no recordings. Returns (env steps, CPU seconds, wall seconds, a checksum of
/// the work).
fn run_ticks(
    config: &ActorConfig,
    policy: &mut Policy,
    ticks: u64,
    metrics: Option<&ActorMetrics>,
    mut recording: Option<&mut Recording>,
) -> (f64, f64, f64, f64) {
    let k = config.actor.envs as usize;
    let obs_dim = config.agent.obs_dim;
    let source = sim::load_map_source(&config.sim, &config.sim.world.map, &config.base_dir).expect("map");
    let start = Start::from(&config.sim.episode.start);
    let mut envs = Vec::with_capacity(k);
    for env_id in 0..k {
        let mut env = Env::new(&config.sim, source.clone()).expect("env");
        env.reset(episode_seed(config.run.seed, 0, env_id as u32, 0), &start).expect("reset");
        envs.push(env);
    }
    let mut batch = BatchEnv::new(envs, config.actor.step_threads as usize).expect("batch");
    let bounds = config.agent.action_bounds();
    let mut noises: Vec<ExplorationNoise> =
        (0..k).map(|env_id| ExplorationNoise::new(&config.noise, 2, env_id as u64)).collect();
    let mut episode_counters = vec![0u64; k];
    let mut observations = vec![0.0f32; k * obs_dim];
    let mut actions = vec![0.0f32; k * 2];
    let mut env_actions = vec![[0.0f32; 2]; k];
    let mut outcomes: Vec<Result<StepOutcome, sim::env::StepError>> = vec![Ok(StepOutcome::default()); k];
    let mut records_out = vec![Transition::zeroed(); k];
    let mut checksum = 0.0f64;
    let mut sequence = 0u64;
    let recording_started = |recording: &mut Option<&mut Recording>, env: &Env, env_id: usize, seed: u64| {
        if let Some(r) = recording.as_deref_mut().filter(|_| env_id == RECORDED_ENV) {
            r.recordings.episode_started(env_id, env, r.next_episode_id, seed, 1);
            r.next_episode_id += 1;
        }
    };

    let wall = Instant::now();
    let cpu = thread_cpu_s();
    recording_started(
        &mut recording,
        &batch.envs()[RECORDED_ENV],
        RECORDED_ENV,
        episode_seed(config.run.seed, 0, 0, 0),
    );
    for _ in 0..ticks {
        batch.observations(&mut observations);
        policy.act(&observations, k, &mut actions);
        for (a, noise) in actions.chunks_exact_mut(2).zip(&mut noises) {
            noise.perturb(a, &bounds);
        }
        for (slot, a) in env_actions.iter_mut().zip(actions.chunks_exact(2)) {
            *slot = [a[0], a[1]];
        }
        batch.step(&env_actions, &mut outcomes);
        if let (Some(r), Ok(outcome)) = (recording.as_deref_mut(), &outcomes[RECORDED_ENV]) {
            r.recordings.stepped(RECORDED_ENV, &batch.envs()[RECORDED_ENV], env_actions[RECORDED_ENV], outcome);
        }
        let mut count = 0;
        for env_id in 0..k {
            let outcome = *outcomes[env_id].as_ref().expect("step");
            let ids = actor::TransitionIds {
                actor_id: 0,
                env_id: env_id as u32,
                episode_id: episode_counters[env_id],
                sequence,
                policy_version: 0,
            };
            let obs = &observations[env_id * obs_dim..(env_id + 1) * obs_dim];
            let record = actor::transition(ids, obs, env_actions[env_id], &outcome, batch.envs()[env_id].observation());
            if record.validate().is_ok() {
                records_out[count] = record;
                count += 1;
                sequence += 1;
            }
        }
        checksum += records_out[..count].iter().map(|r| r.reward as f64).sum::<f64>();
        if let Some(metrics) = metrics {
            metrics.on_tick(k as u64, count as u64, (k - count) as u64, 0);
        }
        for env_id in 0..k {
            let outcome = *outcomes[env_id].as_ref().expect("step");
            if !(outcome.terminal || outcome.truncated) {
                continue;
            }
            let stats = *batch.envs()[env_id].episode();
            if let Some(metrics) = metrics {
                metrics.on_episode(end_code(stats.end), stats.return_sum, stats.coverage);
            }
            episode_counters[env_id] += 1;
            noises[env_id].reset();
            let seed = episode_seed(config.run.seed, 0, env_id as u32, episode_counters[env_id]);
            batch.envs_mut()[env_id].reset(seed, &start).expect("reset");
            recording_started(&mut recording, &batch.envs()[env_id], env_id, seed);
        }
    }
    let cpu_s = thread_cpu_s() - cpu;
    let wall_s = wall.elapsed().as_secs_f64();
    if let Some(r) = recording {
        r.recordings.close(); // an episode cut by the repetition's end
    }
    ((ticks * k as u64) as f64, cpu_s, wall_s, checksum)
}

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    let reps = arg("--reps", 21) as usize;
    let ticks = arg("--ticks", 1000);
    let record_every = arg("--record-every", 10);
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let config = ActorConfig::load(&config_path, &[], 0).expect("configs/default.toml loads");
    let device = ddpg::burn::tensor::Device::flex();
    let network = ddpg::Actor::new(&config.agent, &device);
    let mut policy = Policy::from_actor(&config.agent, &network, 1);

    // The recorder as `actor::metrics::install` builds it, without the listener; handles bound
    // to it through a local recorder (a global one could not be taken away for the other runs).
    let mut builder = PrometheusBuilder::new().add_global_label("role", "actor").add_global_label("actor", "0");
    for (name, buckets) in actor::metrics::buckets() {
        builder = builder.set_buckets_for_metric(Matcher::Full(name.to_string()), buckets).expect("buckets");
    }
    let recorder = builder.build_recorder();
    let handle = recorder.handle();
    let prometheus_metrics = metrics::with_local_recorder(&recorder, ActorMetrics::register);
    let noop_metrics = ActorMetrics::register();

    // The recordings, as the actor makes them with `actor.record_every_episodes = N`.
    let recordings_dir = std::env::temp_dir().join(format!("actor-metrics-bench-{}", std::process::id()));
    let record_sets = [format!("actor.record_every_episodes={record_every}"), "actor.record_max_files=100000".into()];
    let record_config = ActorConfig::load(&config_path, &record_sets, 0).expect("recording overrides");
    let mut recording = Recording {
        recordings: Recordings::new(&record_config, &recordings_dir).expect("recordings folder").expect("on"),
        next_episode_id: 0,
    };

    // A 1-s "scrape" of the exposition text and the upkeep, on another thread.
    let stop = Arc::new(AtomicBool::new(false));
    let scraper = {
        let stop = stop.clone();
        let handle = handle.clone();
        std::thread::spawn(move || {
            let mut bytes = 0usize;
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_secs(1));
                handle.run_upkeep();
                bytes = handle.render().len();
            }
            bytes
        })
    };

    let names = ["off", "noop", "prometheus", "prometheus_recording"];
    // Warm-up (caches, the policy's buffers).
    run_ticks(&config, &mut policy, ticks / 5, None, None);
    // Per variant and repetition: (env steps, CPU s, wall s).
    let mut runs: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new(); names.len()];
    let mut checksums = vec![0.0; names.len()];
    for rep in 0..reps {
        // Rotate the order so no variant always runs first.
        for i in 0..names.len() {
            let v = (i + rep) % names.len();
            let (steps, cpu_s, wall_s, checksum) = match v {
                0 => run_ticks(&config, &mut policy, ticks, None, None),
                1 => run_ticks(&config, &mut policy, ticks, Some(&noop_metrics), None),
                2 => run_ticks(&config, &mut policy, ticks, Some(&prometheus_metrics), None),
                _ => run_ticks(&config, &mut policy, ticks, Some(&prometheus_metrics), Some(&mut recording)),
            };
            runs[v].push((steps, cpu_s, wall_s));
            checksums[v] = checksum;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let exposition_bytes = scraper.join().unwrap_or(0);
    assert!(checksums.iter().all(|c| *c == checksums[0]), "every variant did the same work: {checksums:?}");
    let rendered = handle.render();
    assert!(rendered.contains("explore_actor_env_steps_total"), "the prometheus variant recorded:\n{rendered}");
    let (written, failed) = (recording.recordings.written, recording.recordings.failed);
    let recorded_bytes: u64 = std::fs::read_dir(recordings_dir.join("recordings"))
        .map(|d| d.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum())
        .unwrap_or(0);
    let _ = std::fs::remove_dir_all(&recordings_dir);
    assert!(written > 0 && failed == 0, "recordings written {written}, failed {failed}");

    let k = config.actor.envs;
    println!(
        "# actor tick, K = {k} envs, {ticks} ticks x {reps} reps per variant, exposition {exposition_bytes} bytes"
    );
    println!(
        "# prometheus_recording: every {record_every}th episode of env 0: {written} recordings, {:.1} MB in all",
        recorded_bytes as f64 / 1e6
    );
    let rate = |runs: &[(f64, f64, f64)], wall: bool| -> Vec<f64> {
        runs.iter().map(|&(steps, cpu_s, wall_s)| steps / if wall { wall_s } else { cpu_s }).collect()
    };
    // Paired: a repetition's rate over the `off` rate of the same repetition (run back to back),
    // so that slow changes in the machine's load cancel; the median over repetitions.
    let paired = |v: usize, wall: bool| {
        median(rate(&runs[v], wall).iter().zip(rate(&runs[0], wall)).map(|(r, o)| r / o).collect())
    };
    // Totals: all steps over all CPU seconds (rare costs at their average).
    let total_rate = |v: usize| runs[v].iter().map(|r| r.0).sum::<f64>() / runs[v].iter().map(|r| r.1).sum::<f64>();
    for (v, name) in names.iter().enumerate() {
        let cpu_rates = rate(&runs[v], false);
        let spread: Vec<String> = cpu_rates.iter().map(|r| format!("{r:.0}")).collect();
        println!("# {name}: env steps per CPU-second by repetition: {}", spread.join(" "));
        print(format_args!("actor_env_steps_per_cpu_s_{name}"), fixed(median(cpu_rates), 0));
        print(format_args!("actor_env_steps_per_wall_s_{name}"), fixed(median(rate(&runs[v], true)), 0));
        if v > 0 {
            print(format_args!("actor_metrics_ratio_cpu_{name}_vs_off"), fixed(paired(v, false), 4));
            print(format_args!("actor_metrics_ratio_wall_{name}_vs_off"), fixed(paired(v, true), 4));
            print(format_args!("actor_metrics_ratio_cpu_total_{name}_vs_off"), fixed(total_rate(v) / total_rate(0), 4));
        }
    }
    // The calls alone, timed in a tight loop: what one tick and one episode end add.
    let calls = 1_000_000u64;
    let per_call_ns = |f: &dyn Fn(u64)| {
        let cpu = thread_cpu_s();
        for i in 0..calls {
            f(std::hint::black_box(i));
        }
        (thread_cpu_s() - cpu) * 1e9 / calls as f64
    };
    let on_tick_ns = per_call_ns(&|i| prometheus_metrics.on_tick(4, 4, i % 2, 0));
    let on_episode_ns = per_call_ns(&|i| prometheus_metrics.on_episode(records::END_STEP_LIMIT, i as f64, 0.5));
    let tick_ns = 1e9 * k as f64 / median(rate(&runs[0], false));
    print("actor_metrics_on_tick_ns", fixed(on_tick_ns, 1));
    print("actor_metrics_on_episode_ns", fixed(on_episode_ns, 1));
    println!(
        "# one tick takes {tick_ns:.0} ns of CPU; its metric calls {on_tick_ns:.1} ns ({:.3} %), an episode end's {on_episode_ns:.1} ns",
        100.0 * on_tick_ns / tick_ns
    );
    for (v, what) in [(2, "metrics"), (3, "metrics + recordings")] {
        println!(
            "# {what} cost on the step rate vs off: {:.2} % (median of paired CPU-second ratios), {:.2} % (totals); target < 5 %",
            100.0 * (1.0 - paired(v, false)),
            100.0 * (1.0 - total_rate(v) / total_rate(0))
        );
    }
}
