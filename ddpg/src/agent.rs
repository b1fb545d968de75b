//! The DDPG agent: online and target networks, their Adam optimisers, exploration noise and the
//! update step on a minibatch.
//!
//! One update (paper Eq. 1-5), in order:
//! 1. Bellman target from the target networks, `y = r + gamma * (1 - terminal) * Q'(s', mu'(s'))`
//!    (Eq. 4); a transition cut by the step limit (truncated) is bootstrapped, a terminal one is not.
//! 2. Critic loss `L = mean (y - Q(s, a))^2` (Eq. 3), backward, Adam step.
//! 3. Actor loss `-mean Q(s, mu(s))` through a frozen copy of the updated critic (Eq. 5), backward,
//!    Adam step.
//! 4. Soft target update `theta' <- tau theta + (1 - tau) theta'` for both networks (Eq. 1-2).
//!
//! Beyond the paper, off by default (TD3's, Fujimoto et al. 2018): `agent.twin_critics` trains a
//! second critic on the same target, which takes the smaller of the two target critics' values
//! (the critic loss is the sum of both); `agent.target_noise` adds clipped noise to mu'(s') in the
//! target. The actor follows the first critic.
//!
//! Adam carries the L2 regularisation (weight decay added to the gradient) and the per-parameter
//! gradient threshold, both from [`AgentConfig`]. The per-parameter gradient is clipped first,
//! then the L2 term is added, then Adam's moments are updated.
//!
//! The update runs with subnormal floats flushed to zero on its thread (see `denormals`).

use std::any::Any;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use crate::adam::FusedAdam;
use crate::config::{AgentConfig, ConfigError, NoiseConfig};
use crate::denormals::FlushDenormals;
use crate::networks::{Actor, Critic};
use crate::noise::ExplorationNoise;
use crate::policy::Policy;
use crate::readback::read_f32;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Mixed into `agent.seed` for the target-noise draws (`agent.target_noise`), so they are not
/// the networks' initial draws.
const TARGET_NOISE_SEED: u64 = 0x7461_7267_6574_6e6f;

/// A minibatch of transitions, stored flat (row-major, one row per transition).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Minibatch {
    /// Observations s, `[len, obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions a taken in s, `[len, action_dim]`, in action units (m/s, rad/s).
    pub action: Vec<f32>,
    /// Rewards r, `[len]`.
    pub reward: Vec<f32>,
    /// Next observations s', `[len, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// Whether s' ended the episode for good (collision, map explored): no bootstrap. A step-limit
    /// end (truncation) is `false`: it is bootstrapped.
    pub terminal: Vec<bool>,
    /// Guide actions, `[len, action_dim]` in action units, or empty: with
    /// [`AgentConfig::guide_weight`] above 0 the actor step adds a behaviour-cloning term pulling
    /// mu(s) towards them (see [`Agent::update`]).
    pub guide: Vec<f32>,
    /// Per transition, 1 where `guide` holds a guide action and 0 where it does not (`[len]`, or
    /// empty with `guide`).
    pub guide_mask: Vec<f32>,
    /// Importance weights of prioritised replay, `[len]`, or empty (every row weighs 1). With
    /// them the critic loss is `1/N sum w_i (y_i - Q(s_i, a_i))^2` and the update keeps each
    /// row's |TD error| for replay's priorities ([`Agent::td_abs`]).
    pub weight: Vec<f32>,
}

impl Minibatch {
    /// An empty minibatch with room for `capacity` transitions.
    pub fn with_capacity(capacity: usize, obs_dim: usize, action_dim: usize) -> Self {
        Self {
            obs: Vec::with_capacity(capacity * obs_dim),
            action: Vec::with_capacity(capacity * action_dim),
            reward: Vec::with_capacity(capacity),
            next_obs: Vec::with_capacity(capacity * obs_dim),
            terminal: Vec::with_capacity(capacity),
            guide: Vec::new(),
            guide_mask: Vec::new(),
            weight: Vec::new(),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Whether the minibatch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Drop all transitions, keeping the allocation.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.action.clear();
        self.reward.clear();
        self.next_obs.clear();
        self.terminal.clear();
        self.guide.clear();
        self.guide_mask.clear();
        self.weight.clear();
    }

    /// Append one transition.
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminal: bool) {
        self.obs.extend_from_slice(obs);
        self.action.extend_from_slice(action);
        self.reward.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        self.terminal.push(terminal);
    }

