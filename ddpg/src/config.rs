//! Agent and exploration-noise configuration: the `[agent]` and `[noise]` TOML sections.
//!
//! Defaults are the paper's (paper.md, "Agent (DDPG) and training options"): actor
//! obs -> FC50 -> FC50 -> FC2, critic obs -> FC50 -> FC25 plus action -> FC25, Adam at 1e-3 with
//! L2 1e-4 and gradient threshold 1, gamma 0.995, tau 0.001, minibatch 100, Ornstein-Uhlenbeck
//! noise with mean attraction 0.15 and sigma 0.1 decaying by 1e-5 per step.
//!
//! The outer file is parsed elsewhere; this module gives the serde structs and `validate()`.

use serde::{Deserialize, Serialize};

use crate::hash::Fnv1a64;

/// A config value outside its allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} must be {allowed}, got {got}")]
pub struct ConfigError {
    /// The dotted field name, e.g. `agent.tau`.
    pub field: &'static str,
    /// The allowed range in words, e.g. `in (0, 1]`.
    pub allowed: &'static str,
    /// The value found.
    pub got: String,
}

fn check(ok: bool, field: &'static str, allowed: &'static str, got: impl ToString) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError { field, allowed, got: got.to_string() })
    }
}

/// Largest hidden layer width accepted (a guard against typos that would allocate gigabytes).
pub const HIDDEN_SIZE_MAX: usize = 4096;
/// Largest observation length accepted.
pub const OBS_DIM_MAX: usize = 65_536;

/// The DDPG agent: network sizes, action bounds, optimiser and update settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Observation length, in values (the paper: 50 laser ranges divided by max range).
    pub obs_dim: usize,
    /// Action length, in values: 1 = linear velocity v only, 2 = (v, angular velocity w).
    pub action_dim: usize,
    /// Lowest linear velocity the actor outputs, in m/s (paper Table 2: 0).
    pub v_min_m_per_s: f32,
    /// Highest linear velocity the actor outputs, in m/s (paper Table 2: 0.4).
    pub v_max_m_per_s: f32,
    /// Largest angular velocity magnitude the actor outputs, in rad/s; w is in [-w_max, w_max]
    /// (paper Table 2: 0.4).
    pub w_max_rad_per_s: f32,
    /// Actor hidden layer widths, in units: obs -> FC[0] -> ReLU -> FC[1] -> ReLU -> FC(action)
    /// -> tanh (paper Figure 7: 50, 50).
    pub actor_hidden_sizes: [usize; 2],
    /// Critic observation-path widths, in units: obs -> FC[0] -> ReLU -> FC[1]; the action path
    /// is action -> FC[1], added to the observation path, then ReLU -> FC1 (paper Figure 6:
    /// 50, 25).
    pub critic_hidden_sizes: [usize; 2],
    /// Actor Adam learning rate, per step (paper: 1e-3).
    pub actor_learning_rate: f64,
    /// Critic Adam learning rate, per step (paper: 1e-3).
    pub critic_learning_rate: f64,
    /// L2 regularisation factor, unitless: `factor * weight` is added to each gradient
    /// (paper: 1e-4).
    pub l2_regularization: f32,
    /// Gradient threshold, unitless: each parameter tensor's gradient is rescaled to at most
    /// this L2 norm (paper: 1).
    pub gradient_threshold: f32,
    /// Adam's epsilon, unitless (MATLAB and PyTorch default: 1e-8).
    pub adam_epsilon: f32,
    /// Discount factor gamma, unitless, in [0, 1] (paper: 0.995).
    pub gamma: f32,
    /// Target smoothing factor tau, unitless, in (0, 1]: target = tau * online + (1 - tau) *
    /// target after every update (paper: 0.001).
    pub tau: f32,
    /// Transitions per update, in transitions (paper: 100).
    pub minibatch_size: usize,
    /// Seed of the network weight initialisation.
    pub seed: u64,
    /// Weight of a behaviour-cloning term in the actor loss, unitless, in [0, 100]; 0 = off (the
    /// paper). Above 0 the actor minimises `-mean Q / mean |Q| + guide_weight * mean sum ((mu(s) -
    /// guide) / half range)^2` over the minibatch's guided transitions (TD3+BC's form), the
    /// guide actions coming with the minibatch ([`crate::Minibatch::guide`]).
    pub guide_weight: f32,
    /// Beyond the paper (the Q-filter of Nair et al. 2018): clone the guide only on the rows
    /// where the critic rates the guide's action above the policy's, `Q(s, guide) > Q(s,
    /// mu(s))`, so the guide pulls the actor out of a worse local optimum and never away from a
    /// better one. The learner then also guides rows with the path behind the robot (turning
    /// towards it), which it leaves out without the filter. Needs `guide_weight` above 0.
    pub guide_q_filter: bool,
    /// Steps per return, in [1, 64] (the paper: 1). With n above 1 the actors store
    /// `(s_t, a_t, sum_{i<n} gamma^i r_{t+i}, s_{t+n})` and the Bellman target bootstraps with
    /// `gamma^n`.
    pub n_step: u32,
    /// Beyond the paper (TD3's clipped double Q, Fujimoto et al. 2018): a second critic, both
    /// trained on the same target `r + gamma min(Q1', Q2')(s', mu'(s'))`; the actor follows
    /// the first. Off in the paper.
    pub twin_critics: bool,
    /// Beyond the paper (TD3's target policy smoothing): standard deviation of the Gaussian
    /// noise added to mu'(s') in the Bellman target, in half action ranges (0 = off, the paper).
    pub target_noise: f32,
    /// Largest |target noise|, in half action ranges (TD3: 0.5).
    pub target_noise_clip: f32,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            obs_dim: 50,
            action_dim: 2,
            v_min_m_per_s: 0.0,
            v_max_m_per_s: 0.4,
            w_max_rad_per_s: 0.4,
            actor_hidden_sizes: [50, 50],
            critic_hidden_sizes: [50, 25],
            actor_learning_rate: 1e-3,
            critic_learning_rate: 1e-3,
            l2_regularization: 1e-4,
            gradient_threshold: 1.0,
            adam_epsilon: 1e-8,
            gamma: 0.995,
            tau: 0.001,
            minibatch_size: 100,
            seed: 0,
            guide_weight: 0.0,
            guide_q_filter: false,
            n_step: 1,
            twin_critics: false,
            target_noise: 0.0,
            target_noise_clip: 0.5,
        }
    }
}

