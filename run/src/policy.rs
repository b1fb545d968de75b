//! A learned policy as an explorer: the actor network run without exploration noise on the env's
//! observation, shared by the learner's validation and `eval`.

use ddpg::Policy;
use sim::env::Env;
use sim::explore::Explorer;

/// A deterministic policy as an explorer: mu(observation), no noise.
#[derive(Debug, Clone)]
pub struct PolicyController {
    policy: Policy,
    action: [f32; 2],
}

impl PolicyController {
    /// Wraps a policy.
    pub fn new(policy: Policy) -> Self {
        Self { policy, action: [0.0; 2] }
    }
    /// The policy version (learner updates) of its weights.
    pub fn version(&self) -> u64 {
        self.policy.version()
    }
}

impl Explorer for PolicyController {
    fn name(&self) -> &'static str {
        "ddpg"
    }
    fn reset(&mut self, _env: &Env, _seed: u64) {}
    fn act(&mut self, env: &Env) -> [f32; 2] {
        self.policy.act(env.observation(), 1, &mut self.action);
        self.action
    }
}
