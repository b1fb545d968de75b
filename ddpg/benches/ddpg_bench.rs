//! Benchmarks of the DDPG update step and the actor inference path, single thread, batch 100.
//!
//! Run: `cargo bench -p ddpg --bench ddpg_bench`. Prints one `BENCH <name> <median>` line per
//! figure, the median over several repetitions:
//! - `ddpg_updates_per_s_paper`: full updates (critic + actor + soft update), paper networks.
//! - `ddpg_updates_per_s_400_300`: the same with 400/300 networks.
//! - `policy_infer_us_batch1`, `policy_infer_us_batch16`: [`Policy::act`] on the paper network.
//! - `burn_actor_infer_us_batch1`: the burn forward, for comparison.
//! - `update_phase_us_paper_*`: where an update's time goes (critic step, actor step, soft
//!   update).
//!
//! Where an update's time goes (paper networks, batch 100, one core of the 2-core dev machine,
//! best of 10 chunks, measured with a probe): Eq. 4 target forward on the plain target networks
//! 41 us; critic forward + backward 80 us; gradient norms + clipping + the one readback 9 us;
//! critic Adam 37 us (burn's own Adam: 50 us); actor forward + backward through the frozen critic
//! 126 us; actor Adam 34 us (burn's: 45 us); soft update of 14 tensors 15-22 us. About 400 us in
//! all, i.e. ~2,500 updates/s at best, 2,250-2,450 as a median on the shared machine. By
//! profile: gemm 17 %, malloc/free 18 %, memmove 9 %, the rest is burn's per-operation dispatch
//! and autodiff bookkeeping (~0.3-0.6 us per tensor operation, ~300 operations per update).
//! Subnormal floats had made the actor step 3.4x slower (740 us); the update now flushes them
//! (see `src/denormals.rs`).
//!
//! The bench runs with mimalloc as the global allocator, as the learner process does: burn
//! allocates for every tensor operation, and the system allocator cost ~17 % of the update rate
//! here (2,363 vs 2,762 updates/s, paper networks, one run each on a quiet machine).
//!
//! Update rates also print a `_by_cpu_time` line: the same median measured by the thread's CPU
//! time, which excludes waiting for a core on a shared machine.

// The learner process runs with mimalloc (burn allocates per tensor operation); so does the bench.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::hint::black_box;
use std::time::Instant;