impl AgentConfig {
    /// The paper's networks with 400/300 hidden layers (actor 400, 300; critic 400, 300).
    pub fn with_hidden_400_300(mut self) -> Self {
        self.actor_hidden_sizes = [400, 300];
        self.critic_hidden_sizes = [400, 300];
        self
    }

    /// Check every field against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check((1..=OBS_DIM_MAX).contains(&self.obs_dim), "agent.obs_dim", "in [1, 65536]", self.obs_dim)?;
        check((1..=2).contains(&self.action_dim), "agent.action_dim", "1 (v) or 2 (v, w)", self.action_dim)?;
        check(self.v_min_m_per_s.is_finite(), "agent.v_min_m_per_s", "finite", self.v_min_m_per_s)?;
        check(
            self.v_max_m_per_s.is_finite() && self.v_max_m_per_s > self.v_min_m_per_s,
            "agent.v_max_m_per_s",
            "finite and greater than agent.v_min_m_per_s",
            self.v_max_m_per_s,
        )?;
        check(
            self.w_max_rad_per_s.is_finite() && self.w_max_rad_per_s > 0.0,
            "agent.w_max_rad_per_s",
            "finite and > 0",
            self.w_max_rad_per_s,
        )?;
        for (field, sizes) in [
            ("agent.actor_hidden_sizes", self.actor_hidden_sizes),
            ("agent.critic_hidden_sizes", self.critic_hidden_sizes),
        ] {
            check(
                sizes.iter().all(|size| (1..=HIDDEN_SIZE_MAX).contains(size)),
                field,
                "two widths each in [1, 4096]",
                format!("{sizes:?}"),
            )?;
        }
        check(
            self.actor_learning_rate.is_finite() && self.actor_learning_rate > 0.0 && self.actor_learning_rate <= 1.0,
            "agent.actor_learning_rate",
            "in (0, 1]",
            self.actor_learning_rate,
        )?;
        check(
            self.critic_learning_rate.is_finite()
                && self.critic_learning_rate > 0.0
                && self.critic_learning_rate <= 1.0,
            "agent.critic_learning_rate",
            "in (0, 1]",
            self.critic_learning_rate,
        )?;
        check(
            self.l2_regularization.is_finite() && (0.0..=1.0).contains(&self.l2_regularization),
            "agent.l2_regularization",
            "in [0, 1]",
            self.l2_regularization,
        )?;
        check(
            self.gradient_threshold.is_finite() && self.gradient_threshold > 0.0,
            "agent.gradient_threshold",
            "finite and > 0",
            self.gradient_threshold,
        )?;
        check(
            self.adam_epsilon.is_finite() && self.adam_epsilon > 0.0 && self.adam_epsilon <= 1.0,
            "agent.adam_epsilon",
            "in (0, 1]",
            self.adam_epsilon,
        )?;
        check((0.0..=1.0).contains(&self.gamma), "agent.gamma", "in [0, 1]", self.gamma)?;
        check(self.tau > 0.0 && self.tau <= 1.0, "agent.tau", "in (0, 1]", self.tau)?;
        check(
            (1..=1_000_000).contains(&self.minibatch_size),
            "agent.minibatch_size",
            "in [1, 1000000]",
            self.minibatch_size,
        )?;
        check(
            self.guide_weight.is_finite() && (0.0..=100.0).contains(&self.guide_weight),
            "agent.guide_weight",
            "in [0, 100]",
            self.guide_weight,
        )?;
        check(
            !self.guide_q_filter || self.guide_weight > 0.0,
            "agent.guide_q_filter",
            "false unless agent.guide_weight is above 0 (it filters the guide's rows)",
            self.guide_q_filter,
        )?;
        check((1..=64).contains(&self.n_step), "agent.n_step", "in [1, 64]", self.n_step)?;
        check((0.0..=10.0).contains(&self.target_noise), "agent.target_noise", "in [0, 10]", self.target_noise)?;
        check(
            self.target_noise_clip > 0.0 && self.target_noise_clip <= 10.0,
            "agent.target_noise_clip",
            "in (0, 10]",
            self.target_noise_clip,
        )?;
        Ok(())
    }

    /// The action bounds per dimension, `(low, high)`: v in [v_min, v_max], then w in
    /// [-w_max, w_max] when `action_dim` is 2.
    pub fn action_bounds(&self) -> Vec<(f32, f32)> {
        let all = [(self.v_min_m_per_s, self.v_max_m_per_s), (-self.w_max_rad_per_s, self.w_max_rad_per_s)];
        all[..self.action_dim.min(2)].to_vec()
    }

    /// Width of the critic's action path, in units: it equals the second observation-path width,
    /// since the two are added.
    pub fn critic_action_hidden_size(&self) -> usize {
        self.critic_hidden_sizes[1]
    }

    /// A hash of everything that fixes the networks' shapes and output scaling (dimensions,
    /// widths, action bounds), stable across processes: FNV-1a 64. Weights and checkpoints carry
    /// it, and a reader refuses a record whose hash differs from its own config's.
    pub fn network_config_hash(&self) -> u64 {
        let mut hasher = Fnv1a64::new();
        hasher.write_str("ddpg-network-v1");
        hasher.write_u64(self.obs_dim as u64);
        hasher.write_u64(self.action_dim as u64);
        for size in self.actor_hidden_sizes.iter().chain(&self.critic_hidden_sizes) {
            hasher.write_u64(*size as u64);
        }
        for (low, high) in self.action_bounds() {
            hasher.write_f32(low);
            hasher.write_f32(high);
        }
        // Only when on, so that single-critic records keep their hash.
        if self.twin_critics {
            hasher.write_str("twin_critics");
        }
        hasher.finish()
    }

    /// A hash of the training settings beyond the network shapes (learning rates, L2, threshold,
    /// epsilon, gamma, tau, minibatch size, seed, and the guide's weight when it is above 0, so
    /// checkpoints of runs without a guide keep their hash).
    pub fn training_config_hash(&self) -> u64 {
        let mut hasher = Fnv1a64::new();
        hasher.write_str("ddpg-training-v1");
        hasher.write_u64(self.network_config_hash());
        hasher.write_f64(self.actor_learning_rate);
        hasher.write_f64(self.critic_learning_rate);
        hasher.write_f32(self.l2_regularization);
        hasher.write_f32(self.gradient_threshold);
        hasher.write_f32(self.adam_epsilon);
        hasher.write_f32(self.gamma);
        hasher.write_f32(self.tau);
        hasher.write_u64(self.minibatch_size as u64);
        hasher.write_u64(self.seed);
        if self.guide_weight > 0.0 {
            hasher.write_str("guide");
            hasher.write_f32(self.guide_weight);
            // The former `guide_decay_updates` (removed), at its off value 0: kept in the hash
            // so that checkpoints written before the removal keep theirs and still load.
            hasher.write_u64(0);
            if self.guide_q_filter {
                hasher.write_str("guide_q_filter");
            }
        }
        if self.n_step > 1 {
            hasher.write_str("n_step");
            hasher.write_u64(self.n_step as u64);
        }
        if self.target_noise > 0.0 {
            hasher.write_str("target_noise");
            hasher.write_f32(self.target_noise);
            hasher.write_f32(self.target_noise_clip);
        }
        hasher.finish()
    }
}

