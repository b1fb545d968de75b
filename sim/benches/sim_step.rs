//! Simulator step rate: one env on the `obstacles` map (50 beams, 0.1 m cells), a full step
//! (kinematics in sub-steps, collision, laser, map update, reward), and batches of K envs.
//! Prints `BENCH <name> <median>` lines: rates per CPU-second of the stepping thread (robust to
//! other load on the machine) and per wall-second; also counts heap allocations inside `step`.
//!
//! `sim_step_default_toml` steps with configs/default.toml's sim sections (frontier features on;
//! `--default-toml` runs that one and the next two alone); `sim_step_frontier_nearest` and
//! `sim_step_frontier_gain` with those sections and `observation.frontier_goal` set either way,
//! `sim_step_frontier_gain_every_4` with the gain choice made every 4th step.
//!
//! Run: `cargo bench -p sim --bench sim_step`

use benchkit::{fixed, median, print, thread_cpu_s, wander};
use sim::config::SimConfig;
use sim::env::{BatchEnv, Env, Start};
use sim::maps;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

struct CountingAllocator;
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Steps one env for `steps` steps (resetting at episode ends); returns (steps per CPU second,
/// steps per wall second, allocations made inside `step`, resets).
fn run_single(env: &mut Env, steps: u64, seed: &mut u64) -> (f64, f64, u64, u64) {
    let mut resets = 0;
    let mut step_allocations = 0;
    let start = Instant::now();
    let cpu_start = thread_cpu_s();
    for tick in 0..steps {
        let action = wander(env.observation(), tick);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let outcome = env.step(action).expect("valid action");
        step_allocations += ALLOCATIONS.load(Ordering::Relaxed) - before;
        if outcome.terminal || outcome.truncated {
            *seed += 1;
            env.reset(*seed, &Start::Random).expect("free pose");
            resets += 1;
        }
    }
    let cpu_s = thread_cpu_s() - cpu_start;
    (steps as f64 / cpu_s, steps as f64 / start.elapsed().as_secs_f64(), step_allocations, resets)
}

fn bench_single(name: &str, config: &SimConfig, steps: u64, repetitions: usize) {
    let truth = maps::builtin("obstacles", config.world.resolution_m).unwrap().unwrap();
    let mut env = Env::with_map(config, truth);
    let mut seed = 1;
    env.reset(seed, &Start::Random).unwrap();
    run_single(&mut env, steps / 4, &mut seed); // warm-up
    let mut rates = Vec::new();
    let mut wall_rates = Vec::new();
    let mut allocations = 0;
    let mut resets = 0;
    for _ in 0..repetitions {
        let (rate, wall_rate, a, r) = run_single(&mut env, steps, &mut seed);
        rates.push(rate);
        wall_rates.push(wall_rate);
        allocations += a;
        resets += r;
    }
    let total = steps * repetitions as u64;
    print(format_args!("{name}_per_s"), fixed(median(rates), 0));
    print(format_args!("{name}_per_wall_s"), fixed(median(wall_rates), 0));
    print(format_args!("{name}_allocations_per_step"), allocations as f64 / total as f64);
    println!("INFO  {name}: {total} steps, {resets} resets (reset time included)");
}

fn bench_batch(config: &SimConfig, k: usize, threads: usize, ticks: u64, repetitions: usize) {
    let truth = maps::builtin("obstacles", config.world.resolution_m).unwrap().unwrap();
    let envs: Vec<Env> = (0..k)
        .map(|i| {
            let mut env = Env::with_map(config, truth.clone());
            env.reset(100 + i as u64, &Start::Random).unwrap();
            env
        })
        .collect();
    let mut batch = BatchEnv::new(envs, threads).unwrap();
    let mut actions = vec![[0.0f32; 2]; k];
    let mut outcomes = vec![Ok(Default::default()); k];
    let mut seed = 10_000;
    let mut rates = Vec::new();
    for rep in 0..=repetitions {
        let start = Instant::now();
        for tick in 0..ticks {
            for (i, env) in batch.envs().iter().enumerate() {
                actions[i] = wander(env.observation(), tick * k as u64 + i as u64);
            }
            batch.step(&actions, &mut outcomes);
            for (i, outcome) in outcomes.iter().enumerate() {
                let o = outcome.as_ref().expect("valid action");
                if o.terminal || o.truncated {
                    seed += 1;
                    batch.envs_mut()[i].reset(seed, &Start::Random).unwrap();
                }
            }
        }
        if rep > 0 {
            rates.push((ticks * k as u64) as f64 / start.elapsed().as_secs_f64());
        }
    }
    print(format_args!("sim_batch_k{k}_threads{threads}_env_steps_per_s"), fixed(median(rates), 0));
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (steps, reps) = if quick { (20_000, 3) } else { (200_000, 7) };
    let default = SimConfig::default();
    // configs/default.toml's sim sections: the frontier features plan on the robot's map every
    // step (the actor's step as training runs it).
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let trained = SimConfig::from_file(&file, &["agent", "noise", "run", "actor", "replay", "learner"])
        .expect("configs/default.toml");
    // The same with the features pointing at the gain choice (a full search and a visibility
    // scan per frontier cluster every step).
    let mut gain = trained.clone();
    gain.observation.frontier_goal = sim::config::FrontierGoal::Gain;
    let mut gain_every_4 = gain.clone();
    gain_every_4.observation.frontier_gain_every_steps = 4;
    let mut nearest = trained.clone();
    nearest.observation.frontier_goal = sim::config::FrontierGoal::Nearest;
    if std::env::args().any(|a| a == "--default-toml") {
        bench_single("sim_step_default_toml", &trained, steps / 4, reps);
        bench_single("sim_step_frontier_nearest", &nearest, steps / 4, reps);
        bench_single("sim_step_frontier_gain", &gain, steps / 4, reps);
        bench_single("sim_step_frontier_gain_every_4", &gain_every_4, steps / 4, reps);
        return;
    }
    bench_single("sim_step", &default, steps, reps);
    if std::env::args().any(|a| a == "--single") {
        return;
    }
    bench_single("sim_step_paper_period", &SimConfig::paper(), steps, reps);
    bench_single("sim_step_default_toml", &trained, steps / 4, reps);
    bench_single("sim_step_frontier_nearest", &nearest, steps / 4, reps);
    bench_single("sim_step_frontier_gain", &gain, steps / 4, reps);
    bench_single("sim_step_frontier_gain_every_4", &gain_every_4, steps / 4, reps);
    for (k, threads) in [(16, 1), (16, 2)] {
        bench_batch(&default, k, threads, steps / 16 / 2, reps);
    }
}
