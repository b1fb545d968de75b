//! The learner process: samples minibatches from the replay server over gRPC, runs DDPG
//! updates on a dedicated thread, broadcasts versioned actor weights over gRPC (latest wins),
//! writes checkpoints and the episode log, and stops by the paper's rules.
//!
//! - [`feed`]: the replay `Sample` stream, reconnecting with bounded backoff.
//! - [`priorities`]: prioritised replay's |TD errors| back to replay (bounded queue, merged calls).
//! - [`batch`]: `SampleBatch` bytes into a ddpg `Minibatch`, every length checked.
//! - [`trainer`]: the update loop, the stop rules, `learner-summary.json`.
//! - [`server`]: the `Learner` gRPC service (weights stream, status).
//! - [`episodes`]: `episodes.csv` and the stop window.
//! - [`metrics`]: the Prometheus metrics of the update thread and the feed.
//!
//! The run file ([`run::RunConfig`]), the checkpoint files ([`run::checkpoint`], read back by
//! `--resume`) and the validation's policy controller are the `run` crate's.
//!
//! Entry point: [`start`] (then [`RunningLearner::wait`]) or [`run`]. Files left in the run
//! directory: `learner-config.toml`, `episodes.csv`, `checkpoints/ckpt-<updates>.bin`,
//! `learner-summary.json`.

pub mod batch;
pub mod episodes;
pub mod feed;
pub mod metrics;
pub mod priorities;
pub mod server;
pub mod stop;
pub mod trainer;
pub mod validate;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use ddpg::Agent;
use run::RunConfig;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::task::JoinHandle;

pub use stop::StopHandle;
pub use trainer::{FinalSummary, LearnerSummary, StopReason, FINAL_SELECTION_HEADER};

use crate::episodes::{EpisodeLog, StopWindow};
use crate::feed::{run_feed, FeedConfig};
use crate::server::{read_progress, LearnerService, Progress, SharedProgress};
use crate::trainer::Trainer;
use run::checkpoint::{read_newest_checkpoint, CheckpointFileError};

/// Longest wait for the gRPC server to close after the weight streams were ended.
const SERVER_SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(10);

/// A started learner: the gRPC server is listening and the update thread is running.
#[derive(Debug)]
pub struct RunningLearner {
    local_addr: SocketAddr,
    done: oneshot::Receiver<anyhow::Result<LearnerSummary>>,
    thread: std::thread::JoinHandle<()>,
    shutdown: watch::Sender<bool>,
    server: JoinHandle<Result<(), tonic::transport::Error>>,
    feed: JoinHandle<()>,
    progress_log: JoinHandle<()>,
}

/// Where a run starts: the agent, the episodes counted, the stop window, and for a resume the
/// training seconds already used.
type InitialState = (Agent, u64, StopWindow, Option<f64>);

/// Loads the agent and the counters: from the newest checkpoint when resuming, fresh otherwise.
fn initial_state(config: &RunConfig, run_dir: &Path, resume: bool) -> anyhow::Result<InitialState> {
    let window_len = config.learner.stop_window_episodes as usize;
    if !resume {
        let agent = Agent::new(&config.agent, &config.noise).context("creating the agent")?;
        return Ok((agent, 0, StopWindow::new(window_len), None));
    }
    let (path, saved) = read_newest_checkpoint(&run_dir.join("checkpoints"))?;
    let agent = Agent::from_checkpoint_bytes(&config.agent, &config.noise, &saved.agent)
        .map_err(|error| CheckpointFileError::Agent { path: path.clone(), error })?;
    anyhow::ensure!(
        agent.update_count() == saved.updates,
        "checkpoint {}: learner counters say {} updates, the agent state {}",
        path.display(),
        saved.updates,
        agent.update_count()
    );
    anyhow::ensure!(agent.is_finite(), "checkpoint {}: the agent holds a non-finite value", path.display());
    tracing::info!(
        checkpoint = %path.display(),
        updates = saved.updates,
        episodes = saved.episodes,
        train_seconds = format!("{:.1}", saved.train_seconds),
        "resuming"
    );
    Ok((agent, saved.episodes, StopWindow::restored(window_len, &saved.window), Some(saved.train_seconds)))
}

