//! The gRPC `Replay` service: the Sample stream (a producer per stream filling a bounded
//! channel), Stats, and the Insert client stream.

use crate::store::{PriorityError, ReplayStore, SampleOutcome, BATCH_SIZE_MAX};
use proto::records::{Transition, RECORD_SIZE_BYTES};
use proto::sections::ReplaySection;
use proto::v1;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::{ReceiverStream, WatchStream};
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

/// The service state: the store, the `[replay]` bounds and the shutdown signal.
#[derive(Clone)]
pub struct ReplayService {
    store: Arc<ReplayStore>,
    replay: ReplaySection,
    shutdown: watch::Receiver<bool>,
}

impl ReplayService {
    /// A service over `store`; `shutdown` turning true ends every stream.
    pub fn new(store: Arc<ReplayStore>, replay: ReplaySection, shutdown: watch::Receiver<bool>) -> Self {
        Self { store, replay, shutdown }
    }
}

type BatchStream = Pin<Box<dyn Stream<Item = Result<v1::SampleBatch, Status>> + Send>>;

fn empty_batch(episodes: Vec<v1::EpisodeSummary>, stats: &v1::ReplayStats) -> v1::SampleBatch {
    v1::SampleBatch {
        count: 0,
        obs_dim: 0,
        action_dim: proto::records::ACTION_DIM as u32,
        episodes,
        inserts_total: stats.inserts_total,
        size: stats.size,
        ..Default::default()
    }
}

/// The producer of one Sample stream, on a blocking thread: bounded waits on the rate limiter
/// (`replay.rate_limit_timeout_ms` each), bounded waits for channel room (the same timeout),
/// shutdown re-checked after every wait.
fn produce(
    store: Arc<ReplayStore>,
    batch_size: u32,
    timeout: Duration,
    tx: mpsc::Sender<Result<v1::SampleBatch, Status>>,
    runtime: tokio::runtime::Handle,
) {
    loop {
        let batch = match store.sample(batch_size, timeout) {
            SampleOutcome::Shutdown => break,
            SampleOutcome::Batch(batch) => *batch,
            SampleOutcome::TimedOut => {
                // Sampling is held (min size or rate limit): the learner still needs the
                // episode summaries, so they go in a batch of zero rows.
                let episodes = store.take_episodes();
                if episodes.is_empty() {
                    if tx.is_closed() {
                        break;
                    }
                    continue;
                }
                empty_batch(episodes, &store.stats())
            }
        };
        let mut item = Some(Ok(batch));
        while let Some(message) = item.take() {
            if store.is_shutdown() {
                return;
            }
            match runtime.block_on(tokio::time::timeout(timeout, tx.reserve())) {
                Ok(Ok(permit)) => permit.send(message),
                Ok(Err(_closed)) => return,
                Err(_elapsed) => item = Some(message),
            }
        }
    }
}

#[tonic::async_trait]
impl v1::replay_server::Replay for ReplayService {
    type SampleStream = BatchStream;

    async fn sample(&self, request: Request<v1::SampleRequest>) -> Result<Response<Self::SampleStream>, Status> {
        let request = request.into_inner();
        if request.batch_size == 0 || request.batch_size > BATCH_SIZE_MAX {
            return Err(Status::invalid_argument(format!(
                "batch_size must be in [1, {BATCH_SIZE_MAX}], got {}",
                request.batch_size
            )));
        }
        if *self.shutdown.borrow() {
            return Err(Status::unavailable("replay is shutting down"));
        }
        // Bound: at most `replay.prefetch_max` batches ahead of the reader.
        let depth = (request.prefetch.max(1)).min(self.replay.prefetch_max).max(1) as usize;
        let (tx, rx) = mpsc::channel(depth);
        let store = self.store.clone();
        let timeout = Duration::from_millis(self.replay.rate_limit_timeout_ms);
        let runtime = tokio::runtime::Handle::current();
        let batch_size = request.batch_size;
        tracing::info!(batch_size, prefetch = depth, "sample stream opened");
        tokio::task::spawn_blocking(move || {
            produce(store, batch_size, timeout, tx, runtime);
            tracing::info!("sample stream closed");
        });
        // The stream ends on shutdown even while batches are still queued (serve_with_shutdown
        // waits for open streams).
        let batches = ReceiverStream::new(rx).map(Some);
        let stop = WatchStream::new(self.shutdown.clone()).filter(|stop| *stop).map(|_| None);
        let stream = batches.merge(stop).take_while(Option::is_some).map(|item| item.expect("taken while some"));
        Ok(Response::new(Box::pin(stream)))
    }

    async fn stats(&self, _request: Request<v1::StatsRequest>) -> Result<Response<v1::ReplayStats>, Status> {
        Ok(Response::new(self.store.stats()))
    }

    async fn insert(
        &self,
        request: Request<Streaming<v1::TransitionBatch>>,
    ) -> Result<Response<v1::InsertAck>, Status> {
        let mut stream = request.into_inner();
        // Inserted in chunks of at most `replay.slice_len_max` records (as from shared memory).
        let chunk_max = self.replay.slice_len_max as usize;
        let mut records: Vec<Transition> = Vec::with_capacity(chunk_max);
        let mut ack = v1::InsertAck::default();
        let mut shutdown = self.shutdown.clone();
        loop {
            let message = tokio::select! {
                message = stream.next() => message,
                _ = shutdown.wait_for(|stop| *stop) => break,
            };
            let Some(message) = message else { break };
            let batch = message?;
            if batch.records.len() != batch.count as usize * RECORD_SIZE_BYTES {
                return Err(Status::invalid_argument(format!(
                    "records holds {} bytes, expected count {} x {RECORD_SIZE_BYTES}",
                    batch.records.len(),
                    batch.count
                )));
            }
            for chunk in batch.records.chunks(chunk_max * RECORD_SIZE_BYTES) {
                records.clear();
                records.extend(
                    chunk.chunks_exact(RECORD_SIZE_BYTES).map(|b| Transition::from_bytes(b).expect("exact chunk")),
                );
                let count = self.store.insert(&records);
                ack.accepted += count.accepted;
                ack.rejected += count.rejected_layout + count.rejected_other;
            }
        }
        Ok(Response::new(ack))
    }

    async fn update_priorities(
        &self,
        request: Request<v1::PriorityUpdate>,
    ) -> Result<Response<v1::PriorityAck>, Status> {
        let update = request.into_inner();
        let store = self.store.clone();
        // The tree update is O(keys x log capacity) under the store's lock: off the async workers.
        let count = tokio::task::spawn_blocking(move || store.update_priorities(&update.key, &update.td_abs))
            .await
            .map_err(|e| Status::internal(format!("priority update failed: {e}")))?;
        match count {
            Ok(count) => Ok(Response::new(v1::PriorityAck { applied: count.applied, stale: count.stale })),
            Err(error @ PriorityError::Uniform) => Err(Status::failed_precondition(error.to_string())),
            Err(error) => Err(Status::invalid_argument(error.to_string())),
        }
    }
}
