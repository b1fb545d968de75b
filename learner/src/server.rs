//! The learner's gRPC service: the latest-wins weight stream and the status query.
//!
//! The newest weights live in a `watch` channel written by the update thread. Each
//! `SubscribeWeights` call gets a small task that forwards the watch's value into a one-slot
//! channel: while a slow reader has not taken the message in flight, newer versions overwrite
//! each other in the watch, so the reader skips versions instead of queueing them. Every such
//! stream ends when the shutdown watch turns true (tonic's graceful shutdown waits for open
//! streams), when the update thread drops the weights sender, or when the reader goes away.

use std::sync::{Arc, Mutex};

use proto::v1::learner_server::{Learner, LearnerServer};
use proto::v1::{LearnerStatus, StatusRequest, Weights, WeightsRequest};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

/// What the update thread reports, read by `Status` and the progress log.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Progress {
    /// Updates done.
    pub updates: u64,
    /// The newest published policy version (0 = none yet).
    pub weight_version: u64,
    /// Episodes counted.
    pub episodes: u64,
    /// Mean return of the stop window (`None` before the first episode).
    pub mean_return: Option<f64>,
    /// Mean coverage of the stop window, fraction of the map (`None` before the first episode).
    pub mean_coverage: Option<f64>,
    /// Replay's insert count in the newest batch (env steps of all actors).
    pub inserts_total: u64,
    /// Training seconds at the first validation round that met the target (`None`: not yet).
    pub target_train_seconds: Option<f64>,
    /// Batches refused as malformed.
    pub malformed_batches: u64,
    /// Whether the learner has stopped.
    pub finished: bool,
    /// While the final selection scores its candidates: how far it is (`None` otherwise).
    pub final_selection: Option<FinalSelectionProgress>,
}

/// How far the final selection (`learner.final_select_episodes`) is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FinalSelectionProgress {
    /// The candidate being scored, 1-based.
    pub candidate: u32,
    /// Candidates in all.
    pub candidates: u32,
    /// Episodes done, of every candidate so far.
    pub episodes_done: u64,
    /// Episodes in all: candidates x `learner.final_select_episodes`.
    pub episodes_total: u64,
}

/// The shared progress record.
pub type SharedProgress = Arc<Mutex<Progress>>;

/// Reads the shared progress (a poisoned lock still holds the last numbers written).
pub fn read_progress(progress: &SharedProgress) -> Progress {
    *progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The `Learner` gRPC service.
#[derive(Debug, Clone)]
pub struct LearnerService {
    weights: watch::Receiver<Option<Weights>>,
    shutdown: watch::Receiver<bool>,
    progress: SharedProgress,
}

impl LearnerService {
    /// A service over the weights watch, the shutdown watch (true = end every stream) and the
    /// shared progress.
    pub fn new(
        weights: watch::Receiver<Option<Weights>>,
        shutdown: watch::Receiver<bool>,
        progress: SharedProgress,
    ) -> Self {
        Self { weights, shutdown, progress }
    }

    /// The tonic service with both message limits set to `message_bytes_max`.
    pub fn into_server(self, message_bytes_max: usize) -> LearnerServer<Self> {
        LearnerServer::new(self)
            .max_decoding_message_size(message_bytes_max)
            .max_encoding_message_size(message_bytes_max)
    }
}

/// Forwards the newest weights newer than `have_version` into `tx` until shutdown, the end of
/// the weights channel, or the reader's departure.
async fn forward_weights(
    mut weights: watch::Receiver<Option<Weights>>,
    mut shutdown: watch::Receiver<bool>,
    tx: mpsc::Sender<Result<Weights, Status>>,
    have_version: u64,
) {
    let mut sent_version = have_version;
    loop {
        let newest = weights.borrow_and_update().clone();
        if let Some(newest) = newest.filter(|w| w.version > sent_version) {
            sent_version = newest.version;
            tokio::select! {
                sent = tx.send(Ok(newest)) => if sent.is_err() { return },
                _ = shutdown.wait_for(|stop| *stop) => return,
            }
        }
        tokio::select! {
            changed = weights.changed() => if changed.is_err() { return },
            _ = shutdown.wait_for(|stop| *stop) => return,
            _ = tx.closed() => return,
        }
    }
}

#[tonic::async_trait]
impl Learner for LearnerService {
    type SubscribeWeightsStream = ReceiverStream<Result<Weights, Status>>;

    async fn subscribe_weights(
        &self,
        request: Request<WeightsRequest>,
    ) -> Result<Response<Self::SubscribeWeightsStream>, Status> {
        let request = request.into_inner();
        tracing::debug!(actor_id = request.actor_id, have_version = request.have_version, "weight subscriber");
        // Bound: one message waiting per subscriber; newer versions replace each other in the
        // watch meanwhile (latest wins).
        let (tx, rx) = mpsc::channel(1);
        tokio::spawn(forward_weights(self.weights.clone(), self.shutdown.clone(), tx, request.have_version));
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn status(&self, _request: Request<StatusRequest>) -> Result<Response<LearnerStatus>, Status> {
        let progress = read_progress(&self.progress);
        Ok(Response::new(LearnerStatus {
            updates: progress.updates,
            weight_version: progress.weight_version,
            episodes: progress.episodes,
            // The stop window's mean (50 episodes by the paper's setting); 0 before any episode.
            mean_return_last_50: progress.mean_return.unwrap_or(0.0),
            finished: progress.finished,
        }))
    }
}
