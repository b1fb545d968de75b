//! The replay feed: a tokio task that holds the replay server's `Sample` stream and hands its
//! batches to the update thread through a bounded channel, reconnecting with bounded backoff.
//! After `learner.replay_timeout_s` without a connection or a batch it gives up and tells the
//! update thread why.

use std::time::Duration;

use proto::v1::replay_client::ReplayClient;
use proto::v1::{SampleBatch, SampleRequest};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

/// First reconnect delay after replay is unreachable or its stream breaks.
const BACKOFF_INITIAL: Duration = Duration::from_millis(50);
/// Largest reconnect delay (the delays double up to it; the total wait is bounded by
/// `learner.replay_timeout_s`): a restarted replay is sampled again within a second of serving.
const BACKOFF_MAX: Duration = Duration::from_secs(1);
/// Longest single connection attempt (also bounded by the time left before the timeout).
const CONNECT_TIMEOUT_MAX: Duration = Duration::from_secs(5);

/// What the feed hands the update thread.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // Batches are nearly every event: no box per batch.
pub enum FeedEvent {
    /// A batch from replay.
    Batch(SampleBatch),
    /// The feed gave up: replay was unreachable or silent for the timeout.
    Failed(String),
}

/// Where and how the feed samples.
#[derive(Debug, Clone)]
pub struct FeedConfig {
    /// Replay's `IP:port`.
    pub replay_address: String,
    /// Transitions per batch.
    pub batch_size: u32,
    /// Batches replay produces ahead of the reader.
    pub prefetch: u32,
    /// Largest gRPC message, bytes.
    pub message_bytes_max: usize,
    /// Longest time without a connection or a batch before the feed gives up.
    pub timeout: Duration,
}

/// Runs the feed until `stop` turns true, the receiver of `tx` is dropped, or the timeout
/// passes (then a [`FeedEvent::Failed`] is sent). Dropping `tx` on return tells the update thread
/// the feed ended.
pub async fn run_feed(config: FeedConfig, tx: mpsc::Sender<FeedEvent>, mut stop: watch::Receiver<bool>) {
    let url = format!("http://{}", config.replay_address);
    let mut last_progress = Instant::now();
    let mut backoff = BACKOFF_INITIAL;
    let mut last_error = String::from("no attempt yet");
    let reconnects = metrics::counter!(crate::metrics::REPLAY_RECONNECTS_TOTAL);
    let mut streams_opened = 0u64;
    let give_up = |last_error: &str| {
        FeedEvent::Failed(format!(
            "replay at {}: no connection or minibatch for {:.1} s (learner.replay_timeout_s); last error: {last_error}",
            config.replay_address,
            config.timeout.as_secs_f64()
        ))
    };
    loop {
        let deadline = last_progress + config.timeout;
        let now = Instant::now();
        if now >= deadline {
            let _ = tx.send(give_up(&last_error)).await;
            return;
        }
        let attempt = open_stream(&url, &config, (deadline - now).min(CONNECT_TIMEOUT_MAX));
        let opened = tokio::select! {
            opened = attempt => opened,
            _ = stop.wait_for(|stop| *stop) => return,
        };
        match opened {
            Ok(mut stream) => {
                tracing::info!(replay = %config.replay_address, "sampling from replay");
                streams_opened += 1;
                if streams_opened > 1 {
                    reconnects.increment(1);
                }
                last_progress = Instant::now();
                backoff = BACKOFF_INITIAL;
                loop {
                    let deadline = last_progress + config.timeout;
                    let message = tokio::select! {
                        message = tokio::time::timeout_at(deadline, stream.message()) => message,
                        _ = stop.wait_for(|stop| *stop) => return,
                    };
                    match message {
                        Ok(Ok(Some(batch))) => {
                            if tx.send(FeedEvent::Batch(batch)).await.is_err() {
                                return; // The update thread is done.
                            }
                            // Time spent waiting for the update thread is not replay's silence.
                            last_progress = Instant::now();
                        }
                        Ok(Ok(None)) => {
                            last_error = "the sample stream ended".into();
                            break;
                        }
                        Ok(Err(status)) => {
                            last_error = format!("the sample stream broke: {status}");
                            break;
                        }
                        Err(_elapsed) => {
                            last_error = "the sample stream sent nothing".into();
                            let _ = tx.send(give_up(&last_error)).await;
                            return;
                        }
                    }
                }
                tracing::warn!(replay = %config.replay_address, error = %last_error, "reconnecting to replay");
            }
            Err(error) => {
                tracing::debug!(replay = %config.replay_address, %error, "replay not reachable");
                last_error = error;
            }
        }
        let pause = backoff.min((last_progress + config.timeout).saturating_duration_since(Instant::now()));
        tokio::select! {
            _ = tokio::time::sleep(pause) => {}
            _ = stop.wait_for(|stop| *stop) => return,
        }
        backoff = (backoff * 2).min(BACKOFF_MAX);
    }
}

async fn open_stream(
    url: &str,
    config: &FeedConfig,
    connect_timeout: Duration,
) -> Result<tonic::Streaming<SampleBatch>, String> {
    let endpoint = proto::grpc::endpoint(url, connect_timeout).map_err(|e| format!("bad address {url}: {e}"))?;
    let channel = tokio::time::timeout(connect_timeout, endpoint.connect())
        .await
        .map_err(|_| format!("connect timed out after {:.1} s", connect_timeout.as_secs_f64()))?
        .map_err(|e| format!("cannot connect: {e}"))?;
    let mut client = ReplayClient::new(channel)
        .max_decoding_message_size(config.message_bytes_max)
        .max_encoding_message_size(config.message_bytes_max);
    let request = SampleRequest { batch_size: config.batch_size, prefetch: config.prefetch };
    let response = tokio::time::timeout(connect_timeout, client.sample(request))
        .await
        .map_err(|_| format!("Sample call timed out after {:.1} s", connect_timeout.as_secs_f64()))?
        .map_err(|status| format!("Sample call failed: {status}"))?;
    Ok(response.into_inner())
}
