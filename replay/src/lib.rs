//! The replay server: transitions arrive over iceoryx2 shared memory (or the gRPC Insert stream),
//! are validated and stored in a preallocated ring, and are served as rate-limited minibatches
//! (uniform, or prioritised by the learner's TD errors) over the gRPC `Replay` service.
//!
//! - [`store`]: the [`Ring`](store::Ring), the [`RateLimiter`](store::RateLimiter) and the shared
//!   [`ReplayStore`](store::ReplayStore).
//! - [`priority`]: prioritised replay's sum tree and importance weights
//!   (`replay.priority_exponent` above 0).
//! - `receive`: the iceoryx2 receive thread.
//! - [`service`]: the tonic service.
//! - [`summary`]: [`ReplaySummary`](summary::ReplaySummary), the counters of
//!   `replay-summary.json`, the logs and the metrics.
//! - [`snapshot`]: periodic, atomic, checksummed snapshots of the store in `<run-dir>/replay/`
//!   (`replay.snapshot_every_s`, `replay.snapshots_kept`), restored at start before anything is
//!   received (`--fresh` sets them aside and starts empty).
//! - [`metrics`]: the Prometheus metrics (copied from the store's counters).
//! - `error`: [`ReplayError`].
//! - [`serve`] / [`run`]: wires them together until the shutdown future completes.

mod error;
pub use error::ReplayError;
pub mod metrics;
pub mod priority;
mod receive;
pub use receive::spawn as spawn_receiver;
pub mod service;
pub mod snapshot;
pub mod store;
pub mod summary;

use proto::runfile::{RunFile, RunFileError};
use proto::sections::{ReplaySection, RunSection};
use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use store::ReplayStore;
use summary::ReplaySummary;

/// Period of the one-line stats log.
const STATS_LOG_PERIOD: Duration = Duration::from_secs(5);
/// Longest the gRPC server may take to close its connections after shutdown.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);
/// Name of the summary file written in the run directory at shutdown.
pub const SUMMARY_FILE: &str = "replay-summary.json";

/// What the replay server needs: the `[run]` and `[replay]` sections and where to write.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// `[run]`.
    pub run: RunSection,
    /// `[replay]`.
    pub replay: ReplaySection,
    /// Where `replay-summary.json` and the snapshots (`replay/`) go (None: neither written nor
    /// restored).
    pub run_dir: Option<PathBuf>,
    /// The run's observation size (`[laser]` + `[observation]`): every stored record has it.
    pub obs_dim: u32,
    /// Start empty: move existing snapshots aside instead of restoring the newest (`--fresh`).
    pub fresh: bool,
    /// The gRPC server's token and TLS (from `[run]` and the environment).
    pub transport: proto::auth::Transport,
}

impl ReplayConfig {
    /// Reads and validates `[run]` and `[replay]` from a run file, and the observation size
    /// from its simulator sections (`fresh` is false).
    pub fn from_run_file(file: &RunFile, run_dir: Option<PathBuf>) -> Result<Self, RunFileError> {
        let run: RunSection = file.section("run")?;
        run.validate().map_err(|e| file.invalid(e))?;
        let replay: ReplaySection = file.section("replay")?;
        replay.validate().map_err(|e| file.invalid(e))?;
        let obs_dim = observation_dim(file)?;
        let transport = proto::auth::Transport::from_run(&run).map_err(|e| RunFileError {
            file: file.file.clone(),
            field: e.field,
            message: e.message,
        })?;
        Ok(Self { run, replay, run_dir, obs_dim, fresh: false, transport })
    }

    /// Loads `path` with `--set` overrides.
    pub fn load(path: &Path, overrides: &[String], run_dir: Option<PathBuf>) -> Result<Self, RunFileError> {
        Self::from_run_file(&RunFile::load(path, overrides)?, run_dir)
    }
}

/// The observation size of the run file's simulator sections (as `run::config::load_sim` reads
/// them), checked to fit a record.
pub fn observation_dim(file: &RunFile) -> Result<u32, RunFileError> {
    let sim = sim::config::SimConfig::from_toml_str(&file.to_toml(), &file.file, proto::sections::ALL_SECTIONS)
        .map_err(|e| RunFileError { file: e.file, field: e.field, message: e.message })?;
    let dim = sim.observation_dim();
    if dim == 0 || dim > proto::records::OBS_CAPACITY {
        return Err(RunFileError {
            file: file.file.clone(),
            field: "laser.beams".into(),
            message: format!(
                "the observation size {dim} (beams + observation features) must be in 1..={}",
                proto::records::OBS_CAPACITY
            ),
        });
    }
    Ok(dim as u32)
}

