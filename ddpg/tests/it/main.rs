//! Integration tests of the ddpg crate: one binary (see Cargo.toml `[[test]] name = "it"`).
//!
//! - `update`: the update step against known values (chain Q, actor ascent, soft update, targets).
//! - `resume`: exact resume from a checkpoint.
//! - `formats`: weights and checkpoint bytes, every corrupt case with its own error.
//! - `policy`: the plain policy against the burn forward.
//! - `learning`: the whole agent learns a small continuous-control task.
//! - `config`: the TOML sections.

mod common;
mod config;
mod formats;
mod learning;
mod policy;
mod resume;
mod update;