    fn assert_shapes(&self, obs_dim: usize, action_dim: usize) {
        let len = self.len();
        assert!(len > 0, "an update needs at least one transition");
        assert_eq!(self.obs.len(), len * obs_dim, "obs must be [len, obs_dim]");
        assert_eq!(self.action.len(), len * action_dim, "action must be [len, action_dim]");
        assert_eq!(self.next_obs.len(), len * obs_dim, "next_obs must be [len, obs_dim]");
        assert_eq!(self.terminal.len(), len, "terminal must be [len]");
        if !(self.guide.is_empty() && self.guide_mask.is_empty()) {
            assert_eq!(self.guide.len(), len * action_dim, "guide must be empty or [len, action_dim]");
            assert_eq!(self.guide_mask.len(), len, "guide_mask must be [len] with a guide");
        }
        assert!(self.weight.is_empty() || self.weight.len() == len, "weight must be empty or [len]");
    }
}

/// What one critic step measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CriticStepReport {
    /// Eq. 3 loss, mean squared Bellman error before the step (with `twin_critics`, the sum of
    /// both critics').
    pub loss: f32,
    /// Mean Q(s, a) over the minibatch before the step.
    pub mean_q: f32,
    /// L2 norm over all critic gradients before clipping and L2 regularisation.
    pub gradient_norm: f32,
}

/// What one actor step measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActorStepReport {
    /// Eq. 5 loss, `-mean Q(s, mu(s))` before the step.
    pub loss: f32,
    /// The behaviour-cloning term before the step: mean over guided transitions of
    /// `sum ((mu(s) - guide) / half range)^2`; 0 without a guide.
    pub guide_loss: f32,
    /// Share of the minibatch's rows the guide was cloned on (after `guide_q_filter`); 0
    /// without a guide.
    pub guide_share: f32,
    /// L2 norm over all actor gradients before clipping and L2 regularisation.
    pub gradient_norm: f32,
}

/// What one full update measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// Eq. 3 critic loss before the step (with `twin_critics`, the sum of both critics').
    pub critic_loss: f32,
    /// Eq. 5 actor loss before the step (= -mean Q(s, mu(s))).
    pub actor_loss: f32,
    /// The behaviour-cloning term before the step (see [`ActorStepReport::guide_loss`]).
    pub guide_loss: f32,
    /// Share of rows the guide was cloned on (see [`ActorStepReport::guide_share`]).
    pub guide_share: f32,
    /// Mean Q(s, a) of the minibatch's own actions before the critic step.
    pub mean_q: f32,
    /// Global L2 norm of the critic gradient before clipping.
    pub critic_gradient_norm: f32,
    /// Global L2 norm of the actor gradient before clipping.
    pub actor_gradient_norm: f32,
    /// Updates done so far, this one included.
    pub update_count: u64,
}

/// The DDPG learner state.
pub struct Agent {
    pub(crate) config: AgentConfig,
    pub(crate) noise_config: NoiseConfig,
    /// Plain device for the target networks and inference.
    pub(crate) plain_device: Device,
    pub(crate) actor: Actor,
    pub(crate) critic: Critic,
    pub(crate) target_actor: Actor,
    pub(crate) target_critic: Critic,
    pub(crate) actor_optimizer: ModuleOptimizer,
    pub(crate) critic_optimizer: ModuleOptimizer,
    pub(crate) noise: ExplorationNoise,
    pub(crate) update_count: u64,
    pub(crate) action_bounds: Vec<(f32, f32)>,
    /// Both learning rates are the config's times this (a schedule's; not checkpointed).
    pub(crate) learning_rate_scale: f64,
    /// |y - Q(s, a)| per row of the last critic step on a weighted minibatch (empty otherwise).
    pub(crate) td_abs: Vec<f32>,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("config", &self.config)
            .field("noise_config", &self.noise_config)
            .field("update_count", &self.update_count)
            .finish_non_exhaustive()
    }
}

/// Adam with L2 regularisation from `config`, fused per parameter (see [`crate::adam`]). The
/// gradient threshold is applied before the step by [`clip_gradients_per_parameter`], which
/// shares its norms with the report.
fn adam(config: &AgentConfig) -> ModuleOptimizer {
    FusedAdam::new(config.adam_epsilon, config.l2_regularization).into_module_optimizer()
}

