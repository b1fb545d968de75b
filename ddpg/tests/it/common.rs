//! Helpers shared by the tests: small configs, seeded minibatches, parameter readers.

use ddpg::burn::module::{Module, ModuleVisitor, Param};
use ddpg::burn::tensor::Tensor;
use ddpg::{AgentConfig, Minibatch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small agent config for fast tests.
pub fn small_config(obs_dim: usize) -> AgentConfig {
    AgentConfig {
        obs_dim,
        actor_hidden_sizes: [16, 16],
        critic_hidden_sizes: [16, 8],
        minibatch_size: 32,
        seed: 11,
        ..AgentConfig::default()
    }
}

/// A seeded minibatch of random transitions within the action bounds.
pub fn random_minibatch(config: &AgentConfig, size: usize, seed: u64) -> Minibatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut batch = Minibatch::with_capacity(size, config.obs_dim, config.action_dim);
    for _ in 0..size {
        let obs: Vec<f32> = (0..config.obs_dim).map(|_| rng.random_range(0.0..1.0)).collect();
        let next_obs: Vec<f32> = (0..config.obs_dim).map(|_| rng.random_range(0.0..1.0)).collect();
        let action: Vec<f32> = config.action_bounds().iter().map(|(low, high)| rng.random_range(*low..*high)).collect();
        batch.push(&obs, &action, rng.random_range(-1.0..1.0), &next_obs, rng.random_bool(0.1));
    }
    batch
}

/// Every float parameter of a module, in visiting order, flattened.
pub fn parameters<M: Module>(module: &M) -> Vec<Vec<f32>> {
    struct Collect(Vec<Vec<f32>>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push(param.val().inner().into_data().try_into_vec::<f32>().unwrap());
        }
    }
    let mut collect = Collect(Vec::new());
    module.visit(&mut collect);
    collect.0
}
