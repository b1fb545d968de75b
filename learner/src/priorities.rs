//! Prioritised replay's way back: the update thread queues each minibatch's keys and |TD errors|
//! (bounded, dropping when full: priorities are advisory), and a tokio task sends them to
//! replay's `UpdatePriorities`, several minibatches per call. Only started with
//! `replay.priority_exponent` above 0.

use std::time::Duration;

use proto::v1::replay_client::ReplayClient;
use proto::v1::PriorityUpdate;
use tokio::sync::{mpsc, watch};

/// Minibatches waiting for the sender, at most (then the update thread drops them).
pub const QUEUE_MAX: usize = 256;
/// Minibatches merged into one call, at most.
const MERGE_MAX: usize = 32;
/// Longest one call may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);

/// The update thread's end: never blocks.
#[derive(Debug, Clone)]
pub struct PrioritySender {
    tx: mpsc::Sender<PriorityUpdate>,
    dropped: metrics::Counter,
}

impl PrioritySender {
    /// Queues one minibatch's keys and |TD errors| (equal lengths), or drops them (counted) when
    /// the queue is full or the sender task ended.
    pub fn send(&self, key: Vec<u64>, td_abs: Vec<f32>) {
        debug_assert_eq!(key.len(), td_abs.len());
        let rows = key.len() as u64;
        if self.tx.try_send(PriorityUpdate { key, td_abs }).is_err() {
            self.dropped.increment(rows);
        }
    }
}

/// Starts the sender task for replay at `address` (`IP:port`); it runs until `stop` turns true
/// or every [`PrioritySender`] is dropped. Must be called inside a tokio runtime.
pub fn spawn(
    address: &str,
    message_bytes_max: usize,
    mut stop: watch::Receiver<bool>,
) -> anyhow::Result<PrioritySender> {
    let url = format!("http://{address}");
    let endpoint = proto::grpc::endpoint(&url, CALL_TIMEOUT)
        .map_err(|e| anyhow::anyhow!("bad run.replay_address {url}: {e}"))?
        .timeout(CALL_TIMEOUT);
    let mut client = ReplayClient::new(endpoint.connect_lazy())
        .max_decoding_message_size(message_bytes_max)
        .max_encoding_message_size(message_bytes_max);
    let (tx, mut rx) = mpsc::channel::<PriorityUpdate>(QUEUE_MAX);
    let sent = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "sent");
    let failed = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "failed");
    let dropped = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "dropped");
    tokio::spawn(async move {
        let mut failures = 0u64;
        // A minibatch taken from the queue that did not fit the previous call.
        let mut carried: Option<PriorityUpdate> = None;
        loop {
            let first = match carried.take() {
                Some(update) => Some(update),
                None => tokio::select! {
                    first = rx.recv() => first,
                    _ = stop.wait_for(|stop| *stop) => return,
                },
            };
            let Some(mut update) = first else { return };
            // Bounded: at most MERGE_MAX minibatches and the keys replay takes in one call.
            for _ in 1..MERGE_MAX {
                let Ok(more) = rx.try_recv() else { break };
                if update.key.len() + more.key.len() > proto::PRIORITY_UPDATE_KEYS_MAX {
                    carried = Some(more);
                    break;
                }
                update.key.extend(more.key);
                update.td_abs.extend(more.td_abs);
            }
            let rows = update.key.len() as u64;
            match client.update_priorities(update).await {
                Ok(_) => sent.increment(rows),
                Err(status) => {
                    failed.increment(rows);
                    failures += 1;
                    // Bounded logging: the first ten, then at powers of two.
                    if failures <= 10 || failures.is_power_of_two() {
                        tracing::warn!(%status, failures, "sending priorities to replay failed");
                    }
                }
            }
        }
    });
    Ok(PrioritySender { tx, dropped })
}