impl Agent {
    /// A fresh agent: networks initialised from `config.seed`, targets equal to them, Adam states
    /// empty, noise seeded from `noise_config.seed` on stream 0. Both configs are validated.
    pub fn new(config: &AgentConfig, noise_config: &NoiseConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        noise_config.validate()?;
        let plain_device = Device::flex();
        let train_device = plain_device.clone().autodiff();
        let actor = Actor::new(config, &train_device);
        let critic = Critic::new(config, &train_device);
        Ok(Self {
            config: config.clone(),
            noise_config: noise_config.clone(),
            target_actor: actor.valid(),
            target_critic: critic.valid(),
            actor,
            critic,
            actor_optimizer: adam(config),
            critic_optimizer: adam(config),
            noise: ExplorationNoise::new(noise_config, config.action_dim, 0),
            update_count: 0,
            action_bounds: config.action_bounds(),
            learning_rate_scale: 1.0,
            td_abs: Vec::new(),
            plain_device,
        })
    }

    /// The agent's config.
    pub fn config(&self) -> &AgentConfig {
        &self.config
    }

    /// The noise config.
    pub fn noise_config(&self) -> &NoiseConfig {
        &self.noise_config
    }

    /// Scales both learning rates from the next update on (a schedule; 1 = the config's).
    /// Panics unless `scale` is in (0, 1].
    pub fn set_learning_rate_scale(&mut self, scale: f64) {
        assert!(scale > 0.0 && scale <= 1.0, "learning-rate scale {scale} not in (0, 1]");
        self.learning_rate_scale = scale;
    }

    /// |y - Q(s, a)| per row, before the step, of the last update on a minibatch with importance
    /// weights (prioritised replay's new priorities); empty after one without.
    pub fn td_abs(&self) -> &[f32] {
        &self.td_abs
    }

    /// [`Agent::td_abs`], moved out (left empty): for sending without a copy.
    pub fn take_td_abs(&mut self) -> Vec<f32> {
        std::mem::take(&mut self.td_abs)
    }

    /// Updates done so far.
    pub fn update_count(&self) -> u64 {
        self.update_count
    }

    /// The exploration noise process.
    pub fn noise(&self) -> &ExplorationNoise {
        &self.noise
    }

    /// The exploration noise process, mutable (reset it at episode start).
    pub fn noise_mut(&mut self) -> &mut ExplorationNoise {
        &mut self.noise
    }

    /// The online actor (autodiff device).
    pub fn actor(&self) -> &Actor {
        &self.actor
    }

    /// The online critic (autodiff device).
    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    /// The target actor (plain device).
    pub fn target_actor(&self) -> &Actor {
        &self.target_actor
    }

    /// The target critic (plain device).
    pub fn target_critic(&self) -> &Critic {
        &self.target_critic
    }

    /// Whether every parameter of the online actor and critic is finite: the learner's
    /// divergence guard reads it before it broadcasts or checkpoints.
    pub fn is_finite(&self) -> bool {
        crate::readback::module_is_finite(&self.actor) && crate::readback::module_is_finite(&self.critic)
    }

