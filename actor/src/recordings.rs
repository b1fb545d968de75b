//! Episode recordings of one actor: every `actor.record_every_episodes`-th episode of env 0 into
//! `<run-dir>/recordings/actor-<id>-episode-<n>.mcap` (MCAP with Foxglove schemas, crate
//! `recording`), `n` being env 0's episode id, as in the episode summaries.
//!
//! Bounded: env 0 only, so at most one recording is open; at most `record_max_files` files per
//! actor process, each at most `record_max_bytes`. A recording that fails is dropped (its partial
//! file removed) with a warning; it never stops the actor. Off (`record_every_episodes = 0`),
//! the actor holds no `Recordings` and pays one `Option` check per tick. A restarted actor
//! starts its episode ids at 0 again and overwrites its earlier recordings of the same ids.

use crate::config::ActorConfig;
use anyhow::{Context, Result};
use recording::{EpisodeMeta, EpisodeRecorder, RecorderConfig};
use sim::env::{Env, StepOutcome};
use std::path::{Path, PathBuf};

/// The env whose episodes are recorded.
pub const RECORDED_ENV: usize = 0;

/// What the actor records and the recording in progress.
#[derive(Debug)]
pub struct Recordings {
    dir: PathBuf,
    actor_id: u32,
    map_name: String,
    every_episodes: u64,
    max_files: u32,
    config: RecorderConfig,
    open: Option<EpisodeRecorder>,
    /// Recordings started (the file cap counts these).
    started: u32,
    /// Recordings finished and renamed to their final name.
    pub written: u32,
    /// Recordings dropped after an error.
    pub failed: u32,
}

impl Recordings {
    /// `None` when recording is off; otherwise creates `<run_dir>/recordings`.
    pub fn new(config: &ActorConfig, run_dir: &Path) -> Result<Option<Self>> {
        let actor = &config.actor;
        if actor.record_every_episodes == 0 {
            return Ok(None);
        }
        let dir = run_dir.join("recordings");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating the recordings folder {}", dir.display()))?;
        let recorder_config =
            RecorderConfig { grid_every_steps: actor.record_grid_every_steps, max_bytes: actor.record_max_bytes };
        recorder_config.validate().context("actor.record_max_bytes / actor.record_grid_every_steps")?;
        Ok(Some(Self {
            dir,
            actor_id: config.actor_id,
            map_name: config.sim.world.map.clone(),
            every_episodes: actor.record_every_episodes,
            max_files: actor.record_max_files,
            config: recorder_config,
            open: None,
            started: 0,
            written: 0,
            failed: 0,
        }))
    }

    /// The path of the recording of env 0's episode `episode_id`.
    pub fn path_for(&self, episode_id: u64) -> PathBuf {
        self.dir.join(format!("actor-{}-episode-{episode_id}.mcap", self.actor_id))
    }

    /// Call right after env `env_id` was reset for its episode `episode_id`.
    pub fn episode_started(&mut self, env_id: usize, env: &Env, episode_id: u64, seed: u64, policy_version: u64) {
        if env_id != RECORDED_ENV || !episode_id.is_multiple_of(self.every_episodes) {
            return;
        }
        self.close();
        if self.started >= self.max_files {
            if self.started == self.max_files {
                tracing::info!(
                    actor_id = self.actor_id,
                    max_files = self.max_files,
                    "actor.record_max_files reached; no more recordings"
                );
                self.started += 1; // log once
            }
            return;
        }
        self.started += 1;
        let meta = EpisodeMeta {
            actor_id: self.actor_id,
            env_id: env_id as u32,
            episode_id,
            seed,
            map_name: self.map_name.clone(),
            policy_version,
            start_time_ns: recording::unix_time_ns(),
        };
        match EpisodeRecorder::create(&self.path_for(episode_id), env, &self.config, &meta) {
            Ok(recorder) => self.open = Some(recorder),
            Err(error) => {
                self.failed += 1;
                tracing::warn!(actor_id = self.actor_id, %error, "recording not started");
            }
        }
    }

