//! DDPG on burn: actor and critic networks (paper Figures 6 and 7), the update step (Eq. 1-5),
//! exploration noise, a fast plain policy for actors, weights for broadcast and exact-resume
//! checkpoints.
//!
//! Everything here is pure and seeded: no processes, no transport, no file I/O. Byte formats
//! ([`weights`], [`checkpoint`]) are produced and checked here; callers move and store the bytes.
//!
//! - [`config`]: [`AgentConfig`] and [`NoiseConfig`], serde structs with `validate()`.
//! - [`networks`]: [`Actor`] and [`Critic`] burn modules.
//! - [`agent`]: [`Agent`], [`Minibatch`] and the update step.
//! - [`adam`]: Adam with L2 regularisation fused per parameter, in burn's optimiser framework.
//! - [`noise`]: [`ExplorationNoise`], Ornstein-Uhlenbeck or Gaussian.
//! - [`policy`]: [`Policy`], the plain inference path, batch of K observations per call.
//! - `readback`: tensor values read back into host vectors (the update step's and the policy's).
//! - [`weights`]: actor weights as a versioned, hashed, checksummed frame.
//! - [`checkpoint`]: the whole learner state as bytes, for bit-exact resume.

/// burn, re-exported so that users of [`Actor`] and [`Critic`] name the same version.
pub use burn;

pub mod adam;
pub mod agent;
pub mod checkpoint;
pub mod config;
mod denormals;
pub mod hash;
pub mod networks;
pub mod noise;
pub mod policy;
mod readback;
pub mod weights;

pub use agent::{
    average_modules, clip_gradients_per_parameter, soft_update, ActorStepReport, Agent, CriticStepReport, Minibatch,
    UpdateReport,
};
pub use checkpoint::CheckpointError;
pub use config::{AgentConfig, ConfigError, NoiseConfig, NoiseKind};
pub use networks::{Actor, Critic};
pub use noise::{ExplorationNoise, NoiseStateError};
pub use policy::Policy;
pub use weights::{WeightsError, WeightsHeader};