/// Starts the learner: creates the run directory's files, loads the agent (from the newest
/// checkpoint when `resume`), listens on `learner.listen_address`, else `run.learner_address` (port 0 picks a free port, see
/// [`RunningLearner::local_addr`]; off loopback only with a token), starts the replay feed, the update thread and the progress
/// log. Must be called inside a tokio runtime.
pub async fn start(
    config: RunConfig,
    run_dir: &Path,
    resume: bool,
    stop: StopHandle,
) -> anyhow::Result<RunningLearner> {
    std::fs::create_dir_all(run_dir.join("checkpoints"))
        .with_context(|| format!("creating the run directory {}", run_dir.display()))?;
    let config_copy = run_dir.join("learner-config.toml");
    std::fs::write(&config_copy, &config.resolved_toml)
        .with_context(|| format!("writing {}", config_copy.display()))?;
    let (agent, episodes, window, train_seconds) = initial_state(&config, run_dir, resume)?;
    ::metrics::gauge!(crate::metrics::RESUMED).set(if resume { 1.0 } else { 0.0 });
    let log_path = run_dir.join("episodes.csv");
    let log = if resume {
        // Rows past the checkpoint's count are episodes the resumed counters do not have.
        EpisodeLog::open_at(&log_path, episodes)
    } else {
        EpisodeLog::open(&log_path)
    }
    .with_context(|| format!("opening {}", log_path.display()))?;

    let transport =
        proto::auth::Transport::from_run(&config.run).map_err(|e| anyhow::anyhow!("{}: {e}", config.file))?;
    let address: SocketAddr =
        config.learner.listen_socket(&config.run).map_err(|e| anyhow::anyhow!("{}: {e}", config.file))?;
    // Refused before binding: nothing listens off loopback without a token, even briefly.
    transport.check_listen("learner.listen_address", address).map_err(|e| anyhow::anyhow!("{}: {e}", config.file))?;
    let listener =
        tokio::net::TcpListener::bind(address).await.with_context(|| format!("cannot listen on {address}"))?;
    let local_addr = listener.local_addr().context("the learner's listening address")?;

    let progress: SharedProgress = Arc::new(Mutex::new(Progress::default()));
    let (weights_tx, weights_rx) = watch::channel(None);
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let message_bytes_max = config.run.grpc_message_bytes_max as usize;
    let service = LearnerService::new(weights_rx, shutdown_rx.clone(), progress.clone());
    let mut server_shutdown = shutdown_rx.clone();
    // The validator's start-up runs the target explorer's episodes (a second or so): off the
    // async workers.
    let validator = {
        let (sim, base_dir, section, dir) =
            (config.sim.clone(), config.base_dir(), config.learner.clone(), run_dir.to_path_buf());
        tokio::task::spawn_blocking(move || validate::Validator::new(sim, &base_dir, &section, &dir))
            .await
            .context("the validator's start-up")??
    };
    let priorities = if config.replay.priority_exponent > 0.0 {
        Some(priorities::spawn(transport.clone(), message_bytes_max, stop.subscribe()))
    } else {
        None
    };
    let mut trainer = Trainer::new(config.clone(), agent, episodes, window, log, run_dir, weights_tx, progress.clone())
        .with_validator(validator)
        .with_priorities(priorities);
    if let Some(seconds) = train_seconds {
        trainer = trainer.resumed_after(seconds)?;
    }
    if resume {
        // Actors get the resumed weights at once.
        trainer.publish()?;
    }
    // Status answers with the run's state from the first call.
    trainer.report(false);

    // Served once the trainer is ready (the validator's start-up included): a client's first
    // Status and weights are the run's.
    let mut server_builder = transport.server().map_err(|e| anyhow::anyhow!("{}: {e}", config.file))?;
    let grpc = tonic::service::interceptor::InterceptedService::new(
        service.into_server(message_bytes_max),
        transport.server_auth(),
    );
    let server = tokio::spawn(server_builder.add_service(grpc).serve_with_incoming_shutdown(
        proto::grpc::incoming(listener),
        async move {
            let _ = server_shutdown.wait_for(|stop| *stop).await;
        },
    ));
    tracing::info!(address = %local_addr, token = transport.has_token(), tls = transport.client_tls(), "learner serving weights");

    // Bound: replay.prefetch_max batches wait for the update thread (replay produces as many
    // ahead of the reader).
    let prefetch = config.replay.prefetch_max;
    let (feed_tx, feed_rx) = mpsc::channel(prefetch as usize);
    let feed = tokio::spawn(run_feed(
        FeedConfig {
            replay_addresses: config.run.replay_addresses.clone(),
            batch_size: config.agent.minibatch_size as u32,
            prefetch,
            message_bytes_max,
            timeout: Duration::from_secs_f64(config.learner.replay_timeout_s),
            transport,
        },
        feed_tx,
        stop.subscribe(),
    ));

    let progress_log = tokio::spawn(log_progress(
        progress,
        Duration::from_secs_f64(config.learner.progress_period_s),
        config.learner.episode_budget,
        shutdown_rx,
    ));

    let (done_tx, done) = oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("learner-update".into())
        .spawn(move || {
            let _ = done_tx.send(trainer.run(feed_rx, stop));
        })
        .context("starting the update thread")?;

    Ok(RunningLearner { local_addr, done, thread, shutdown: shutdown_tx, server, feed, progress_log })
}

impl RunningLearner {
    /// Where the gRPC server listens.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Waits for the update thread to stop, then ends the weight streams, shuts the gRPC server
    /// down and returns the summary (or the error that stopped the learner).
    pub async fn wait(self) -> anyhow::Result<LearnerSummary> {
        let outcome = match self.done.await {
            Ok(outcome) => outcome,
            Err(_) => Err(anyhow::anyhow!("the update thread panicked")),
        };
        let _ = self.thread.join();
        self.feed.abort();
        // End every weight stream first: a graceful shutdown waits for open streams.
        self.shutdown.send_replace(true);
        let _ = self.progress_log.await;
        match tokio::time::timeout(SERVER_SHUTDOWN_TIMEOUT, self.server).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(error))) => tracing::warn!(%error, "gRPC server error at shutdown"),
            Ok(Err(error)) => tracing::warn!(%error, "gRPC server task failed"),
            Err(_) => tracing::warn!("gRPC server did not close within the shutdown timeout"),
        }
        outcome
    }
}

