//! The actor and critic networks (paper Figures 6 and 7) as burn modules.
//!
//! Actor: obs -> FC -> ReLU -> FC -> ReLU -> FC(action) -> tanh -> affine to [low, high] per
//! action dimension. Critic: obs -> FC -> ReLU -> FC, action -> FC, added, ReLU -> FC1.
//! Weights start Glorot-uniform and biases at zero (MATLAB's `fullyConnectedLayer` defaults),
//! drawn from a seeded ChaCha generator so that initialisation does not depend on burn's global
//! device RNG.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::AgentConfig;

/// A fully connected layer with Glorot-uniform weights `[input, output]` and zero biases.
fn linear_glorot(input_size: usize, output_size: usize, rng: &mut ChaCha8Rng, device: &Device) -> Linear {
    let limit = (6.0 / (input_size + output_size) as f64).sqrt() as f32;
    let weights: Vec<f32> = (0..input_size * output_size).map(|_| rng.random_range(-limit..=limit)).collect();
    linear_from_values(input_size, output_size, weights, vec![0.0; output_size], device)
}

/// A fully connected layer from row-major weights `[input, output]` and biases `[output]`.
pub fn linear_from_values(
    input_size: usize,
    output_size: usize,
    weights: Vec<f32>,
    biases: Vec<f32>,
    device: &Device,
) -> Linear {
    assert_eq!(weights.len(), input_size * output_size, "weights must be [input, output]");
    assert_eq!(biases.len(), output_size, "biases must be [output]");
    let weight = Tensor::<2>::from_data(TensorData::new(weights, [input_size, output_size]), device);
    let bias = Tensor::<1>::from_data(TensorData::new(biases, [output_size]), device);
    Linear { weight: Param::from_tensor(weight), bias: Some(Param::from_tensor(bias)) }
}

/// The policy network mu(s): observations `[batch, obs_dim]` to actions `[batch, action_dim]`
/// within the action bounds.
#[derive(Module, Debug)]
pub struct Actor {
    /// obs -> hidden 1.
    pub hidden_1: Linear,
    /// hidden 1 -> hidden 2.
    pub hidden_2: Linear,
    /// hidden 2 -> action (before tanh).
    pub output: Linear,
    /// Per action dimension, (low + high) / 2: the action at tanh = 0.
    #[module(skip)]
    pub action_center: Vec<f32>,
    /// Per action dimension, (high - low) / 2: the action's swing at tanh = +-1.
    #[module(skip)]
    pub action_half_range: Vec<f32>,
    /// `action_center` as a plain `[1, action_dim]` constant (made once, not per forward).
    #[module(skip)]
    action_center_tensor: Tensor<2>,
    /// `action_half_range` as a plain `[1, action_dim]` constant.
    #[module(skip)]
    action_half_range_tensor: Tensor<2>,
}

impl Actor {
    /// A freshly initialised actor for `config`, seeded by `config.seed`.
    pub fn new(config: &AgentConfig, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(1);
        let [hidden_1, hidden_2] = config.actor_hidden_sizes;
        let bounds = config.action_bounds();
        let action_center: Vec<f32> = bounds.iter().map(|(low, high)| 0.5 * (low + high)).collect();
        let action_half_range: Vec<f32> = bounds.iter().map(|(low, high)| 0.5 * (high - low)).collect();
        // Constants live on the plain device: combined with autodiff tensors they act as constants.
        let plain_device = device.clone().inner();
        let constant =
            |values: &[f32]| Tensor::<2>::from_data(TensorData::new(values.to_vec(), [1, values.len()]), &plain_device);
        Self {
            hidden_1: linear_glorot(config.obs_dim, hidden_1, &mut rng, device),
            hidden_2: linear_glorot(hidden_1, hidden_2, &mut rng, device),
            output: linear_glorot(hidden_2, config.action_dim, &mut rng, device),
            action_center_tensor: constant(&action_center),
            action_half_range_tensor: constant(&action_half_range),
            action_center,
            action_half_range,
        }
    }

    /// mu(s) for a batch: `[batch, obs_dim]` -> `[batch, action_dim]`.
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        let hidden = relu(self.hidden_1.forward(obs));
        let hidden = relu(self.hidden_2.forward(hidden));
        let squashed = tanh(self.output.forward(hidden));
        squashed * self.action_half_range_tensor.clone() + self.action_center_tensor.clone()
    }
}

/// The action-value network Q(s, a): observations `[batch, obs_dim]` and actions
/// `[batch, action_dim]` to values `[batch, 1]`; with `agent.twin_critics`, a second network of
/// the same shape in `twin` (TD3's clipped double Q).
#[derive(Module, Debug)]
pub struct Critic {
    /// obs -> obs hidden 1.
    pub obs_hidden_1: Linear,
    /// obs hidden 1 -> obs hidden 2 (no activation before the merge).
    pub obs_hidden_2: Linear,
    /// action -> action hidden, same width as obs hidden 2.
    pub action_hidden: Linear,
    /// merged hidden -> Q.
    pub output: Linear,
    /// The second critic (`agent.twin_critics`): the same four layers in the order above, its
    /// own weights.
    pub twin: Option<[Linear; 4]>,
}

/// The critic's layers: obs -> FC -> ReLU -> FC, action -> FC, added, ReLU -> FC1.
fn critic_layers(config: &AgentConfig, rng: &mut ChaCha8Rng, device: &Device) -> [Linear; 4] {
    let [hidden_1, hidden_2] = config.critic_hidden_sizes;
    [
        linear_glorot(config.obs_dim, hidden_1, rng, device),
        linear_glorot(hidden_1, hidden_2, rng, device),
        linear_glorot(config.action_dim, config.critic_action_hidden_size(), rng, device),
        linear_glorot(hidden_2, 1, rng, device),
    ]
}

fn critic_forward(layers: [&Linear; 4], obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
    let [obs_hidden_1, obs_hidden_2, action_hidden, output] = layers;
    let obs_path = obs_hidden_2.forward(relu(obs_hidden_1.forward(obs)));
    let action_path = action_hidden.forward(action);
    output.forward(relu(obs_path + action_path))
}

impl Critic {
    /// A freshly initialised critic for `config`, seeded by `config.seed` (the twin on a stream
    /// of its own, so the first critic's weights do not depend on the switch).
    pub fn new(config: &AgentConfig, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(2);
        let [obs_hidden_1, obs_hidden_2, action_hidden, output] = critic_layers(config, &mut rng, device);
        let twin = config.twin_critics.then(|| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(3);
            critic_layers(config, &mut rng, device)
        });
        Self { obs_hidden_1, obs_hidden_2, action_hidden, output, twin }
    }

    /// Q(s, a) of the first critic for a batch: `[batch, obs_dim]`, `[batch, action_dim]` ->
    /// `[batch, 1]`.
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        critic_forward([&self.obs_hidden_1, &self.obs_hidden_2, &self.action_hidden, &self.output], obs, action)
    }

    /// Q2(s, a) of the twin, `None` without one.
    pub fn twin_forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Option<Tensor<2>> {
        let twin = self.twin.as_ref()?;
        Some(critic_forward(twin.each_ref(), obs, action))
    }

    /// min(Q1, Q2)(s, a) with a twin (the clipped double-Q target), else Q(s, a).
    pub fn forward_min(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let q = self.forward(obs.clone(), action.clone());
        match self.twin_forward(obs, action) {
            Some(q2) => q.min_pair(q2),
            None => q,
        }
    }
}
