//! The update loop, on its own thread (burn is synchronous and CPU bound): batches in, DDPG
//! updates, episode counting and the stop rules, weight publication and checkpoints.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use ddpg::burn::module::Module;
use ddpg::{average_modules, Actor, Agent, Minibatch, Policy};
use proto::sections::LearnerSection;
use proto::v1::Weights;
use run::checkpoint::{read_newest_checkpoint, write_checkpoint, LearnerCheckpoint};
use run::RunConfig;
use serde::Serialize;
use tokio::sync::{mpsc, watch};

use crate::batch::decode_batch;
use crate::episodes::{EpisodeLog, StopWindow};
use crate::feed::FeedEvent;
use crate::metrics::LearnerMetrics;
use crate::server::{FinalSelectionProgress, Progress, SharedProgress};
use crate::stop::StopHandle;

/// Why the learner stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// `learner.episode_budget` episodes were counted.
    EpisodeBudget,
    /// The mean return of the last `learner.stop_window_episodes` reached
    /// `learner.stop_mean_return`.
    MeanReturn,
    /// `learner.updates_max` updates were done.
    UpdatesMax,
    /// `learner.wall_time_max_s` passed since the learner started.
    WallTime,
    /// SIGTERM or SIGINT (or a programmatic stop request).
    Signal,
    /// A validation round met the target and `learner.stop_at_target` is on.
    Target,
}

impl StopReason {
    /// The name written to `learner-summary.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::EpisodeBudget => "episode_budget",
            StopReason::MeanReturn => "mean_return",
            StopReason::UpdatesMax => "updates_max",
            StopReason::WallTime => "wall_time",
            StopReason::Signal => "signal",
            StopReason::Target => "target",
        }
    }
}

/// `<run-dir>/learner-summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LearnerSummary {
    /// Updates done.
    pub updates: u64,
    /// The newest published policy version (0 = none).
    pub weight_version: u64,
    /// Episodes counted.
    pub episodes: u64,
    /// Why training stopped.
    pub stop_reason: StopReason,
    /// Training seconds used over the whole run, resumes included.
    pub train_seconds: f64,
    /// Divergence-guard rollbacks of this process.
    pub rollbacks: u64,
    /// Mean return of the stop window (`null` without episodes).
    pub mean_return_last_window: Option<f64>,
    /// The policy in `<run-dir>/average/` (`learner.final_average_rounds` > 1), `null` without.
    pub average: Option<AverageSummary>,
    /// The run's policy picked by the final selection, in `<run-dir>/final/`
    /// (`learner.final_select_episodes` > 0), `null` without.
    #[serde(rename = "final")]
    pub final_policy: Option<FinalSummary>,
    /// The time to target (`null` without validation).
    pub target: Option<TargetSummary>,
}

/// The target of `learner-summary.json` and when the run first met it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TargetSummary {
    /// What a validation round had to reach.
    #[serde(flatten)]
    pub target: crate::validate::Target,
    /// The first round that met it (`null`: none did).
    pub reached: Option<crate::validate::TargetReached>,
}

/// The final selection of `learner-summary.json` (every candidate's numbers are in
/// `<run-dir>/final-selection.csv`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FinalSummary {
    /// Which candidate was picked: `mean` (of the newest rounds' actors, as in `average/`),
    /// `best` (the best validated round, as in `best/`) or `round`.
    pub candidate: String,
    /// The update count of the candidate's round (for `mean`, its newest round).
    pub round_updates: u64,
    /// Candidates scored.
    pub candidates: u32,
    /// Episodes per candidate (`learner.final_select_episodes`).
    pub episodes: u32,
    /// Wall time of the selection, seconds.
    pub seconds: f64,
    /// The pick's coverage per metre, % of the room per metre.
    pub per_metre: f64,
    /// The pick's numbers on the selection's rooms (its `score` as a round's would be).
    #[serde(flatten)]
    pub validation: crate::validate::Validation,
}

/// The columns of `<run-dir>/final-selection.csv`.
pub const FINAL_SELECTION_HEADER: &str =
    "candidate,round_updates,coverage_mean,coverage_worst,collision_rate,metres_mean,per_metre,eligible,chosen";