/// The exploration-noise process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseKind {
    /// Ornstein-Uhlenbeck: `x += mean_attraction * (0 - x) + sigma * N(0, 1)` each step.
    Ou,
    /// Independent Gaussian: `x = sigma * N(0, 1)` each step.
    Gaussian,
}

impl NoiseKind {
    /// The kind's number in the noise state bytes and the noise-config hash: OU 0, Gaussian 1.
    pub(crate) fn code(self) -> u8 {
        match self {
            NoiseKind::Ou => 0,
            NoiseKind::Gaussian => 1,
        }
    }

    /// The kind of [`code`](Self::code) `code`, or `None`.
    pub(crate) fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(NoiseKind::Ou),
            1 => Some(NoiseKind::Gaussian),
            _ => None,
        }
    }
}

/// Exploration noise added to the actor's actions while collecting experience.
///
/// Noise is in normalised action units: a value of 1 is half the action range of that
/// dimension (0.2 m/s for v in [0, 0.4], 0.4 rad/s for w in [-0.4, 0.4]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Noise process: "ou" (paper) or "gaussian".
    pub kind: NoiseKind,
    /// Ornstein-Uhlenbeck mean attraction, per step, in [0, 1] (paper: 0.15). Unused by
    /// "gaussian".
    pub mean_attraction: f64,
    /// Initial standard deviation, in normalised action units (paper: 0.1).
    pub sigma: f64,
    /// Sigma decay rate, per step: `sigma *= 1 - rate` after each sample (paper: 1e-5).
    pub sigma_decay_rate: f64,
    /// Seed of the noise random number generator.
    pub seed: u64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self { kind: NoiseKind::Ou, mean_attraction: 0.15, sigma: 0.1, sigma_decay_rate: 1e-5, seed: 0 }
    }
}

