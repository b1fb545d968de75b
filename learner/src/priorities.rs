//! Prioritised replay's way back: the update thread queues each minibatch's keys and |TD errors|
//! with the shard the minibatch came from (bounded, dropping when full: priorities are
//! advisory), and a tokio task sends them to that shard's `UpdatePriorities` (a key is an insert
//! index of its own shard), merging consecutive minibatches of one shard into one call. Only
//! started with `replay.priority_exponent` above 0.

use std::collections::HashMap;
use std::time::Duration;

use proto::auth::{AuthChannel, Transport};
use proto::v1::replay_client::ReplayClient;
use proto::v1::PriorityUpdate;
use tokio::sync::{mpsc, watch};

use crate::feed::ShardName;

/// Minibatches waiting for the sender, at most (then the update thread drops them).
pub const QUEUE_MAX: usize = 256;
/// Minibatches merged into one call, at most.
const MERGE_MAX: usize = 32;
/// Longest one call may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);

/// The update thread's end: never blocks.
#[derive(Debug, Clone)]
pub struct PrioritySender {
    tx: mpsc::Sender<(ShardName, PriorityUpdate)>,
    dropped: metrics::Counter,
}

impl PrioritySender {
    /// Queues one minibatch's keys and |TD errors| (equal lengths) for `shard`, or drops them
    /// (counted) when the queue is full or the sender task ended.
    pub fn send(&self, shard: ShardName, key: Vec<u64>, td_abs: Vec<f32>) {
        debug_assert_eq!(key.len(), td_abs.len());
        let rows = key.len() as u64;
        if self.tx.try_send((shard, PriorityUpdate { key, td_abs })).is_err() {
            self.dropped.increment(rows);
        }
    }
}

/// Starts the sender task; it runs until `stop` turns true or every [`PrioritySender`] is
/// dropped. Must be called inside a tokio runtime.
pub fn spawn(transport: Transport, message_bytes_max: usize, mut stop: watch::Receiver<bool>) -> PrioritySender {
    // One lazily connected client per shard (at most the feed's bound on shards; a shard's
    // client is made again if the map had to be cleared).
    let mut clients: HashMap<ShardName, ReplayClient<AuthChannel>> = HashMap::new();
    let mut client_for = move |shard: &ShardName| -> Result<ReplayClient<AuthChannel>, String> {
        if let Some(client) = clients.get(shard) {
            return Ok(client.clone());
        }
        if clients.len() >= proto::sections::REPLAY_SHARDS_MAX {
            clients.clear();
        }
        let channel = transport.lazy_channel(shard, None, CALL_TIMEOUT).map_err(|e| e.to_string())?;
        let client = ReplayClient::new(channel)
            .max_decoding_message_size(message_bytes_max)
            .max_encoding_message_size(message_bytes_max);
        clients.insert(shard.clone(), client.clone());
        Ok(client)
    };
    let (tx, mut rx) = mpsc::channel::<(ShardName, PriorityUpdate)>(QUEUE_MAX);
    let sent = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "sent");
    let failed = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "failed");
    let dropped = metrics::counter!(crate::metrics::PRIORITY_ROWS_TOTAL, "outcome" => "dropped");
    tokio::spawn(async move {
        let mut failures = 0u64;
        // A minibatch taken from the queue that did not fit the previous call (or is another
        // shard's).
        let mut carried: Option<(ShardName, PriorityUpdate)> = None;
        loop {
            let first = match carried.take() {
                Some(update) => Some(update),
                None => tokio::select! {
                    first = rx.recv() => first,
                    _ = stop.wait_for(|stop| *stop) => return,
                },
            };
            let Some((shard, mut update)) = first else { return };
            // Bounded: at most MERGE_MAX minibatches of one shard and the keys replay takes in
            // one call.
            for _ in 1..MERGE_MAX {
                let Ok((more_shard, more)) = rx.try_recv() else { break };
                if more_shard != shard || update.key.len() + more.key.len() > proto::PRIORITY_UPDATE_KEYS_MAX {
                    carried = Some((more_shard, more));
                    break;
                }
                update.key.extend(more.key);
                update.td_abs.extend(more.td_abs);
            }
            let rows = update.key.len() as u64;
            let outcome = match client_for(&shard) {
                Ok(mut client) => client.update_priorities(update).await.map(|_| ()).map_err(|s| s.to_string()),
                Err(error) => Err(error),
            };
            match outcome {
                Ok(_) => sent.increment(rows),
                Err(status) => {
                    failed.increment(rows);
                    failures += 1;
                    // Bounded logging: the first ten, then at powers of two.
                    if failures <= 10 || failures.is_power_of_two() {
                        tracing::warn!(%shard, %status, failures, "sending priorities to replay failed");
                    }
                }
            }
        }
    });
    PrioritySender { tx, dropped }
}