/// The end-of-run mean policy of `learner-summary.json`: how many rounds' actors it averages and
/// its validation numbers (the columns of `validation.csv`, flattened into this object).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AverageSummary {
    /// Validation rounds averaged.
    pub rounds: u32,
    /// Updates at the oldest round averaged.
    pub first_round_updates: u64,
    /// Updates at the newest round averaged (the checkpoint is tagged with the learner's final
    /// update count, that of its critic).
    pub last_round_updates: u64,
    /// Whether the mean is the run's policy: its score at least the best round's
    /// (`best_round_score`) minus `learner.final_average_margin`. Kept, it is in `average/`;
    /// rejected, in `average-rejected/`, and the run's policy is `best/`.
    pub kept: bool,
    /// The best validation round's score it was compared with (`null` without one).
    pub best_round_score: Option<f64>,
    /// Its validation round.
    #[serde(flatten)]
    pub validation: crate::validate::Validation,
}

/// The paper's stop rules, in order: the episode budget, the moving mean return (only over a
/// full window), and the update bound.
pub fn stop_rule(learner: &LearnerSection, episodes: u64, window: &StopWindow, updates: u64) -> Option<StopReason> {
    if episodes >= learner.episode_budget {
        return Some(StopReason::EpisodeBudget);
    }
    if window.is_full() && window.mean_return().is_some_and(|mean| mean >= learner.stop_mean_return) {
        return Some(StopReason::MeanReturn);
    }
    if updates >= learner.updates_max {
        return Some(StopReason::UpdatesMax);
    }
    None
}

/// The update thread's state.
pub struct Trainer {
    config: RunConfig,
    agent: Agent,
    episodes: u64,
    window: StopWindow,
    log: EpisodeLog,
    run_dir: PathBuf,
    weights: watch::Sender<Option<Weights>>,
    weight_version: u64,
    progress: SharedProgress,
    minibatch: Minibatch,
    inserts_total: u64,
    malformed_batches: u64,
    metrics: LearnerMetrics,
    started: Instant,
    validator: Option<crate::validate::Validator>,
    /// The update count and the actor at the newest `learner.final_average_rounds` validation
    /// rounds (empty when it is 1).
    round_actors: VecDeque<(u64, Actor)>,
    /// Prioritised replay: where each update's |TD errors| go (`None` with uniform replay).
    priorities: Option<crate::priorities::PrioritySender>,
    /// With a guide: the sum of the updates' guide shares and their count since the last
    /// validation round (its log line gives the mean).
    guide_share: (f64, u64),
    /// Training seconds used before this process started (from the resumed checkpoint).
    train_seconds_before: f64,
    /// Resumed from a checkpoint: the actors' random warm-up is over for this run.
    resumed: bool,
    /// Divergence-guard rollbacks so far, and in a row (reset by a good checkpoint).
    rollbacks: u64,
    rollbacks_in_a_row: u32,
    /// Fault injection (`EXPLORE_FAULT_NAN_AT_UPDATE`): poison the actor after this update.
    fault_nan_at_update: Option<u64>,
}

/// The environment variable of the divergence guard's fault injection: after update N the
/// online actor's parameters become NaN (tests only; unset in any real run).
pub const FAULT_NAN_AT_UPDATE_ENV: &str = "EXPLORE_FAULT_NAN_AT_UPDATE";

