//! Exploration noise: Ornstein-Uhlenbeck (the paper's) or Gaussian, seeded, with sigma decay and
//! an exact byte form of its state for checkpoints.
//!
//! The process runs in normalised action units (1 = half the action range of a dimension);
//! [`ExplorationNoise::perturb`] scales it to each dimension's range, adds it and clips to the
//! bounds.
//!
//! Ornstein-Uhlenbeck, one step per action (discrete form, sample time folded into the constants):
//! `x <- x + mean_attraction * (0 - x) + sigma * N(0, 1)`, then `sigma <- sigma * (1 -
//! sigma_decay_rate)`.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::config::{NoiseConfig, NoiseKind};
use crate::hash::ByteReader;

/// A noise state that could not be read back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NoiseStateError {
    /// The bytes end before the state does.
    #[error("noise state truncated: needed {needed} bytes at offset {position}, have {len}")]
    Truncated {
        /// Bytes the next field needs.
        needed: usize,
        /// Where the field starts.
        position: usize,
        /// Total bytes given.
        len: usize,
    },
    /// The kind byte is neither OU nor Gaussian.
    #[error("noise state has unknown kind byte {0}")]
    UnknownKind(u8),
    /// The state's kind or action length differs from this noise's config.
    #[error("noise state is for {found_kind:?} with {found_action_dim} action values, expected {expected_kind:?} with {expected_action_dim}")]
    Mismatch {
        /// Kind the config asks for.
        expected_kind: NoiseKind,
        /// Action length the config asks for.
        expected_action_dim: usize,
        /// Kind in the bytes.
        found_kind: NoiseKind,
        /// Action length in the bytes.
        found_action_dim: usize,
    },
    /// Bytes remain after the state.
    #[error("noise state has {0} trailing bytes")]
    TrailingBytes(usize),
    /// A value in the state is not finite or out of range.
    #[error("noise state field {0} is out of range")]
    BadValue(&'static str),
}

impl From<crate::hash::ShortRead> for NoiseStateError {
    fn from(short: crate::hash::ShortRead) -> Self {
        Self::Truncated { needed: short.needed, position: short.position, len: short.len }
    }
}

/// A seeded exploration-noise process over `action_dim` action values.
#[derive(Debug, Clone, PartialEq)]
pub struct ExplorationNoise {
    config: NoiseConfig,
    /// Current process value per action dimension, in normalised action units.
    state: Vec<f64>,
    /// Current standard deviation, in normalised action units.
    sigma: f64,
    /// Samples drawn so far.
    step_count: u64,
    rng: ChaCha8Rng,
    /// Set by [`ExplorationNoise::follow_run_steps`]: sigma follows the run's env steps, and a
    /// sample no longer decays it (not part of the byte form: the actors' noise, never saved).
    external_schedule: bool,
}

impl ExplorationNoise {
    /// A fresh process for `action_dim` values, seeded by `config.seed` on ChaCha stream
    /// `stream` (give each actor its own stream).
    pub fn new(config: &NoiseConfig, action_dim: usize, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        rng.set_stream(stream);
        Self {
            config: config.clone(),
            state: vec![0.0; action_dim],
            sigma: config.sigma,
            step_count: 0,
            rng,
            external_schedule: false,
        }
    }

    /// Puts sigma where the decay leaves it after `run_env_steps` env steps of the whole run
    /// (`sigma (1 - sigma_decay_rate)^steps`), and from now on only such calls move it: an actor
    /// calls this with the count each weight frame carries, so the noise at a point of the run
    /// is the same with one actor or many, fast or throttled.
    pub fn follow_run_steps(&mut self, run_env_steps: u64) {
        self.external_schedule = true;
        let decayed = self.config.sigma * (1.0 - self.config.sigma_decay_rate).powf(run_env_steps as f64);
        self.sigma = decayed.max(0.0);
    }

    /// Current standard deviation, in normalised action units.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Samples drawn so far.
    pub fn step_count(&self) -> u64 {
        self.step_count
    }

    /// The current process value per action dimension, in normalised action units.
    pub fn state(&self) -> &[f64] {
        &self.state
    }

    /// Start a new episode: the OU process returns to its mean (0); sigma keeps decaying.
    pub fn reset(&mut self) {
        self.state.iter_mut().for_each(|value| *value = 0.0);
    }