/// Runs the replay server on `replay.listen_address` (else the one entry of
/// `run.replay_addresses`) until `shutdown` completes.
pub async fn run(
    config: ReplayConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<ReplaySummary, ReplayError> {
    let address: SocketAddr = config.replay.listen_socket(&config.run).map_err(|e| ReplayError::Grpc(e.to_string()))?;
    // Refused before binding: nothing listens off loopback without a token, even briefly.
    config.transport.check_listen("replay.listen_address", address).map_err(|e| ReplayError::Grpc(e.to_string()))?;
    let listener =
        tokio::net::TcpListener::bind(address).await.map_err(|e| ReplayError::Grpc(format!("bind {address}: {e}")))?;
    serve(config, listener, shutdown).await
}

/// Runs the replay server on an already bound listener until `shutdown` completes: starts the
/// receive thread, serves gRPC, then stops both, writes the summary and returns it.
pub async fn serve(
    config: ReplayConfig,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<ReplaySummary, ReplayError> {
    let ReplayConfig { run, replay, run_dir, obs_dim, fresh, transport } = config;
    let local = listener.local_addr().map_err(|e| ReplayError::Grpc(e.to_string()))?;
    transport.check_listen("replay.listen_address", local).map_err(|e| ReplayError::Grpc(e.to_string()))?;
    let server_builder = transport.server().map_err(|e| ReplayError::Grpc(e.to_string()))?;
    // Per-actor table bound: four ids per actor slot (restarted actors take new ids).
    let store = Arc::new(ReplayStore::new(&replay, obs_dim, run.seed, run.actors_max as usize * 4));
    let snapshot_dir = run_dir.as_ref().map(|dir| dir.join(snapshot::DIR));
    if let Some(dir) = snapshot_dir.clone() {
        let restore_store = store.clone();
        tokio::task::spawn_blocking(move || restore(&restore_store, &dir, fresh))
            .await
            .map_err(|e| ReplayError::Io(format!("snapshot restore task: {e}")))??;
    }
    // The ring is made resident now, not page by page as it fills: replay's memory is flat from
    // the start (what a soak reads), and the machine's memory for replay.capacity is taken at once.
    let resident_store = store.clone();
    tokio::task::spawn_blocking(move || resident_store.make_resident())
        .await
        .map_err(|e| ReplayError::Io(format!("making the ring resident: {e}")))?;
    let receiver = receive::spawn(store.clone(), &run, &replay)?;
    let snapshot_every = Duration::from_secs(replay.snapshot_every_s);
    let kept = replay.snapshots_kept as usize;
    let snapshots = match snapshot_dir.clone() {
        Some(dir) if replay.snapshot_every_s > 0 => Some(
            snapshot::spawn(store.clone(), dir, snapshot_every, kept)
                .map_err(|e| ReplayError::Io(format!("start the snapshot thread: {e}")))?,
        ),
        _ => None,
    };
    tracing::info!(
        address = %local,
        transitions = %proto::services::transitions_name(&run.service_prefix),
        episodes = %proto::services::episodes_name(&run.service_prefix),
        wake = %proto::services::wake_name(&run.service_prefix),
        capacity = replay.capacity,
        token = transport.has_token(),
        "replay started"
    );

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let message_max = run.grpc_message_bytes_max as usize;
    let grpc = proto::v1::replay_server::ReplayServer::new(service::ReplayService::new(
        store.clone(),
        replay.clone(),
        stop_rx.clone(),
    ))
    .max_decoding_message_size(message_max)
    .max_encoding_message_size(message_max);
    let grpc = tonic::service::interceptor::InterceptedService::new(grpc, transport.server_auth());
    let mut server_stop = stop_rx.clone();
    let mut server_builder = server_builder;
    let server = tokio::spawn(server_builder.add_service(grpc).serve_with_incoming_shutdown(
        proto::grpc::incoming(listener),
        async move {
            let _ = server_stop.wait_for(|stop| *stop).await;
        },
    ));

    let stats_store = store.clone();
    let mut stats_stop = stop_rx.clone();
    let stats_log = tokio::spawn(async move {
        let mut interval = tokio::time::interval(STATS_LOG_PERIOD);
        interval.tick().await;
        loop {
            tokio::select! {
                _ = interval.tick() => log_summary(&stats_store.summary(), "replay stats"),
                _ = stats_stop.wait_for(|stop| *stop) => break,
            }
        }
    });

    let metrics_store = store.clone();
    let mut metrics_stop = stop_rx.clone();
    let metrics_task = tokio::spawn(async move {
        let metrics = metrics::ReplayMetrics::register();
        let mut interval = tokio::time::interval(metrics::PUBLISH_PERIOD);
        loop {
            tokio::select! {
                _ = interval.tick() => metrics.publish(&metrics_store.summary()),
                _ = metrics_stop.wait_for(|stop| *stop) => break,
            }
        }
    });

    let mut server = server;
    let served = tokio::select! {
        _ = shutdown => None,
        result = &mut server => Some(result),
    };
    tracing::info!("replay stopping");
    // Order: stop the producers and receive thread, end the streams, stop the server.
    store.shutdown();
    let _ = stop_tx.send(true);
    let served = match served {
        Some(result) => result,
        None => match tokio::time::timeout(SHUTDOWN_GRACE, &mut server).await {
            Ok(result) => result,
            Err(_) => {
                tracing::warn!("gRPC server did not stop within {SHUTDOWN_GRACE:?}; aborting it");
                server.abort();
                Ok(Ok(()))
            }
        },
    };
    let _ = stats_log.await;
    let _ = metrics_task.await;
    let joined = tokio::task::spawn_blocking(move || receiver.join()).await;
    if !matches!(joined, Ok(Ok(()))) {
        tracing::error!("receive thread panicked");
    }
    if let Some(thread) = snapshots {
        let joined = tokio::task::spawn_blocking(move || thread.join()).await;
        if !matches!(joined, Ok(Ok(()))) {
            tracing::error!("snapshot thread panicked");
        }
    }
    if let (Some(dir), true) = (snapshot_dir, replay.snapshot_every_s > 0) {
        // The final snapshot: nothing is inserted any more, so SIGTERM loses nothing.
        let final_store = store.clone();
        let wrote = tokio::task::spawn_blocking(move || snapshot::write_logged(&final_store, &dir, kept, &|| false));
        if wrote.await.is_err() {
            tracing::error!("final snapshot task panicked");
        }
    }
    let summary = store.summary();
    log_summary(&summary, "replay final stats");
    if let Some(dir) = run_dir {
        write_summary(&dir, &summary)?;
    }
    match served {
        Ok(Ok(())) => Ok(summary),
        Ok(Err(e)) => Err(ReplayError::Grpc(e.to_string())),
        Err(e) => Err(ReplayError::Grpc(format!("server task: {e}"))),
    }
}

/// `--fresh` sets the snapshots in `dir` aside; otherwise the newest is restored. Logs what
/// happened; a snapshot that cannot be restored is an error naming it.
fn restore(store: &ReplayStore, dir: &Path, fresh: bool) -> Result<(), ReplayError> {
    let hint = |e: snapshot::SnapshotError| {
        ReplayError::Snapshot(format!(
            "{e}. Replay does not start over it: to start with an empty replay instead, run replay with --fresh \
             (moves the snapshots in {} aside)",
            dir.display()
        ))
    };
    if fresh {
        match snapshot::set_aside(dir).map_err(hint)? {
            Some((aside, n)) => tracing::warn!(
                moved = n,
                to = %aside.display(),
                "--fresh: replay starts empty; the snapshots were moved aside (delete the folder when not needed)"
            ),
            None => tracing::info!(dir = %dir.display(), "--fresh: no snapshot to set aside; replay starts empty"),
        }
        return Ok(());
    }
    match snapshot::restore_newest(store, dir).map_err(hint)? {
        Some(r) => tracing::info!(
            path = %r.path.display(),
            rows = r.rows,
            snapshot_rows = r.snapshot_rows,
            inserts_total = r.inserts_total,
            seconds = format!("{:.3}", r.seconds),
            "replay restored from snapshot"
        ),
        None => tracing::info!(dir = %dir.display(), "no replay snapshot: replay starts empty"),
    }
    Ok(())
}

fn log_summary(s: &ReplaySummary, message: &str) {
    tracing::info!(
        size = s.size,
        inserts_total = s.inserts_total,
        samples_total = s.samples_total,
        rejected_layout_total = s.rejected_layout_total,
        rejected_non_finite_total = s.rejected_non_finite_total,
        episodes_total = s.episodes_total,
        episodes_dropped_total = s.episodes_dropped_total,
        sequence_gaps_total = s.sequence_gaps_total,
        rate_limit_wait_s_total = format!("{:.3}", s.rate_limit_wait_s_total),
        actors = s.actors.len(),
        "{message}"
    );
}

/// Writes `replay-summary.json` in `dir` (created if missing).
pub fn write_summary(dir: &Path, summary: &ReplaySummary) -> Result<(), ReplayError> {
    std::fs::create_dir_all(dir).map_err(|e| ReplayError::Io(format!("create {}: {e}", dir.display())))?;
    let path = dir.join(SUMMARY_FILE);
    let text = serde_json::to_string_pretty(summary).map_err(|e| ReplayError::Io(e.to_string()))?;
    std::fs::write(&path, text + "\n").map_err(|e| ReplayError::Io(format!("write {}: {e}", path.display())))?;
    tracing::info!(path = %path.display(), "summary written");
    Ok(())
}