impl Trainer {
    /// A trainer continuing from `agent` with `episodes` counted and the stop `window`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: RunConfig,
        agent: Agent,
        episodes: u64,
        window: StopWindow,
        log: EpisodeLog,
        run_dir: &Path,
        weights: watch::Sender<Option<Weights>>,
        progress: SharedProgress,
    ) -> Self {
        let minibatch =
            Minibatch::with_capacity(config.agent.minibatch_size, config.agent.obs_dim, config.agent.action_dim);
        let trainer = Self {
            config,
            agent,
            episodes,
            window,
            log,
            run_dir: run_dir.to_path_buf(),
            weights,
            weight_version: 0,
            progress,
            minibatch,
            inserts_total: 0,
            malformed_batches: 0,
            metrics: LearnerMetrics::register(),
            started: Instant::now(),
            validator: None,
            round_actors: VecDeque::new(),
            guide_share: (0.0, 0),
            priorities: None,
            train_seconds_before: 0.0,
            resumed: false,
            rollbacks: 0,
            rollbacks_in_a_row: 0,
            fault_nan_at_update: std::env::var(FAULT_NAN_AT_UPDATE_ENV).ok().and_then(|v| v.parse().ok()),
        };
        trainer.report(false);
        trainer
    }

    /// Continues a resumed run: `train_seconds` already used count toward the wall-time budget
    /// and the learning-rate schedule.
    /// The round actors the end-of-run average takes are read back from `<run-dir>/rounds/`
    /// (the newest `learner.final_average_rounds` at or before the resumed update).
    pub fn resumed_after(mut self, train_seconds: f64) -> anyhow::Result<Self> {
        self.train_seconds_before = train_seconds;
        self.resumed = true;
        let keep = self.config.learner.final_average_rounds as usize;
        let rounds_dir = self.run_dir.join("rounds");
        if keep > 1 && self.validator.is_some() && rounds_dir.is_dir() {
            let resumed_at = self.agent.update_count();
            let mut rounds = run::checkpoint::list_checkpoints(&rounds_dir)?;
            rounds.retain(|(updates, _)| *updates <= resumed_at);
            for (updates, path) in rounds.iter().rev().take(keep).rev() {
                let saved = run::checkpoint::read_checkpoint(path)?;
                let agent = Agent::from_checkpoint_bytes(&self.config.agent, &self.config.noise, &saved.agent)
                    .map_err(|error| run::checkpoint::CheckpointFileError::Agent { path: path.clone(), error })?;
                self.round_actors.push_back((*updates, agent.actor().valid()));
            }
            tracing::info!(rounds = self.round_actors.len(), "validation rounds read back for the end-of-run average");
        }
        Ok(self)
    }

    /// Training seconds used over the run, resumes included.
    pub fn train_seconds(&self) -> f64 {
        self.train_seconds_before + self.started.elapsed().as_secs_f64()
    }

    /// Sends each update's |TD errors| to replay's priorities through `sender` (prioritised
    /// replay; batches without keys send nothing).
    pub fn with_priorities(mut self, sender: Option<crate::priorities::PrioritySender>) -> Self {
        self.priorities = sender;
        self
    }

    /// Validates the policy on `validator`'s schedule (see [`crate::validate`]).
    pub fn with_validator(mut self, validator: Option<crate::validate::Validator>) -> Self {
        self.validator = validator;
        let updates = self.updates();
        if let Some(v) = self.validator.as_mut() {
            v.start_at(updates);
        }
        self
    }

    /// A validation round (the caller checked it is due and the agent finite); keeps the best
    /// policy in `<run-dir>/best/`.
    fn validate(&mut self) -> anyhow::Result<()> {
        let keep = self.config.learner.final_average_rounds as usize;
        if keep > 1 {
            self.round_actors.push_back((self.agent.update_count(), self.agent.actor().valid()));
            while self.round_actors.len() > keep {
                self.round_actors.pop_front();
            }
        }
        // The policy scored: the round's own actor.
        let (policy, checkpoint) = (self.agent.policy(), self.checkpoint_state(None)?);
        let elapsed_s = self.train_seconds();
        let env_steps = self.inserts_total;
        let validator = self.validator.as_mut().expect("checked");
        let (v, best, first_at_target) = validator.round(&policy, elapsed_s, env_steps, || Ok(checkpoint))?;
        if first_at_target {
            let target = validator.target();
            tracing::info!(
                train_seconds = format!("{elapsed_s:.0}"),
                updates = policy.version(),
                env_steps,
                coverage = format!("{:.1} %", 100.0 * v.coverage_mean),
                per_metre = format!("{:.2} %/m", v.per_metre()),
                least_per_metre = target.per_metre.map(|p| format!("{p:.2} %/m")),
                "time to target: the first validation round at the target"
            );
            self.metrics.target_train_seconds.set(elapsed_s);
        }
        tracing::info!(
            updates = policy.version(),
            coverage = format!("{:.1} %", 100.0 * v.coverage_mean),
            worst = format!("{:.1} %", 100.0 * v.coverage_worst),
            collisions = format!("{:.0} %", 100.0 * v.collision_rate),
            metres = format!("{:.0}", v.metres_mean),
            best,
            "validation"
        );
        let (share_sum, updates) = std::mem::take(&mut self.guide_share);
        if updates > 0 {
            tracing::info!(
                share = format!("{:.1} %", 100.0 * share_sum / updates as f64),
                updates,
                "guide rows cloned"
            );
        }
        Ok(())
    }

    /// The mean actor over the newest `rounds` kept round actors, how many it averages and the
    /// update counts of the oldest and the newest of them; `None` with `rounds` 1 or none kept.
    fn mean_of_newest(&self, rounds: u32) -> Option<(Actor, usize, [u64; 2])> {
        if rounds <= 1 || self.round_actors.is_empty() {
            return None;
        }
        let skip = self.round_actors.len().saturating_sub(rounds as usize);
        let newest = self.round_actors.range(skip..);
        let mean = average_modules(newest.clone().map(|(_, actor)| actor))?;
        let first = self.round_actors[skip].0;
        let last = self.round_actors.back().map_or(first, |r| r.0);
        Some((mean, newest.len(), [first, last]))
    }

    /// With `learner.final_average_rounds` > 1 and validation rounds done: scores the mean actor
    /// over the newest rounds and writes it (only that one) to `<run-dir>/average/` when it
    /// validates within `learner.final_average_margin` of the best round, else to
    /// `<run-dir>/average-rejected/`; the other folder, left by an earlier end of a resumed run,
    /// is removed so `average/` never holds a stale policy.
    fn write_average(&mut self) -> anyhow::Result<Option<AverageSummary>> {
        let Some((mean, rounds, [first, last])) = self.mean_of_newest(self.config.learner.final_average_rounds) else {
            return Ok(None);
        };
        let Some(validator) = self.validator.as_ref() else { return Ok(None) };
        let policy = Policy::from_actor(&self.config.agent, &mean, self.agent.update_count());
        let v = validator.evaluate(&policy).context("validating the average policy")?;
        let best_round_score = validator.best_score();
        let kept = best_round_score.is_none_or(|best| v.score >= best - self.config.learner.final_average_margin);
        let [to, other] = if kept { ["average", "average-rejected"] } else { ["average-rejected", "average"] };
        // The other folder goes first: a crash in between leaves no average/ (eval takes best/),
        // never a stale one beside the new verdict.
        let other = self.run_dir.join(other);
        if other.exists() {
            std::fs::remove_dir_all(&other).with_context(|| format!("removing {}", other.display()))?;
        }
        write_checkpoint(&self.run_dir.join(to), &self.checkpoint_state(Some(&mean))?, 1)?;
        let what = if kept {
            "average policy written"
        } else {
            "average policy validated worse than the best round: in average-rejected/, best/ is the run's policy"
        };
        tracing::info!(
            rounds,
            first_round_updates = first,
            last_round_updates = last,
            coverage = format!("{:.1} %", 100.0 * v.coverage_mean),
            worst = format!("{:.1} %", 100.0 * v.coverage_worst),
            collisions = format!("{:.0} %", 100.0 * v.collision_rate),
            metres = format!("{:.0}", v.metres_mean),
            score = format!("{:.4}", v.score),
            best_round_score = ?best_round_score,
            "{what}"
        );
        Ok(Some(AverageSummary {
            rounds: rounds as u32,
            first_round_updates: first,
            last_round_updates: last,
            kept,
            best_round_score,
            validation: v,
        }))
    }

    /// With `learner.final_select_episodes` > 0 and validation rounds done: scores the
    /// candidates (the end-of-run mean, the best round in `best/`, the newest
    /// `learner.final_average_rounds` round actors) on the selection's own rooms, logs them to
    /// `<run-dir>/final-selection.csv` and writes the pick ([`crate::validate::pick_final`])
    /// to `<run-dir>/final/`; with `skip`, nothing. A `final/` left by an earlier end of a
    /// resumed run is removed first, so it never outlives the selection that made it.
    fn select_final(&self, skip: bool) -> anyhow::Result<Option<FinalSummary>> {
        let final_dir = self.run_dir.join("final");
        if final_dir.exists() {
            std::fs::remove_dir_all(&final_dir).with_context(|| format!("removing {}", final_dir.display()))?;
        }
        let learner = &self.config.learner;
        let Some(validator) = self.validator.as_ref().filter(|_| learner.final_select_episodes > 0) else {
            return Ok(None);
        };
        if skip {
            tracing::info!("stopped on request: no final selection (eval takes average/, else best/)");
            return Ok(None);
        }
        let mut candidates: Vec<(&str, u64, Actor)> = Vec::new();
        if let Some((mean, _, [_, last])) = self.mean_of_newest(learner.final_average_rounds) {
            candidates.push(("mean", last, mean));
        }
        let best_dir = self.run_dir.join("best");
        let mut best_updates = None;
        if best_dir.is_dir() {
            let (path, saved) = run::checkpoint::read_newest_checkpoint(&best_dir)?;
            let agent = Agent::from_checkpoint_bytes(&self.config.agent, &self.config.noise, &saved.agent)
                .with_context(|| format!("reading the best round's policy {}", path.display()))?;
            best_updates = Some(saved.updates);
            candidates.push(("best", saved.updates, agent.actor().valid()));
        }
        let oldest = self.round_actors.len().saturating_sub(learner.final_average_rounds as usize);
        for (updates, actor) in self.round_actors.range(oldest..) {
            // The best round's own actor is already in (as `best`).
            if best_updates != Some(*updates) {
                candidates.push(("round", *updates, actor.clone()));
            }
        }
        if candidates.is_empty() {
            return Ok(None);
        }
        let started = Instant::now();
        let per_candidate = learner.final_select_episodes as u64;
        let progress = |update: &dyn Fn(&mut FinalSelectionProgress)| {
            let mut progress = self.progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            update(progress.final_selection.get_or_insert_with(Default::default));
        };
        let scores = candidates
            .iter()
            .enumerate()
            .map(|(i, (_, updates, actor))| {
                progress(&|p| {
                    *p = FinalSelectionProgress {
                        candidate: i as u32 + 1,
                        candidates: candidates.len() as u32,
                        episodes_done: i as u64 * per_candidate,
                        episodes_total: candidates.len() as u64 * per_candidate,
                    }
                });
                let policy = Policy::from_actor(&self.config.agent, actor, *updates);
                validator.evaluate_final(&policy, &|| progress(&|p| p.episodes_done += 1))
            })
            .collect::<anyhow::Result<Vec<_>>>()
            .context("scoring the final selection's candidates");
        self.progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).final_selection = None;
        let scores = scores?;
        let seconds = started.elapsed().as_secs_f64();
        let (eligible, chosen) =
            crate::validate::pick_final(&scores, learner.final_select_coverage_slack).expect("candidates");
        let mut csv = format!("{FINAL_SELECTION_HEADER}\n");
        for (i, ((name, updates, _), v)) in candidates.iter().zip(&scores).enumerate() {
            csv.push_str(&format!(
                "{name},{updates},{:.5},{:.5},{:.4},{:.2},{:.4},{},{}\n", // the header's columns
                v.coverage_mean,
                v.coverage_worst,
                v.collision_rate,
                v.metres_mean,
                v.per_metre(),
                eligible[i] as u8,
                (i == chosen) as u8
            ));
        }
        write_atomic(&self.run_dir.join("final-selection.csv"), csv.as_bytes())?;
        let (name, round_updates, actor) = &candidates[chosen];
        write_checkpoint(&final_dir, &self.checkpoint_state(Some(actor))?, 1)?;
        let v = scores[chosen];
        tracing::info!(
            candidate = name,
            round_updates,
            candidates = candidates.len(),
            episodes = learner.final_select_episodes,
            seconds = format!("{seconds:.1}"),
            coverage = format!("{:.1} %", 100.0 * v.coverage_mean),
            metres = format!("{:.1}", v.metres_mean),
            per_metre = format!("{:.3}", v.per_metre()),
            "final policy picked: in final/"
        );
        Ok(Some(FinalSummary {
            candidate: name.to_string(),
            round_updates: *round_updates,
            candidates: candidates.len() as u32,
            episodes: learner.final_select_episodes,
            seconds,
            per_metre: v.per_metre(),
            validation: v,
        }))
    }

    /// The learner's state; with `actor`, that actor's weights in place of the agent's.
    fn checkpoint_state(&self, actor: Option<&Actor>) -> anyhow::Result<LearnerCheckpoint> {
        let agent = match actor {
            Some(actor) => self.agent.checkpoint_bytes_with_actor(actor),
            None => self.agent.checkpoint_bytes(),
        }
        .context("encoding the agent checkpoint")?;
        Ok(LearnerCheckpoint {
            updates: self.agent.update_count(),
            episodes: self.episodes,
            train_seconds: self.train_seconds(),
            window: self.window.entries(),
            agent,
        })
    }

    /// Updates done.
    pub fn updates(&self) -> u64 {
        self.agent.update_count()
    }

    /// Publishes the actor's current weights, version = the update count. Non-finite weights
    /// are never published (an error; [`Trainer::on_batch`] rolls back before it gets here).
    pub fn publish(&mut self) -> anyhow::Result<()> {
        let version = self.agent.update_count();
        anyhow::ensure!(self.agent.is_finite(), "not publishing policy version {version}: it holds a non-finite value");
        self.broadcast()
    }

    /// [`Trainer::publish`] for an agent already checked finite.
    fn broadcast(&mut self) -> anyhow::Result<()> {
        let version = self.agent.update_count();
        let frame = ddpg::weights::encode_actor(&self.config.agent, self.agent.actor(), version)
            .context("encoding the actor's weights")?;
        let published_unix_ns =
            SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as i64).unwrap_or_default();
        self.weights.send_replace(Some(Weights {
            version,
            network_hash: self.config.agent.network_config_hash(),
            frame: frame.into(),
            published_unix_ns,
            warmup_done: self.warmup_done(),
            env_steps: self.inserts_total,
        }));
        self.weight_version = version;
        self.metrics.weight_version.set(version as f64);
        self.report(false);
        Ok(())
    }

    /// Whether the run's random warm-up is over, so that a (re)started actor acts with the
    /// policy at once: the learner resumed, or replay has taken `actor.random_steps` per actor
    /// slot (`run.actors_max`).
    fn warmup_done(&self) -> bool {
        let warmup = self.config.actor.random_steps.saturating_mul(self.config.run.actors_max as u64);
        self.resumed || self.inserts_total >= warmup
    }

    /// Writes a checkpoint of the agent and the learner's counters; a non-finite agent is
    /// never written (an error).
    pub fn checkpoint(&self) -> anyhow::Result<PathBuf> {
        anyhow::ensure!(
            self.agent.is_finite(),
            "not writing a checkpoint at update {}: the agent holds a non-finite value",
            self.agent.update_count()
        );
        self.write_checkpoint()
    }

    /// [`Trainer::checkpoint`] for an agent already checked finite.
    fn write_checkpoint(&self) -> anyhow::Result<PathBuf> {
        let checkpoint = self.checkpoint_state(None)?;
        let path = write_checkpoint(
            &self.run_dir.join("checkpoints"),
            &checkpoint,
            self.config.learner.checkpoints_kept as usize,
        )?;
        self.metrics.checkpoints.increment(1);
        tracing::debug!(path = %path.display(), "checkpoint written");
        Ok(path)
    }

    fn summary(&self, stop_reason: StopReason) -> LearnerSummary {
        LearnerSummary {
            updates: self.agent.update_count(),
            weight_version: self.weight_version,
            episodes: self.episodes,
            stop_reason,
            train_seconds: self.train_seconds(),
            rollbacks: self.rollbacks,
            mean_return_last_window: self.window.mean_return(),
            average: None,
            final_policy: None,
            target: self.validator.as_ref().map(|v| TargetSummary { target: v.target(), reached: v.reached() }),
        }
    }

    /// Publishes the progress (Status, the progress line) and the training-seconds gauge.
    pub(crate) fn report(&self, finished: bool) {
        self.metrics.train_seconds.set(self.train_seconds());
        let mut progress = self.progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        *progress = Progress {
            updates: self.agent.update_count(),
            weight_version: self.weight_version,
            episodes: self.episodes,
            mean_return: self.window.mean_return(),
            mean_coverage: self.window.mean_coverage(),
            inserts_total: self.inserts_total,
            target_train_seconds: self.validator.as_ref().and_then(|v| v.reached()).map(|r| r.train_seconds),
            malformed_batches: self.malformed_batches,
            finished,
            final_selection: None,
        };
    }

    /// Counts a batch's episodes, then updates on its transitions unless a stop rule or a stop
    /// request came first.
    #[allow(clippy::manual_is_multiple_of)] // u64::is_multiple_of is newer than rust-version 1.85.
    fn on_batch(
        &mut self,
        mut batch: proto::v1::SampleBatch,
        shard: crate::feed::ShardName,
        stop: &StopHandle,
    ) -> anyhow::Result<()> {
        self.inserts_total = self.inserts_total.max(batch.inserts_total);
        for episode in &batch.episodes {
            self.episodes += 1;
            self.window.push(episode.episode_return, episode.coverage);
            self.log.append(episode).with_context(|| format!("writing {}", self.log.path().display()))?;
        }
        if !batch.episodes.is_empty() {
            self.metrics.episodes.increment(batch.episodes.len() as u64);
            if let Some(mean) = self.window.mean_return() {
                self.metrics.stop_window_mean_return.set(mean);
            }
            self.log.flush().with_context(|| format!("writing {}", self.log.path().display()))?;
        }
        let agent = &self.config.agent;
        if let Err(error) =
            decode_batch(&batch, agent.obs_dim, agent.action_dim, agent.minibatch_size, &mut self.minibatch)
        {
            self.malformed_batches += 1;
            self.metrics.malformed_batches.increment(1);
            // Bounded logging: the first ten, then at powers of two.
            if self.malformed_batches <= 10 || self.malformed_batches.is_power_of_two() {
                tracing::warn!(%error, malformed_batches_total = self.malformed_batches, "malformed batch dropped");
            }
            return Ok(());
        }
        if self.minibatch.is_empty() || stop.is_requested() || self.stop_reason().is_some() {
            return Ok(());
        }
        // decode_batch cleared the guide; with a guide weight of 0 there is none to fill.
        if let Some(guide) = self.config.guide.as_ref().filter(|_| self.agent.guide_weight() > 0.0) {
            // With the Q-filter the critic, not the path-behind rule, decides where turning
            // towards the path is worth cloning.
            fill_guide(guide, agent.obs_dim, agent.guide_q_filter, &mut self.minibatch);
        }
        self.metrics.observe_policy_lag(self.updates(), &batch.policy_version);
        let learner = &self.config.learner;
        if learner.learning_rate_final_scale < 1.0 {
            let progress = (self.updates() as f64 / learner.updates_max as f64).min(1.0);
            let scale = 1.0 - (1.0 - learner.learning_rate_final_scale) * progress;
            self.agent.set_learning_rate_scale(scale);
        }
        let update_start = Instant::now();
        let report = self.agent.update(&self.minibatch);
        self.metrics.update_seconds.record(update_start.elapsed().as_secs_f64());
        if let Some(sender) = self.priorities.as_ref() {
            // decode_batch checked one key per row; the agent kept one |TD error| per row.
            if !batch.key.is_empty() && self.agent.td_abs().len() == batch.key.len() {
                sender.send(shard, std::mem::take(&mut batch.key), self.agent.take_td_abs());
            }
        }
        self.metrics.updates.increment(1);
        self.metrics.critic_loss.set(report.critic_loss as f64);
        self.metrics.actor_loss.set(report.actor_loss as f64);
        if self.config.guide.is_some() {
            self.metrics.guide_loss.set(report.guide_loss as f64);
            self.metrics.guide_share.set(report.guide_share as f64);
            self.guide_share = (self.guide_share.0 + report.guide_share as f64, self.guide_share.1 + 1);
        }
        self.metrics.mean_q.set(report.mean_q as f64);
        let updates = report.update_count;
        if self.fault_nan_at_update == Some(updates) {
            self.fault_nan_at_update = None;
            tracing::warn!(updates, "fault injection ({FAULT_NAN_AT_UPDATE_ENV}): the actor's parameters are now NaN");
            self.agent.poison_actor();
        }
        // The divergence guard: a non-finite loss now, or a non-finite parameter before the
        // weights leave the process.
        if !(report.critic_loss.is_finite() && report.actor_loss.is_finite()) {
            let why = format!("non-finite loss (critic {}, actor {})", report.critic_loss, report.actor_loss);
            return self.roll_back(&why);
        }
        // Checked once, before anything of the agent leaves the update thread: a broadcast, a
        // checkpoint, a validation round's best/ and rounds/ files.
        let publish = updates % self.config.learner.broadcast_every_updates == 0;
        let checkpoint = updates % self.config.learner.checkpoint_every_updates == 0;
        let validate = self.validator.as_ref().is_some_and(|v| v.due(updates));
        if (publish || checkpoint || validate) && !self.agent.is_finite() {
            return self.roll_back("a non-finite parameter");
        }
        if publish {
            self.broadcast()?;
        }
        if checkpoint {
            self.write_checkpoint()?;
            self.rollbacks_in_a_row = 0;
        }
        if validate {
            self.validate()?;
        }
        Ok(())
    }

    /// The divergence guard's rollback: the agent goes back to the newest checkpoint (the
    /// initial weights when there is none yet), counted, logged, and published at once so that
    /// the actors act with good weights. More than `learner.rollbacks_max` in a row is an error.
    fn roll_back(&mut self, why: &str) -> anyhow::Result<()> {
        let from = self.agent.update_count();
        self.rollbacks += 1;
        self.rollbacks_in_a_row += 1;
        self.metrics.rollbacks.increment(1);
        let max = self.config.learner.rollbacks_max;
        anyhow::ensure!(
            self.rollbacks_in_a_row <= max,
            "training diverged {} times in a row (learner.rollbacks_max = {max}); the last: {why} at update {from}",
            self.rollbacks_in_a_row
        );
        let dir = self.run_dir.join("checkpoints");
        let (agent, source) = match read_newest_checkpoint(&dir) {
            Ok((path, saved)) => {
                let agent = Agent::from_checkpoint_bytes(&self.config.agent, &self.config.noise, &saved.agent)
                    .map_err(|error| run::checkpoint::CheckpointFileError::Agent { path: path.clone(), error })?;
                (agent, path.display().to_string())
            }
            Err(run::checkpoint::CheckpointFileError::NoneFound { .. }) => (
                Agent::new(&self.config.agent, &self.config.noise).context("creating the agent")?,
                "the initial weights".into(),
            ),
            Err(error) => return Err(error.into()),
        };
        anyhow::ensure!(agent.is_finite(), "rolling back: {source} holds a non-finite value too");
        self.agent = agent;
        tracing::warn!(
            why,
            from_update = from,
            to_update = self.agent.update_count(),
            checkpoint = %source,
            rollback = self.rollbacks,
            in_a_row = self.rollbacks_in_a_row,
            "divergence guard: rolled back to the newest checkpoint"
        );
        self.broadcast() // checked finite above
    }

    /// Rollbacks so far.
    pub fn rollbacks(&self) -> u64 {
        self.rollbacks
    }

    /// [`stop_rule`], then the wall-time limit (training seconds over the whole run).
    fn stop_reason(&self) -> Option<StopReason> {
        let limit = self.config.learner.wall_time_max_s;
        let at_target =
            self.config.learner.stop_at_target && self.validator.as_ref().is_some_and(|v| v.reached().is_some());
        stop_rule(&self.config.learner, self.episodes, &self.window, self.updates())
            .or_else(|| (limit > 0.0 && self.train_seconds() >= limit).then_some(StopReason::WallTime))
            .or_else(|| at_target.then_some(StopReason::Target))
    }

    /// The loop: runs until a stop rule, a stop request, or a feed failure. On a stop it writes
    /// the final checkpoint and `learner-summary.json`; on a failure it writes a checkpoint (best
    /// effort) and returns the error.
    pub fn run(mut self, mut feed: mpsc::Receiver<FeedEvent>, stop: StopHandle) -> anyhow::Result<LearnerSummary> {
        let outcome = loop {
            if let Some(reason) = self.stop_reason() {
                break Ok(reason);
            }
            if stop.is_requested() {
                break Ok(StopReason::Signal);
            }
            let wait_start = Instant::now();
            let event = feed.blocking_recv();
            self.metrics.minibatch_wait_seconds.record(wait_start.elapsed().as_secs_f64());
            match event {
                Some(FeedEvent::Batch(batch, shard)) => {
                    if let Err(error) = self.on_batch(batch, shard, &stop) {
                        break Err(error);
                    }
                }
                Some(FeedEvent::Failed(message)) => break Err(anyhow::anyhow!(message)),
                None if stop.is_requested() => break Ok(StopReason::Signal),
                None => break Err(anyhow::anyhow!("the replay feed ended unexpectedly")),
            }
            self.report(false);
        };
        let checkpoint = self.checkpoint();
        self.report(true);
        match outcome {
            Ok(reason) => {
                let path = checkpoint?;
                // A failed average still leaves the summary (with `average` null) and the final
                // checkpoint; the run then ends with the error.
                let average = self.write_average();
                // The selection runs only after a good average (a failed one ends the run), and
                // not on a stop request: deploy/local.sh gives a stopping learner 30 s, about
                // what the default's selection takes, and eval then takes average/ or best/.
                let final_policy = match &average {
                    Ok(_) => self.select_final(reason == StopReason::Signal),
                    Err(_) => Ok(None),
                };
                let summary = LearnerSummary {
                    average: average.as_ref().ok().cloned().flatten(),
                    final_policy: final_policy.as_ref().ok().cloned().flatten(),
                    ..self.summary(reason)
                };
                write_summary(&self.run_dir, &summary)?;
                average.context("writing <run-dir>/average/")?;
                final_policy.context("the final selection (<run-dir>/final/)")?;
                tracing::info!(
                    stop_reason = reason.as_str(),
                    updates = summary.updates,
                    episodes = summary.episodes,
                    checkpoint = %path.display(),
                    "learner finished"
                );
                Ok(summary)
            }
            Err(error) => {
                if let Err(checkpoint_error) = checkpoint {
                    tracing::error!(error = %format!("{checkpoint_error:#}"), "final checkpoint failed");
                }
                Err(error)
            }
        }
    }
}