    /// Advance one step and write the noise per action dimension, in normalised units.
    pub fn sample(&mut self, noise_out: &mut [f32]) {
        assert_eq!(noise_out.len(), self.state.len(), "noise_out must have action_dim values");
        let sigma = self.sigma;
        for (value, out) in self.state.iter_mut().zip(noise_out.iter_mut()) {
            let normal: f64 = StandardNormal.sample(&mut self.rng);
            *value = match self.config.kind {
                NoiseKind::Ou => *value + self.config.mean_attraction * (0.0 - *value) + sigma * normal,
                NoiseKind::Gaussian => sigma * normal,
            };
            *out = *value as f32;
        }
        // `max(0.0)`: the floor of the former `noise.sigma_min` at its off value 0, kept so that
        // every sigma (a -0.0 included) keeps its bits.
        if !self.external_schedule {
            self.sigma = (self.sigma * (1.0 - self.config.sigma_decay_rate)).max(0.0);
        }
        self.step_count += 1;
    }

    /// Advance one step and add the noise to `action` (one action of `action_dim` values),
    /// scaled by each dimension's half range and clipped to `bounds` (`(low, high)` per
    /// dimension).
    pub fn perturb(&mut self, action: &mut [f32], bounds: &[(f32, f32)]) {
        assert_eq!(action.len(), bounds.len(), "one bound per action value");
        let mut noise = [0.0f32; 8];
        let noise = &mut noise[..action.len()];
        self.sample(noise);
        for ((value, (low, high)), noise) in action.iter_mut().zip(bounds).zip(noise.iter()) {
            *value = (*value + noise * 0.5 * (high - low)).clamp(*low, *high);
        }
    }