    /// Fault injection for the divergence guard's tests: every online actor parameter becomes
    /// NaN, as after a diverged update.
    pub fn poison_actor(&mut self) {
        struct Poison;
        impl ModuleMapper for Poison {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                param.map(|value| value.mul_scalar(f32::NAN))
            }
        }
        self.actor = self.actor.clone().map(&mut Poison);
    }

    /// A fast plain policy holding a copy of the online actor's current weights.
    pub fn policy(&self) -> Policy {
        Policy::from_actor(&self.config, &self.actor.valid(), self.update_count)
    }

    fn plain_tensor(&self, values: &[f32], rows: usize, columns: usize) -> Tensor<2> {
        Tensor::from_data(TensorData::new(values.to_vec(), [rows, columns]), &self.plain_device)
    }

    /// Deterministic actions mu(s) of the online actor for `batch_size` observations, through
    /// burn (the reference path; [`Policy`] is the fast one).
    pub fn act(&self, obs: &[f32], batch_size: usize, actions_out: &mut [f32]) {
        let [obs_dim, action_dim] = [self.config.obs_dim, self.config.action_dim];
        assert_eq!(obs.len(), batch_size * obs_dim, "obs must be [batch_size, obs_dim]");
        assert_eq!(actions_out.len(), batch_size * action_dim, "actions_out must be [batch_size, action_dim]");
        let actions = self.actor.valid().forward(self.plain_tensor(obs, batch_size, obs_dim));
        actions_out.copy_from_slice(&read_f32(actions));
    }

    /// mu(s) plus exploration noise, clipped to the bounds, for one observation.
    pub fn act_with_noise(&mut self, obs: &[f32], action_out: &mut [f32]) {
        self.act(obs, 1, action_out);
        self.noise.perturb(action_out, &self.action_bounds);
    }

    /// Q(s, a) of the online critic for `batch_size` pairs, through burn.
    pub fn q_values(&self, obs: &[f32], action: &[f32], batch_size: usize) -> Vec<f32> {
        let [obs_dim, action_dim] = [self.config.obs_dim, self.config.action_dim];
        let q = self
            .critic
            .valid()
            .forward(self.plain_tensor(obs, batch_size, obs_dim), self.plain_tensor(action, batch_size, action_dim));
        read_f32(q)
    }

    /// Q(s, mu(s)) of the online critic and actor, through burn.
    pub fn q_values_of_policy(&self, obs: &[f32], batch_size: usize) -> Vec<f32> {
        let obs = self.plain_tensor(obs, batch_size, self.config.obs_dim);
        let actor = self.actor.valid();
        let q = self.critic.valid().forward(obs.clone(), actor.forward(obs));
        read_f32(q)
    }

    /// Eq. 4 Bellman targets `y` for a minibatch, `[len]`, from the target networks.
    pub fn bellman_targets(&self, batch: &Minibatch) -> Vec<f32> {
        let _flush = FlushDenormals::new();
        read_f32(self.bellman_target_tensor(&self.batch_tensors(batch)))
    }

    /// The minibatch as plain tensors, made once per update. Plain inputs act as constants for
    /// the autodiff networks, so the same tensors serve targets, critic and actor.
    fn batch_tensors(&self, batch: &Minibatch) -> BatchTensors {
        batch.assert_shapes(self.config.obs_dim, self.config.action_dim);
        let len = batch.len();
        // gamma^n * (1 - terminal), per transition: 0 for a terminal s', gamma^n for a truncated
        // one (n = agent.n_step: s' is n steps after s).
        let gamma = match self.config.n_step {
            1 => self.config.gamma,
            n => self.config.gamma.powi(n as i32),
        };
        let discount: Vec<f32> = batch.terminal.iter().map(|&end| if end { 0.0 } else { gamma }).collect();
        BatchTensors {
            obs: self.plain_tensor(&batch.obs, len, self.config.obs_dim),
            action: self.plain_tensor(&batch.action, len, self.config.action_dim),
            reward: self.plain_tensor(&batch.reward, len, 1),
            next_obs: self.plain_tensor(&batch.next_obs, len, self.config.obs_dim),
            discount: self.plain_tensor(&discount, len, 1),
            guide: self.guide_tensors(batch),
            weight: (!batch.weight.is_empty()).then(|| self.plain_tensor(&batch.weight, len, 1)),
        }
    }

    /// The behaviour-cloning weight of every update: [`AgentConfig::guide_weight`].
    pub fn guide_weight(&self) -> f32 {
        self.config.guide_weight
    }

    /// The guide and its mask, when the behaviour-cloning term is on and `batch` has at least one
    /// guided transition.
    fn guide_tensors(&self, batch: &Minibatch) -> Option<(Tensor<2>, Tensor<2>)> {
        if self.guide_weight() <= 0.0 || !batch.guide_mask.iter().any(|&m| m > 0.0) {
            return None;
        }
        let len = batch.len();
        Some((
            self.plain_tensor(&batch.guide, len, self.config.action_dim),
            self.plain_tensor(&batch.guide_mask, len, 1),
        ))
    }

    /// Eq. 4: `y = r + gamma * (1 - terminal) * Q'(s', mu'(s'))`, `[len, 1]` on the plain device;
    /// with `twin_critics` the smaller of the two target critics' values, with `target_noise`
    /// mu'(s') plus clipped noise, kept in the action bounds (TD3).
    fn bellman_target_tensor(&self, batch: &BatchTensors) -> Tensor<2> {
        let mut next_action = self.target_actor.forward(batch.next_obs.clone()); // mu'(s')
        if self.config.target_noise > 0.0 {
            next_action = self.smoothed(next_action);
        }
        let next_q = self.target_critic.forward_min(batch.next_obs.clone(), next_action); // Q'(s', mu'(s'))
        batch.reward.clone() + next_q * batch.discount.clone() // Eq. 4: y = r + gamma (1 - terminal) Q'
    }

    /// `action + clip(N(0, target_noise), +-target_noise_clip)` per dimension, in half action
    /// ranges, clamped to the bounds. The draws follow the agent's seed and update count, so a
    /// resumed run draws what an uninterrupted one would.
    fn smoothed(&self, action: Tensor<2>) -> Tensor<2> {
        let [rows, columns] = action.dims();
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ TARGET_NOISE_SEED);
        rng.set_stream(self.update_count);
        let (sigma, clip) = (self.config.target_noise, self.config.target_noise_clip);
        let mut values = read_f32(action);
        for (i, value) in values.iter_mut().enumerate() {
            let (low, high) = self.action_bounds[i % columns];
            let normal: f32 = StandardNormal.sample(&mut rng);
            let noise = (sigma * normal).clamp(-clip, clip) * 0.5 * (high - low);
            *value = (*value + noise).clamp(low, high);
        }
        self.plain_tensor(&values, rows, columns)
    }

    /// One full DDPG update on `batch` (Eq. 1-5): critic step, actor step, soft target update.
    pub fn update(&mut self, batch: &Minibatch) -> UpdateReport {
        let _flush = FlushDenormals::new(); // subnormals are 3x slower: see `denormals`
        let batch = self.batch_tensors(batch);
        let critic = self.critic_step_on(&batch); // Eq. 3-4
        let actor = self.actor_step_on(&batch); // Eq. 5
        self.soft_update_targets(); // Eq. 1-2
        self.update_count += 1;
        UpdateReport {
            critic_loss: critic.loss,
            actor_loss: actor.loss,
            guide_loss: actor.guide_loss,
            guide_share: actor.guide_share,
            mean_q: critic.mean_q,
            critic_gradient_norm: critic.gradient_norm,
            actor_gradient_norm: actor.gradient_norm,
            update_count: self.update_count,
        }
    }

    /// Critic step alone (no actor step, no soft update, no count): minimise the Eq. 3 loss
    /// against the Eq. 4 targets.
    pub fn critic_step(&mut self, batch: &Minibatch) -> CriticStepReport {
        let _flush = FlushDenormals::new();
        let batch = self.batch_tensors(batch);
        self.critic_step_on(&batch)
    }

    fn critic_step_on(&mut self, batch: &BatchTensors) -> CriticStepReport {
        let target_q = self.bellman_target_tensor(batch); // Eq. 4, no gradient
        let q = self.critic.forward(batch.obs.clone(), batch.action.clone()); // Q(s, a)
        let mean_q = q.clone().inner().mean();
        // With a twin, both critics learn the same target: the loss is the sum of theirs.
        let twin_td = self.critic.twin_forward(batch.obs.clone(), batch.action.clone()).map(|q2| q2 - target_q.clone());
        let td = q - target_q;
        let squared = |td: Tensor<2>| match batch.weight.as_ref() {
            None => td.square().mean(), // Eq. 3: L = 1/N sum (y - Q(s, a))^2
            // Prioritised replay: 1/N sum w_i (y_i - Q)^2.
            Some(weight) => (td.square() * weight.clone()).mean(),
        };
        if batch.weight.is_some() {
            // |y - Q| of the first critic for the priorities.
            self.td_abs = read_f32(td.clone().inner().abs());
        } else {
            self.td_abs.clear();
        }
        let loss = match twin_td {
            Some(twin_td) => squared(td) + squared(twin_td),
            None => squared(td),
        };
        let mut gradients = GradientsParams::from_grads(loss.backward(), &self.critic);
        let threshold = self.config.gradient_threshold;
        let ([loss, mean_q], gradient_norm) =
            clip_gradients_per_parameter(&self.critic, &mut gradients, threshold, [loss.inner(), mean_q]);
        let lr = self.config.critic_learning_rate * self.learning_rate_scale;
        self.critic = self.critic_optimizer.step(lr, self.critic.clone(), gradients); // Adam + L2
        CriticStepReport { loss, mean_q, gradient_norm }
    }

    /// Actor step alone (no critic step, no soft update, no count): follow the deterministic
    /// policy gradient through a frozen critic (Eq. 5).
    pub fn actor_step(&mut self, batch: &Minibatch) -> ActorStepReport {
        let _flush = FlushDenormals::new();
        let batch = self.batch_tensors(batch);
        self.actor_step_on(&batch)
    }

    fn actor_step_on(&mut self, batch: &BatchTensors) -> ActorStepReport {
        let frozen_critic = self.critic.valid(); // plain copy: a constant for autodiff
        let policy_action = self.actor.forward(batch.obs.clone()); // mu(s)
        let policy_q = frozen_critic.forward(batch.obs.clone(), policy_action.clone()); // Q(s, mu(s))
        let q_loss = policy_q.clone().mean().neg(); // Eq. 5: ascend 1/N sum Q(s, mu(s))
        let Some((guide, mask)) = batch.guide.as_ref() else {
            let scalars = [q_loss.clone().inner()];
            let ([loss], gradient_norm) = self.actor_descend(q_loss, scalars);
            return ActorStepReport { loss, guide_loss: 0.0, guide_share: 0.0, gradient_norm };
        };
        // Beyond the paper (TD3+BC's form): -mean Q / mean |Q| + weight * the behaviour-cloning
        // term, with mean |Q| a constant, so the weight does not depend on the reward's scale.
        let batch_len = policy_q.dims()[0];
        let q_scale = policy_q.clone().abs().mean().detach().clamp_min(1e-6);
        let half_range: Vec<f32> = self.action_bounds.iter().map(|(low, high)| 0.5 * (high - low)).collect();
        let half_range = self.plain_tensor(&half_range, 1, self.config.action_dim);
        let error = (policy_action - guide.clone()) / half_range;
        let mask = if self.config.guide_q_filter {
            // The Q-filter: only the rows where the critic rates the guide above mu(s).
            let guide_q = frozen_critic.forward(batch.obs.clone(), guide.clone());
            mask.clone() * guide_q.greater(policy_q.detach()).float()
        } else {
            mask.clone()
        };
        // Mean over the rows cloned (a 0/1 mask: its sum is their count, exactly).
        let cloned = mask.clone().sum();
        let guide_loss = (error.square().sum_dim(1) * mask).sum() / cloned.clone().clamp_min(1.0);
        let accepted = cloned / batch_len as f32;
        let scalars = [q_loss.clone().inner(), guide_loss.clone().inner(), accepted.inner()];
        let loss = q_loss / q_scale + guide_loss * self.guide_weight();
        let ([loss, guide_loss, guide_share], gradient_norm) = self.actor_descend(loss, scalars);
        ActorStepReport { loss, guide_loss, guide_share, gradient_norm }
    }

    /// Backward of `loss` into the actor, the per-parameter gradient threshold, an Adam step;
    /// returns `scalars` read back with the gradients' norm, and that norm before clipping.
    fn actor_descend<const N: usize>(&mut self, loss: Tensor<1>, scalars: [Tensor<1>; N]) -> ([f32; N], f32) {
        let mut all_gradients = loss.backward();
        let mut gradients = GradientsParams::from_module(&mut all_gradients, &self.actor);
        let threshold = self.config.gradient_threshold;
        let (values, gradient_norm) = clip_gradients_per_parameter(&self.actor, &mut gradients, threshold, scalars);
        let lr = self.config.actor_learning_rate * self.learning_rate_scale;
        self.actor = self.actor_optimizer.step(lr, self.actor.clone(), gradients); // Adam + L2
        (values, gradient_norm)
    }

    /// Eq. 1-2: `theta' <- tau theta + (1 - tau) theta'` for the actor and the critic.
    pub fn soft_update_targets(&mut self) {
        let _flush = FlushDenormals::new();
        let tau = self.config.tau;
        self.target_actor = soft_update(self.target_actor.clone(), &self.actor, tau); // Eq. 2
        self.target_critic = soft_update(self.target_critic.clone(), &self.critic, tau);
        // Eq. 1
    }
}