/// Runs the learner to its end: [`start`] then [`RunningLearner::wait`].
pub async fn run(config: RunConfig, run_dir: &Path, resume: bool, stop: StopHandle) -> anyhow::Result<LearnerSummary> {
    start(config, run_dir, resume, stop).await?.wait().await
}

/// The progress line, every `period` until shutdown.
async fn log_progress(
    progress: SharedProgress,
    period: Duration,
    episode_budget: u64,
    mut shutdown: watch::Receiver<bool>,
) {
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    ticker.tick().await;
    let mut previous = read_progress(&progress);
    let mut previous_at = tokio::time::Instant::now();
    loop {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = shutdown.wait_for(|stop| *stop) => return,
        }
        let now = tokio::time::Instant::now();
        let current = read_progress(&progress);
        let elapsed_s = now.duration_since(previous_at).as_secs_f64().max(1e-9);
        tracing::info!("{}", progress_line(&previous, &current, elapsed_s, episode_budget));
        previous = current;
        previous_at = now;
    }
}

/// `episodes 123/500 | mean return 12.3 | mean coverage 45.6 % | env steps/s 1234 | updates/s
/// 456 | weight v789`, from two progress readings `elapsed_s` apart; while the final selection
/// runs, `final selection: candidate 3/14, 600/2800 episodes | episodes 123/500 | weight v789`.
pub fn progress_line(previous: &Progress, current: &Progress, elapsed_s: f64, episode_budget: u64) -> String {
    if let Some(f) = current.final_selection {
        return format!(
            "final selection: candidate {}/{}, {}/{} episodes | episodes {}/{} | weight v{}",
            f.candidate,
            f.candidates,
            f.episodes_done,
            f.episodes_total,
            current.episodes,
            episode_budget,
            current.weight_version
        );
    }
    let or_dash =
        |value: Option<f64>, scale: f64| value.map_or_else(|| "-".to_string(), |v| format!("{:.1}", v * scale));
    let steps_per_s = current.inserts_total.saturating_sub(previous.inserts_total) as f64 / elapsed_s;
    let updates_per_s = current.updates.saturating_sub(previous.updates) as f64 / elapsed_s;
    let target = current.target_train_seconds.map_or_else(String::new, |s| format!(" | target at {s:.0} s"));
    format!(
        "episodes {}/{} | mean return {} | mean coverage {} % | env steps/s {:.0} | updates/s {:.0} | weight v{}{target}",
        current.episodes,
        episode_budget,
        or_dash(current.mean_return, 1.0),
        or_dash(current.mean_coverage, 100.0),
        steps_per_s,
        updates_per_s,
        current.weight_version
    )
}

/// Whether the run in `run_dir` is finished: its `learner-summary.json` names a stop rule (not a
/// stop signal) at the update count of its newest checkpoint. Returns that stop reason, or None
/// (no summary, a signal's stop, or a checkpoint written after the summary).
pub fn finished_run(run_dir: &Path) -> anyhow::Result<Option<String>> {
    let path = run_dir.join("learner-summary.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(anyhow::anyhow!("reading {}: {e}", path.display())),
    };
    let summary: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    let reason = summary["stop_reason"].as_str().unwrap_or_default().to_string();
    let updates = summary["updates"].as_u64();
    let newest = run::checkpoint::list_checkpoints(&checkpoints_dir(run_dir))?.last().map(|(updates, _)| *updates);
    let finished =
        !reason.is_empty() && reason != StopReason::Signal.as_str() && updates.is_some() && updates == newest;
    Ok(finished.then_some(reason))
}

/// The run directory's checkpoint folder.
pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::server::FinalSelectionProgress;

    #[test]
    fn the_progress_line_says_when_the_final_selection_runs() {
        let before =
            Progress { updates: 10, inserts_total: 100, episodes: 4, weight_version: 9, ..Progress::default() };
        let now = Progress { updates: 30, inserts_total: 300, mean_return: Some(1.5), ..before };
        assert_eq!(
            progress_line(&before, &now, 2.0, 500),
            "episodes 4/500 | mean return 1.5 | mean coverage - % | env steps/s 100 | updates/s 10 | weight v9"
        );
        let at_target = Progress { target_train_seconds: Some(312.4), ..now };
        assert!(progress_line(&before, &at_target, 2.0, 500).ends_with(" | weight v9 | target at 312 s"));
        let selection =
            FinalSelectionProgress { candidate: 3, candidates: 14, episodes_done: 600, episodes_total: 2800 };
        let selecting = Progress { final_selection: Some(selection), finished: true, ..now };
        assert_eq!(
            progress_line(&now, &selecting, 2.0, 500),
            "final selection: candidate 3/14, 600/2800 episodes | episodes 4/500 | weight v9"
        );
    }
}