use benchkit::{fixed, median, print, thread_cpu_s};
use ddpg::{Agent, AgentConfig, Minibatch, NoiseConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const REPETITIONS: usize = 7;

/// Wall and thread-CPU seconds of `work`.
fn timed(work: impl FnOnce()) -> (f64, f64) {
    let cpu_start = thread_cpu_s();
    let start = Instant::now();
    work();
    (start.elapsed().as_secs_f64(), thread_cpu_s() - cpu_start)
}

fn random_minibatch(config: &AgentConfig, rng: &mut ChaCha8Rng) -> Minibatch {
    let size = config.minibatch_size;
    let mut batch = Minibatch::with_capacity(size, config.obs_dim, config.action_dim);
    for _ in 0..size {
        let obs: Vec<f32> = (0..config.obs_dim).map(|_| rng.random_range(0.0..1.0)).collect();
        let next_obs: Vec<f32> = (0..config.obs_dim).map(|_| rng.random_range(0.0..1.0)).collect();
        let action: Vec<f32> = config.action_bounds().iter().map(|(low, high)| rng.random_range(*low..*high)).collect();
        batch.push(&obs, &action, rng.random_range(-1.0..1.0), &next_obs, rng.random_bool(0.05));
    }
    batch
}

/// Median updates per second over the repetitions, by wall time and by thread CPU time.
fn updates_per_s(config: &AgentConfig, updates_per_repetition: usize) -> (f64, f64) {
    let mut agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let batches: Vec<Minibatch> = (0..16).map(|_| random_minibatch(config, &mut rng)).collect();
    for batch in batches.iter().take(8) {
        black_box(agent.update(batch));
    }
    let (walls, cpus): (Vec<f64>, Vec<f64>) = (0..REPETITIONS)
        .map(|_| {
            timed(|| {
                for index in 0..updates_per_repetition {
                    black_box(agent.update(&batches[index % batches.len()]));
                }
            })
        })
        .unzip();
    let rate = |seconds: f64| updates_per_repetition as f64 / seconds;
    (rate(median(walls)), rate(median(cpus)))
}

fn print_rate(name: &str, (wall, cpu): (f64, f64)) {
    print(name, fixed(wall, 0));
    print(format_args!("{name}_by_cpu_time"), fixed(cpu, 0));
}

/// Median microseconds per phase of the update: (critic step, actor step, soft update).
fn update_phases_us(config: &AgentConfig, updates_per_repetition: usize) -> [f64; 3] {
    let mut agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let batches: Vec<Minibatch> = (0..16).map(|_| random_minibatch(config, &mut rng)).collect();
    for batch in batches.iter().take(8) {
        black_box(agent.update(batch));
    }
    let mut phases = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..REPETITIONS {
        let mut totals = [0.0f64; 3];
        for index in 0..updates_per_repetition {
            let batch = &batches[index % batches.len()];
            let start = Instant::now();
            black_box(agent.critic_step(batch));
            let critic_done = Instant::now();
            black_box(agent.actor_step(batch));
            let actor_done = Instant::now();
            agent.soft_update_targets();
            let soft_done = Instant::now();
            totals[0] += (critic_done - start).as_secs_f64();
            totals[1] += (actor_done - critic_done).as_secs_f64();
            totals[2] += (soft_done - actor_done).as_secs_f64();
        }
        for (phase, total) in phases.iter_mut().zip(totals) {
            phase.push(total * 1e6 / updates_per_repetition as f64);
        }
    }
    phases.map(median)
}

fn policy_infer_us(config: &AgentConfig, batch_size: usize) -> f64 {
    let agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    let mut policy = agent.policy();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obs: Vec<f32> = (0..batch_size * config.obs_dim).map(|_| rng.random_range(0.0..1.0)).collect();
    let mut actions = vec![0.0; batch_size * config.action_dim];
    let calls = 20_000;
    let times = (0..REPETITIONS)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..calls {
                policy.act(black_box(&obs), batch_size, &mut actions);
                black_box(&actions);
            }
            start.elapsed().as_secs_f64() * 1e6 / calls as f64
        })
        .collect();
    median(times)
}

fn burn_actor_infer_us(config: &AgentConfig) -> f64 {
    let agent = Agent::new(config, &NoiseConfig::default()).unwrap();
    let obs = vec![0.5; config.obs_dim];
    let mut actions = vec![0.0; config.action_dim];
    let calls = 2_000;
    let times = (0..REPETITIONS)
        .map(|_| {
            let start = Instant::now();
            for _ in 0..calls {
                agent.act(black_box(&obs), 1, &mut actions);
            }
            start.elapsed().as_secs_f64() * 1e6 / calls as f64
        })
        .collect();
    median(times)
}

fn main() {
    let paper = AgentConfig::default();
    let wide = AgentConfig::default().with_hidden_400_300();
    let only: Option<String> = std::env::args().nth(1).filter(|arg| !arg.starts_with('-'));
    let wanted = |name: &str| only.as_deref().is_none_or(|filter| name.contains(filter));
    if wanted("ddpg_updates_per_s_paper") {
        print_rate("ddpg_updates_per_s_paper", updates_per_s(&paper, 1000));
    }
    if wanted("ddpg_updates_per_s_400_300") {
        print_rate("ddpg_updates_per_s_400_300", updates_per_s(&wide, 100));
    }
    if wanted("update_phase_us_paper") {
        let [critic, actor, soft] = update_phases_us(&paper, 1000);
        print("update_phase_us_paper_critic_step", fixed(critic, 1));
        print("update_phase_us_paper_actor_step", fixed(actor, 1));
        print("update_phase_us_paper_soft_update", fixed(soft, 1));
    }
    if wanted("policy_infer_us_batch1") {
        print("policy_infer_us_batch1", fixed(policy_infer_us(&paper, 1), 3));
    }
    if wanted("policy_infer_us_batch16") {
        print("policy_infer_us_batch16", fixed(policy_infer_us(&paper, 16), 3));
    }
    if wanted("burn_actor_infer_us_batch1") {
        print("burn_actor_infer_us_batch1", fixed(burn_actor_infer_us(&paper), 3));
    }
}
