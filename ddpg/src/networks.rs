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
/// `[batch, action_dim]` to values `[batch, 1]`.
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
}

impl Critic {
    /// A freshly initialised critic for `config`, seeded by `config.seed`.
    pub fn new(config: &AgentConfig, device: &Device) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(2);
        let [hidden_1, hidden_2] = config.critic_hidden_sizes;
        Self {
            obs_hidden_1: linear_glorot(config.obs_dim, hidden_1, &mut rng, device),
            obs_hidden_2: linear_glorot(hidden_1, hidden_2, &mut rng, device),
            action_hidden: linear_glorot(config.action_dim, config.critic_action_hidden_size(), &mut rng, device),
            output: linear_glorot(hidden_2, 1, &mut rng, device),
        }
    }

    /// Q(s, a) for a batch: `[batch, obs_dim]`, `[batch, action_dim]` -> `[batch, 1]`.
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let obs_path = self.obs_hidden_2.forward(relu(self.obs_hidden_1.forward(obs)));
        let action_path = self.action_hidden.forward(action);
        self.output.forward(relu(obs_path + action_path))
    }
}