/// A minibatch as plain tensors.
struct BatchTensors {
    obs: Tensor<2>,
    action: Tensor<2>,
    reward: Tensor<2>,
    next_obs: Tensor<2>,
    /// `gamma * (1 - terminal)` per transition, `[len, 1]`.
    discount: Tensor<2>,
    /// Guide actions `[len, action_dim]` and mask `[len, 1]`, when the behaviour-cloning term is
    /// on.
    guide: Option<(Tensor<2>, Tensor<2>)>,
    /// Importance weights `[len, 1]` (prioritised replay), or `None`: every row weighs 1.
    weight: Option<Tensor<2>>,
}

/// The gradient threshold (MATLAB's `GradientThreshold` with the "l2norm" method, burn's
/// `GradientClipping::Norm`): each parameter tensor's gradient `g` with L2 norm above
/// `threshold` becomes `g * threshold / norm`. Reads the `scalars` back in the same transfer as
/// the norms and returns them with the global gradient norm before clipping.
///
/// The same arithmetic as burn's clipping (`threshold / (norm + f32::MIN_POSITIVE)`, applied
/// only below 1), with the norms computed once and shared with the report, and no tensor
/// operation at all for the parameters under the threshold.
pub fn clip_gradients_per_parameter<M: Module, const N: usize>(
    module: &M,
    gradients: &mut GradientsParams,
    threshold: f32,
    scalars: [Tensor<1>; N],
) -> ([f32; N], f32) {
    struct SumSquares<'a> {
        gradients: &'a GradientsParams,
        parts: Vec<Tensor<1>>,
    }
    impl ModuleVisitor for SumSquares<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(gradient) = self.gradients.get::<D>(param.id) {
                self.parts.push(gradient.square().sum());
            }
        }
    }
    struct Clip<'a> {
        gradients: &'a mut GradientsParams,
        norms: std::slice::Iter<'a, f32>,
        threshold: f32,
    }
    impl ModuleVisitor for Clip<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let Some(gradient) = self.gradients.remove::<D>(param.id) else {
                return;
            };
            let norm = *self.norms.next().expect("one norm per gradient");
            let coefficient = self.threshold / (norm + f32::MIN_POSITIVE);
            let gradient = if coefficient < 1.0 { gradient.mul_scalar(coefficient) } else { gradient };
            self.gradients.register::<D>(param.id, gradient);
        }
    }
    let mut sum_squares = SumSquares { gradients, parts: scalars.to_vec() };
    module.visit(&mut sum_squares);
    let values = read_f32(Tensor::cat(sum_squares.parts, 0)); // one transfer
    let mut scalars_out = [0.0; N];
    scalars_out.copy_from_slice(&values[..N]);
    let norms: Vec<f32> = values[N..].iter().map(|sum| sum.sqrt()).collect();
    let global_norm = values[N..].iter().sum::<f32>().sqrt();
    module.visit(&mut Clip { gradients, norms: norms.iter(), threshold });
    (scalars_out, global_norm)
}