    /// Call after env `env_id` stepped with `action`; finishes the recording at the episode's end.
    pub fn stepped(&mut self, env_id: usize, env: &Env, action: [f32; 2], outcome: &StepOutcome) {
        if env_id != RECORDED_ENV {
            return;
        }
        let Some(recorder) = self.open.as_mut() else { return };
        if let Err(error) = recorder.record_step(env, action, outcome) {
            self.failed += 1;
            tracing::warn!(actor_id = self.actor_id, %error, "recording dropped");
            self.open = None; // removes the partial file
            return;
        }
        if outcome.terminal || outcome.truncated {
            self.close();
        }
    }

    /// Finishes the open recording, if any (at the episode's end, or when the actor stops).
    pub fn close(&mut self) {
        let Some(recorder) = self.open.take() else { return };
        match recorder.finish() {
            Ok(summary) => {
                self.written += 1;
                tracing::info!(
                    actor_id = self.actor_id,
                    path = %summary.path.display(),
                    bytes = summary.bytes,
                    steps = summary.steps_seen,
                    truncated = summary.truncated,
                    "recording written"
                );
            }
            Err(error) => {
                self.failed += 1;
                tracing::warn!(actor_id = self.actor_id, %error, "recording not finished");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::env::Start;

    fn config(sets: &[&str]) -> ActorConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        ActorConfig::load(&path, &sets, 2).expect("default config with the overrides")
    }

    #[test]
    fn off_holds_no_recorder() {
        let dir = std::env::temp_dir().join(format!("actor-recordings-off-{}", std::process::id()));
        assert!(Recordings::new(&config(&["actor.record_every_episodes=0"]), &dir).unwrap().is_none());
        assert!(!dir.join("recordings").exists());
    }

    #[test]
    fn every_nth_episode_of_env_0_up_to_the_file_cap() {
        let dir = std::env::temp_dir().join(format!("actor-recordings-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let config = config(&["actor.record_every_episodes=2", "actor.record_max_files=2", "episode.max_steps=15"]);
        let mut recordings = Recordings::new(&config, &dir).unwrap().expect("on");
        let truth = sim::maps::builtin("simple", config.sim.world.resolution_m).unwrap().unwrap();
        let mut envs = [Env::with_map(&config.sim, truth.clone()), Env::with_map(&config.sim, truth)];
        let mut steps_of = Vec::new();
        for episode in 0..7u64 {
            for (env_id, env) in envs.iter_mut().enumerate() {
                let seed = crate::episode_seed(1, 2, env_id as u32, episode);
                env.reset(seed, &Start::Random).unwrap();
                recordings.episode_started(env_id, env, episode, seed, 5);
                for k in 0.. {
                    let action = [0.3, if k % 7 < 3 { 0.4 } else { 0.0 }];
                    let outcome = env.step(action).unwrap();
                    recordings.stepped(env_id, env, action, &outcome);
                    if outcome.terminal || outcome.truncated {
                        break;
                    }
                }
                if env_id == RECORDED_ENV {
                    steps_of.push(env.episode().steps as u64);
                }
            }
        }
        recordings.close();
        assert_eq!((recordings.written, recordings.failed), (2, 0));
        let mut names: Vec<String> = std::fs::read_dir(dir.join("recordings"))
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["actor-2-episode-0.mcap", "actor-2-episode-2.mcap"]);
        for episode in [0u64, 2] {
            let info = recording::read_info(&recordings.path_for(episode)).unwrap();
            assert_eq!(info.channel(recording::topics::SCAN).unwrap().message_count, steps_of[episode as usize] + 1);
            assert_eq!(info.metadata_value("episode", "actor_id"), Some("2"));
            assert_eq!(info.metadata_value("episode", "env_id"), Some("0"));
            assert_eq!(info.metadata_value("episode", "episode_id"), Some(episode.to_string().as_str()));
            assert_eq!(info.metadata_value("episode", "policy_version"), Some("5"));
            assert_eq!(info.metadata_value("episode", "map_name"), Some(config.sim.world.map.as_str()));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