    /// The exact state (process values, sigma, counter, generator position) as bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(64 + 8 * self.state.len());
        bytes.push(self.config.kind.code());
        bytes.extend_from_slice(&(self.state.len() as u32).to_le_bytes());
        for value in &self.state {
            bytes.extend_from_slice(&value.to_bits().to_le_bytes());
        }
        bytes.extend_from_slice(&self.sigma.to_bits().to_le_bytes());
        bytes.extend_from_slice(&self.step_count.to_le_bytes());
        bytes.extend_from_slice(&self.rng.get_seed());
        bytes.extend_from_slice(&self.rng.get_stream().to_le_bytes());
        bytes.extend_from_slice(&self.rng.get_word_pos().to_le_bytes());
        bytes
    }

    /// Restore a state written by [`to_bytes`](Self::to_bytes) into a process built from the
    /// same config and action length. On error `self` is unchanged.
    pub fn load_bytes(&mut self, bytes: &[u8]) -> Result<(), NoiseStateError> {
        let mut reader = ByteReader::new(bytes);
        let code = reader.u8()?;
        let kind = NoiseKind::from_code(code).ok_or(NoiseStateError::UnknownKind(code))?;
        let action_dim = reader.u32()? as usize;
        if kind != self.config.kind || action_dim != self.state.len() {
            return Err(NoiseStateError::Mismatch {
                expected_kind: self.config.kind,
                expected_action_dim: self.state.len(),
                found_kind: kind,
                found_action_dim: action_dim,
            });
        }
        let mut state = Vec::with_capacity(action_dim);
        for _ in 0..action_dim {
            let value = reader.f64()?;
            if !value.is_finite() {
                return Err(NoiseStateError::BadValue("state"));
            }
            state.push(value);
        }
        let sigma = reader.f64()?;
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(NoiseStateError::BadValue("sigma"));
        }
        let step_count = reader.u64()?;
        let seed: [u8; 32] = reader.array()?;
        let stream = reader.u64()?;
        let word_pos = reader.u128()?;
        if reader.remaining() != 0 {
            return Err(NoiseStateError::TrailingBytes(reader.remaining()));
        }
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(word_pos);
        self.state = state;
        self.sigma = sigma;
        self.step_count = step_count;
        self.rng = rng;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_decays_by_its_rate() {
        let config = NoiseConfig { sigma: 0.1, sigma_decay_rate: 0.5, ..NoiseConfig::default() };
        let mut noise = ExplorationNoise::new(&config, 2, 0);
        let mut out = [0.0; 2];
        noise.sample(&mut out);
        assert_eq!(noise.sigma(), 0.05);
        noise.sample(&mut out);
        assert_eq!(noise.sigma(), 0.025);
        noise.sample(&mut out);
        assert_eq!(noise.sigma(), 0.0125);
    }

    #[test]
    fn a_noise_following_the_run_takes_its_sigma_from_the_run_steps_alone() {
        let config = NoiseConfig { sigma: 0.1, sigma_decay_rate: 0.5, ..NoiseConfig::default() };
        let mut noise = ExplorationNoise::new(&config, 2, 0);
        let mut out = [0.0; 2];
        noise.sample(&mut out);
        assert_eq!(noise.sigma(), 0.05, "its own steps decay it before");
        noise.follow_run_steps(3);
        assert_eq!(noise.sigma(), 0.0125, "0.1 x 0.5^3, whatever this env took");
        noise.sample(&mut out);
        noise.sample(&mut out);
        assert_eq!(noise.sigma(), 0.0125, "samples no longer decay it");
        noise.follow_run_steps(0);
        assert_eq!(noise.sigma(), 0.1);
    }

    #[test]
    fn ou_follows_its_recursion() {
        // With sigma 0 the process is deterministic: x <- (1 - theta) x.
        let config = NoiseConfig { sigma: 0.0, ..NoiseConfig::default() };
        let mut noise = ExplorationNoise::new(&config, 1, 0);
        noise.state[0] = 1.0;
        let mut out = [0.0];
        noise.sample(&mut out);
        assert!((out[0] - 0.85).abs() < 1e-7);
        noise.sample(&mut out);
        assert!((out[0] - 0.85 * 0.85).abs() < 1e-7);
    }

    #[test]
    fn ou_stationary_deviation_matches_theory() {
        // Stationary std of x <- (1 - theta) x + sigma e is sigma / sqrt(1 - (1 - theta)^2).
        let config = NoiseConfig { sigma_decay_rate: 0.0, ..NoiseConfig::default() };
        let mut noise = ExplorationNoise::new(&config, 1, 3);
        let mut out = [0.0];
        let count = 200_000;
        let mut sum_squares = 0.0f64;
        for _ in 0..count {
            noise.sample(&mut out);
            sum_squares += f64::from(out[0]).powi(2);
        }
        let measured = (sum_squares / count as f64).sqrt();
        let expected = 0.1 / (1.0f64 - 0.85 * 0.85).sqrt();
        assert!((measured - expected).abs() / expected < 0.05, "{measured} vs {expected}");
    }

    #[test]
    fn state_bytes_resume_the_exact_sequence() {
        let config = NoiseConfig::default();
        let mut original = ExplorationNoise::new(&config, 2, 7);
        let mut out = [0.0; 2];
        for _ in 0..13 {
            original.sample(&mut out);
        }
        let mut restored = ExplorationNoise::new(&config, 2, 0);
        restored.load_bytes(&original.to_bytes()).unwrap();
        assert_eq!(restored, original);
        let mut expected = [0.0; 2];
        for _ in 0..5 {
            original.sample(&mut expected);
            restored.sample(&mut out);
            assert_eq!(out, expected);
        }
    }

    #[test]
    fn bad_state_bytes_are_rejected_and_leave_the_state() {
        let config = NoiseConfig::default();
        let original = ExplorationNoise::new(&config, 2, 7);
        let bytes = original.to_bytes();
        let mut target = ExplorationNoise::new(&config, 2, 9);
        let before = target.clone();
        assert!(matches!(target.load_bytes(&bytes[..10]), Err(NoiseStateError::Truncated { .. })));
        let mut bad_kind = bytes.clone();
        bad_kind[0] = 7;
        assert_eq!(target.load_bytes(&bad_kind), Err(NoiseStateError::UnknownKind(7)));
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(target.load_bytes(&long), Err(NoiseStateError::TrailingBytes(1)));
        let other = ExplorationNoise::new(&config, 1, 7).to_bytes();
        assert!(matches!(target.load_bytes(&other), Err(NoiseStateError::Mismatch { .. })));
        assert_eq!(target, before);
    }

    #[test]
    fn perturb_scales_by_half_range_and_clips() {
        let config = NoiseConfig { sigma: 100.0, kind: NoiseKind::Gaussian, ..NoiseConfig::default() };
        let mut noise = ExplorationNoise::new(&config, 2, 0);
        let bounds = [(0.0, 0.4), (-0.4, 0.4)];
        for _ in 0..100 {
            let mut action = [0.2, 0.0];
            noise.perturb(&mut action, &bounds);
            assert!((0.0..=0.4).contains(&action[0]));
            assert!((-0.4..=0.4).contains(&action[1]));
        }
    }
}