/// Writes `<run-dir>/learner-summary.json` atomically.
pub fn write_summary(run_dir: &Path, summary: &LearnerSummary) -> anyhow::Result<()> {
    let mut text = serde_json::to_string_pretty(summary).context("encoding the summary")?;
    text.push('\n');
    write_atomic(&run_dir.join("learner-summary.json"), text.as_bytes())
}

/// Writes `bytes` to `<path>.tmp`, then renames it over `path`: a reader sees the old file or
/// the new one, never a part.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Writes `guide`'s action and mask for every transition of `batch` (an unguided row, one whose
/// features show no frontier, an obstacle close ahead or, unless `path_behind_too`, the path
/// behind the robot, gets `[0, 0]` and mask 0).
pub fn fill_guide(guide: &sim::explore::FeatureGuide, obs_dim: usize, path_behind_too: bool, batch: &mut Minibatch) {
    batch.guide.clear();
    batch.guide_mask.clear();
    for obs in batch.obs.chunks_exact(obs_dim) {
        let clear = if path_behind_too { guide.is_clear_ahead(obs) } else { guide.is_clear(obs) };
        let action = guide.action(obs).filter(|_| clear);
        let (action, mask) = action.map_or(([0.0, 0.0], 0.0), |a| (a, 1.0));
        batch.guide.extend_from_slice(&action);
        batch.guide_mask.push(mask);
    }
}
