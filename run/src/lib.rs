//! The run file and the run directory, as every process that reads them shares them:
//!
//! - [`config`]: the whole run config ([`RunConfig`]) loaded and checked once, with one error
//!   type ([`ConfigError`]) and the one agent-versus-simulator check.
//! - [`checkpoint`]: the framed checkpoint files of `<run-dir>/checkpoints/` (and `best/`,
//!   `rounds/`, `average/`, `final/`), written by the learner, read by the learner and `eval`.
//! - [`policy`]: a checkpoint's deterministic policy as a simulator explorer
//!   ([`PolicyController`]), for the learner's validation and `eval`.

pub mod checkpoint;
pub mod config;
pub mod policy;

pub use config::{ConfigError, RunConfig};
pub use policy::PolicyController;