impl NoiseConfig {
    /// Check every field against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check((0.0..=1.0).contains(&self.mean_attraction), "noise.mean_attraction", "in [0, 1]", self.mean_attraction)?;
        check(
            self.sigma.is_finite() && self.sigma >= 0.0 && self.sigma <= 10.0,
            "noise.sigma",
            "in [0, 10]",
            self.sigma,
        )?;
        check(
            (0.0..1.0).contains(&self.sigma_decay_rate),
            "noise.sigma_decay_rate",
            "in [0, 1)",
            self.sigma_decay_rate,
        )?;
        Ok(())
    }

    /// A stable hash of every field (FNV-1a 64), carried by checkpoints.
    pub fn config_hash(&self) -> u64 {
        let mut hasher = Fnv1a64::new();
        hasher.write_str("ddpg-noise-v1");
        hasher.write_u64(u64::from(self.kind.code()));
        hasher.write_f64(self.mean_attraction);
        hasher.write_f64(self.sigma);
        hasher.write_f64(self.sigma_decay_rate);
        // The former `sigma_min` (removed), at its off value 0: kept in the hash so that
        // checkpoints written before the removal keep theirs and still load.
        hasher.write_f64(0.0);
        hasher.write_u64(self.seed);
        hasher.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_paper() {
        let agent = AgentConfig::default();
        agent.validate().unwrap();
        assert_eq!(agent.actor_hidden_sizes, [50, 50]);
        assert_eq!(agent.critic_hidden_sizes, [50, 25]);
        assert_eq!(agent.action_bounds(), vec![(0.0, 0.4), (-0.4, 0.4)]);
        NoiseConfig::default().validate().unwrap();
    }

    #[test]
    fn validate_names_the_field_and_the_range() {
        let config = AgentConfig { tau: 2.0, ..AgentConfig::default() };
        assert_eq!(config.validate().unwrap_err().to_string(), "agent.tau must be in (0, 1], got 2");
        let noise = NoiseConfig { sigma_decay_rate: 1.5, ..NoiseConfig::default() };
        assert_eq!(noise.validate().unwrap_err().to_string(), "noise.sigma_decay_rate must be in [0, 1), got 1.5");
    }

    #[test]
    fn network_hash_changes_with_shapes_and_bounds_only() {
        let base = AgentConfig::default();
        let wider = AgentConfig::default().with_hidden_400_300();
        let other_bounds = AgentConfig { w_max_rad_per_s: 0.5, ..AgentConfig::default() };
        let other_lr = AgentConfig { actor_learning_rate: 1e-4, ..AgentConfig::default() };
        assert_ne!(base.network_config_hash(), wider.network_config_hash());
        assert_ne!(base.network_config_hash(), other_bounds.network_config_hash());
        assert_eq!(base.network_config_hash(), other_lr.network_config_hash());
        assert_ne!(base.training_config_hash(), other_lr.training_config_hash());
    }
}