/// The mean of `modules`' parameters, for modules sharing parameter ids (one network at several
/// points of its training, as [`Agent::actor`]`().valid()` snapshots are): a running mean built
/// with [`soft_update`]. `None` when there are none.
pub fn average_modules<'a, M: Module + Clone + 'a>(modules: impl IntoIterator<Item = &'a M>) -> Option<M> {
    let mut modules = modules.into_iter();
    let mut mean = modules.next()?.clone();
    for (i, module) in modules.enumerate() {
        // After k + 1 modules: mean_k+1 = m / (k + 1) + mean_k * k / (k + 1).
        mean = soft_update(mean, module, 1.0 / (i as f32 + 2.0));
    }
    Some(mean)
}

/// Soft target update on any module pair whose parameters share ids (a target made by
/// `online.valid()` or a clone): each target parameter becomes `tau * online + (1 - tau) *
/// target`, computed on the target's (plain) device. Both modules are visited in the same order;
/// a parameter id that differs there is a programmer error and panics.
pub fn soft_update<M: Module>(target: M, online: &M, tau: f32) -> M {
    struct Collect {
        values: Vec<(ParamId, Box<dyn Any + Send>)>,
    }
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.values.push((param.id, Box::new(param.val().inner())));
        }
    }
    struct Blend {
        online: std::vec::IntoIter<(ParamId, Box<dyn Any + Send>)>,
        tau: f32,
    }
    impl ModuleMapper for Blend {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (online_id, online) = self.online.next().expect("target has more parameters than online");
            assert_eq!(online_id, param.id, "target and online modules must share parameter ids");
            let online = *online.downcast::<Tensor<D>>().expect("same parameter rank");
            let tau = self.tau;
            param.map(|target| online.mul_scalar(tau) + target.mul_scalar(1.0 - tau))
            // Eq. 1-2
        }
    }
    let mut collect = Collect { values: Vec::new() };
    online.visit(&mut collect);
    target.map(&mut Blend { online: collect.values.into_iter(), tau })
}
