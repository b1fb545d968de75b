//! The actors' inference path: a plain (non-autodiff) copy of the actor as f32 arrays with a
//! hand-written dense forward, batch of K observations per call, no allocation per call once
//! warmed to the largest K.
//!
//! It computes exactly the burn [`Actor`] forward (checked against it to 1e-5 in the tests):
//! ReLU, ReLU, tanh, then `center + half_range * tanh` per action dimension. burn's per-operation
//! overhead dominates at batch 1 for these small networks, which is why this path exists.

use burn::module::Module;

use crate::config::AgentConfig;
use crate::networks::Actor;
use crate::readback::read_f32;
use crate::weights::{self, WeightsError};

/// One fully connected layer: weights row-major `[input, output]` (burn's layout), biases
/// `[output]`.
#[derive(Debug, Clone, PartialEq)]
struct DenseLayer {
    input_size: usize,
    output_size: usize,
    weights: Vec<f32>,
    biases: Vec<f32>,
}

impl DenseLayer {
    fn from_linear(linear: &burn::nn::Linear) -> Self {
        let [input_size, output_size] = linear.weight.val().dims();
        let weights = read_f32(linear.weight.val());
        let biases = match &linear.bias {
            Some(bias) => read_f32(bias.val()),
            None => vec![0.0; output_size],
        };
        Self { input_size, output_size, weights, biases }
    }

    /// `output = biases + input * weights` for one row: a sum of scaled weight rows, which the
    /// compiler vectorises.
    #[inline]
    fn forward_row(&self, input: &[f32], output: &mut [f32]) {
        debug_assert_eq!(input.len(), self.input_size);
        debug_assert_eq!(output.len(), self.output_size);
        output.copy_from_slice(&self.biases);
        for (x, weight_row) in input.iter().zip(self.weights.chunks_exact(self.output_size)) {
            for (out, weight) in output.iter_mut().zip(weight_row) {
                *out += x * weight;
            }
        }
    }
}

/// A plain actor for inference: the policy an actor process runs.
#[derive(Debug, Clone, PartialEq)]
pub struct Policy {
    config: AgentConfig,
    network_config_hash: u64,
    obs_dim: usize,
    action_dim: usize,
    version: u64,
    hidden_1: DenseLayer,
    hidden_2: DenseLayer,
    output: DenseLayer,
    action_center: Vec<f32>,
    action_half_range: Vec<f32>,
    scratch_1: Vec<f32>,
    scratch_2: Vec<f32>,
}

impl Policy {
    /// A policy holding `actor`'s weights (any device), tagged with policy `version`.
    pub fn from_actor(config: &AgentConfig, actor: &Actor, version: u64) -> Self {
        let actor = actor.valid();
        let hidden_1 = DenseLayer::from_linear(&actor.hidden_1);
        let hidden_2 = DenseLayer::from_linear(&actor.hidden_2);
        let output = DenseLayer::from_linear(&actor.output);
        assert_eq!(hidden_1.input_size, config.obs_dim, "actor does not match config.obs_dim");
        assert_eq!(output.output_size, config.action_dim, "actor does not match config.action_dim");
        Self {
            config: config.clone(),
            network_config_hash: config.network_config_hash(),
            obs_dim: config.obs_dim,
            action_dim: config.action_dim,
            version,
            scratch_1: vec![0.0; hidden_1.output_size],
            scratch_2: vec![0.0; hidden_2.output_size],
            hidden_1,
            hidden_2,
            output,
            action_center: actor.action_center.clone(),
            action_half_range: actor.action_half_range.clone(),
        }
    }

    /// A policy decoded from a weights frame (see [`weights`]) made for `config`.
    /// A frame holding a NaN or an infinity is refused ([`WeightsError::NonFinite`]).
    pub fn from_weights(config: &AgentConfig, bytes: &[u8]) -> Result<Self, WeightsError> {
        let (version, actor) = weights::decode_actor(config, bytes)?;
        let policy = Self::from_actor(config, &actor, version);
        match policy.non_finite_tensor() {
            Some(tensor) => Err(WeightsError::NonFinite { tensor }),
            None => Ok(policy),
        }
    }

    /// The first layer tensor holding a NaN or an infinity, if any.
    pub fn non_finite_tensor(&self) -> Option<&'static str> {
        let finite = |values: &[f32]| values.iter().all(|v| v.is_finite());
        [
            ("hidden_1.weight", &self.hidden_1.weights),
            ("hidden_1.bias", &self.hidden_1.biases),
            ("hidden_2.weight", &self.hidden_2.weights),
            ("hidden_2.bias", &self.hidden_2.biases),
            ("output.weight", &self.output.weights),
            ("output.bias", &self.output.biases),
        ]
        .into_iter()
        .find(|(_, values)| !finite(values))
        .map(|(name, _)| name)
    }

    /// Replace the weights with those of a weights frame and return its policy version. On any
    /// error the current weights and version stay.
    pub fn load_weights(&mut self, bytes: &[u8]) -> Result<u64, WeightsError> {
        let loaded = Self::from_weights(&self.config, bytes)?;
        *self = loaded;
        Ok(self.version)
    }

    /// The agent config the policy was built for.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// The policy version of the weights held.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The network-config hash the weights were made for.
    pub fn network_config_hash(&self) -> u64 {
        self.network_config_hash
    }

    /// Observation length expected per row.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action length written per row.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Deterministic actions mu(s) for `batch_size` observations: `obs` is `[batch_size,
    /// obs_dim]`, `actions_out` is `[batch_size, action_dim]`, both row-major.
    pub fn act(&mut self, obs: &[f32], batch_size: usize, actions_out: &mut [f32]) {
        assert_eq!(obs.len(), batch_size * self.obs_dim, "obs must be [batch_size, obs_dim]");
        assert_eq!(actions_out.len(), batch_size * self.action_dim, "actions_out must be [batch_size, action_dim]");
        for (obs_row, action_row) in obs.chunks_exact(self.obs_dim).zip(actions_out.chunks_exact_mut(self.action_dim)) {
            self.hidden_1.forward_row(obs_row, &mut self.scratch_1);
            self.scratch_1.iter_mut().for_each(|value| *value = value.max(0.0));
            self.hidden_2.forward_row(&self.scratch_1, &mut self.scratch_2);
            self.scratch_2.iter_mut().for_each(|value| *value = value.max(0.0));
            self.output.forward_row(&self.scratch_2, action_row);
            for ((value, center), half_range) in
                action_row.iter_mut().zip(&self.action_center).zip(&self.action_half_range)
            {
                *value = value.tanh() * half_range + center;
            }
        }
    }
}
