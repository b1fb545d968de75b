//! The whole agent learns: a 2-D point must reach a goal.
//!
//! The task: a point starts at the origin; a goal lies at (gx, gy) with gx in [0.5, 1.5] and
//! gy in [-1, 1]. The action is the robot's own (v, w) box, read as a velocity: x moves by
//! `v * dt` with v in [0, 0.4] (it can never go back), y by `w * dt` with w in [-0.4, 0.4], dt =
//! 0.5 s. Observation: the goal offset (gx - x, gy - y). Reward: minus the distance to the goal
//! after the move. Episodes are cut at 25 steps (truncated, so bootstrapped).
//!
//! A uniform random policy drifts right at half speed and random-walks in y; the trained policy
//! must head to the goal and stop there. The claim: over 20 fixed evaluation goals, the trained
//! deterministic policy's mean return beats the random policy's by more than 40 % of the random
//! policy's (negative) return, and by at least 5 in absolute terms.

use ddpg::{Agent, AgentConfig, Minibatch, NoiseConfig, Policy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEP_S: f32 = 0.5;
const EPISODE_STEPS: usize = 25;

struct PointTask {
    position: [f32; 2],
    goal: [f32; 2],
}

impl PointTask {
    fn new(rng: &mut ChaCha8Rng) -> Self {
        Self { position: [0.0, 0.0], goal: [rng.random_range(0.5..1.5), rng.random_range(-1.0..1.0)] }
    }

    fn obs(&self) -> [f32; 2] {
        [self.goal[0] - self.position[0], self.goal[1] - self.position[1]]
    }

    /// Apply (v, w) for one step; return the reward.
    fn step(&mut self, action: &[f32]) -> f32 {
        self.position[0] += action[0].clamp(0.0, 0.4) * STEP_S;
        self.position[1] += action[1].clamp(-0.4, 0.4) * STEP_S;
        let [dx, dy] = self.obs();
        -(dx * dx + dy * dy).sqrt()
    }
}

/// (obs, action, reward, next obs).
type Transition = ([f32; 2], [f32; 2], f32, [f32; 2]);

/// A bounded ring of transitions with uniform seeded sampling.
struct Replay {
    capacity: usize,
    transitions: Vec<Transition>,
    next_slot: usize,
}

impl Replay {
    fn push(&mut self, transition: Transition) {
        if self.transitions.len() < self.capacity {
            self.transitions.push(transition);
        } else {
            self.transitions[self.next_slot] = transition;
        }
        self.next_slot = (self.next_slot + 1) % self.capacity;
    }

    fn sample(&self, batch: &mut Minibatch, size: usize, rng: &mut ChaCha8Rng) {
        batch.clear();
        for _ in 0..size {
            let (obs, action, reward, next_obs) = &self.transitions[rng.random_range(0..self.transitions.len())];
            batch.push(obs, action, *reward, next_obs, false);
        }
    }
}

fn evaluate(mut choose: impl FnMut(&[f32; 2], &mut [f32; 2])) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let episodes = 20;
    let mut total = 0.0;
    for _ in 0..episodes {
        let mut task = PointTask::new(&mut rng);
        for _ in 0..EPISODE_STEPS {
            let mut action = [0.0; 2];
            choose(&task.obs(), &mut action);
            total += task.step(&action);
        }
    }
    total / episodes as f32
}

#[test]
fn the_trained_policy_beats_a_random_policy_on_a_point_reaching_task() {
    let config = AgentConfig {
        obs_dim: 2,
        actor_hidden_sizes: [32, 32],
        critic_hidden_sizes: [64, 32],
        gamma: 0.9,
        tau: 0.01,
        minibatch_size: 64,
        seed: 3,
        ..AgentConfig::default()
    };
    // Sigma ends at 0.5 (1 - 5e-4)^3000 = 0.11 after the 3,000 noisy steps.
    let noise_config = NoiseConfig { sigma: 0.5, sigma_decay_rate: 5e-4, seed: 4, ..NoiseConfig::default() };
    let mut agent = Agent::new(&config, &noise_config).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut replay = Replay { capacity: 20_000, transitions: Vec::new(), next_slot: 0 };
    let mut batch = Minibatch::with_capacity(config.minibatch_size, 2, 2);
    let warm_up_steps = 250;
    let training_episodes = 120;
    let mut env_steps = 0;
    for _ in 0..training_episodes {
        let mut task = PointTask::new(&mut rng);
        agent.noise_mut().reset();
        for _ in 0..EPISODE_STEPS {
            let obs = task.obs();
            let mut action = [0.0f32; 2];
            agent.act_with_noise(&obs, &mut action);
            let reward = task.step(&action);
            replay.push((obs, action, reward, task.obs()));
            env_steps += 1;
            if env_steps >= warm_up_steps {
                replay.sample(&mut batch, config.minibatch_size, &mut rng);
                agent.update(&batch);
            }
        }
    }

    let mut policy: Policy = agent.policy();
    let trained_return = evaluate(|obs, action| policy.act(obs, 1, action));
    let mut random_rng = ChaCha8Rng::seed_from_u64(6);
    let random_return = evaluate(|_, action| {
        action[0] = random_rng.random_range(0.0..0.4);
        action[1] = random_rng.random_range(-0.4..0.4);
    });
    println!("mean return over 20 goals: trained {trained_return:.2}, random {random_return:.2}");
    assert!(
        trained_return > random_return + 5.0 && trained_return > 0.6 * random_return,
        "trained {trained_return:.2} must beat random {random_return:.2} by > 5 and by > 40 %"
    );
}
