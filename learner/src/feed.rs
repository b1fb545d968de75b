//! The replay feed: minibatches from every replay shard into one bounded channel for the update
//! thread.
//!
//! - The shards are the addresses `run.replay_addresses` resolve to (an `IP:port`, or a DNS
//!   name standing for several, as a Kubernetes headless Service gives), re-resolved every
//!   [`RESOLVE_PERIOD`]: a new address starts a shard, one that is no longer resolved is
//!   dropped. A name that fails to resolve keeps its previous addresses.
//! - Each shard has its own task holding its `Sample` stream, reconnecting with bounded backoff,
//!   and its own bounded queue (the sample request's prefetch). A shard that is down does not
//!   stop the others; one that comes back rejoins.
//! - The merger takes each next batch from the shard furthest behind its share of the rows
//!   taken, among the shards with a batch ready, the share being its size over the sum of the
//!   shards' sizes (rows taken decay over [`SHARE_WINDOW_BATCHES`] batches, so a shard that joins
//!   late is not owed the past). The update thread never waits on one shard while another has a
//!   batch: a shard held back by its rate limiter (its actors insert less) gives what it can.
//! - Each batch reaches the update thread with its shard (priority updates go back there) and
//!   with `inserts_total` set to the sum over the shards.
//! - After `learner.replay_timeout_s` without a batch from any shard the feed gives up and tells
//!   the update thread why.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::auth::Transport;
use proto::v1::replay_client::ReplayClient;
use proto::v1::{SampleBatch, SampleRequest};
use tokio::sync::{mpsc, watch, Notify};
use tokio::time::Instant;

/// First reconnect delay after a shard is unreachable or its stream breaks.
const BACKOFF_INITIAL: Duration = Duration::from_millis(50);
/// Largest reconnect delay (the delays double up to it): a restarted shard is sampled again
/// within a second of serving.
const BACKOFF_MAX: Duration = Duration::from_secs(1);
/// Longest single connection attempt.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// Period of re-resolving `run.replay_addresses`.
pub const RESOLVE_PERIOD: Duration = Duration::from_secs(5);
/// Rows taken per shard decay by a factor 1 - 1/this per batch.
pub const SHARE_WINDOW_BATCHES: f64 = 256.0;
/// Longest the merger sleeps before re-checking the shards (a shard's batch wakes it first).
const MERGE_POLL: Duration = Duration::from_millis(100);

/// A replay shard's name: the `IP:port` it was resolved to.
pub type ShardName = Arc<str>;

/// What the feed hands the update thread.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // Batches are nearly every event: no box per batch.
pub enum FeedEvent {
    /// A batch and the shard it came from.
    Batch(SampleBatch, ShardName),
    /// The feed gave up: no shard was reachable or none sent a batch for the timeout.
    Failed(String),
}

/// Where and how the feed samples.
#[derive(Debug, Clone)]
pub struct FeedConfig {
    /// `run.replay_addresses`: `host:port` entries, each resolved to one or more shards.
    pub replay_addresses: Vec<String>,
    /// Transitions per batch.
    pub batch_size: u32,
    /// Batches each shard produces ahead of the reader (and the bound of its queue here).
    pub prefetch: u32,
    /// Largest gRPC message, bytes.
    pub message_bytes_max: usize,
    /// Longest time without a batch from any shard before the feed gives up.
    pub timeout: Duration,
    /// Token and TLS of the connections.
    pub transport: Transport,
}

/// One shard's per-label metric handles.
struct ShardMetrics {
    up: metrics::Gauge,
    size: metrics::Gauge,
    rows: metrics::Counter,
    episodes: metrics::Counter,
    reconnects: metrics::Counter,
}

impl ShardMetrics {
    fn new(name: &ShardName) -> Self {
        let shard = name.to_string();
        Self {
            up: metrics::gauge!(crate::metrics::SHARD_UP, "shard" => shard.clone()),
            size: metrics::gauge!(crate::metrics::SHARD_SIZE, "shard" => shard.clone()),
            rows: metrics::counter!(crate::metrics::SHARD_ROWS_SAMPLED_TOTAL, "shard" => shard.clone()),
            episodes: metrics::counter!(crate::metrics::SHARD_EPISODES_TOTAL, "shard" => shard.clone()),
            reconnects: metrics::counter!(crate::metrics::REPLAY_RECONNECTS_TOTAL, "shard" => shard),
        }
    }
}

/// The merger's view of one shard.
struct Shard {
    name: ShardName,
    rx: mpsc::Receiver<SampleBatch>,
    stop: watch::Sender<bool>,
    last_error: Arc<Mutex<String>>,
    /// Rows stored there (newest batch), at least 1 for the share.
    size: u64,
    /// Its insert count (newest batch).
    inserts_total: u64,
    metrics: Arc<ShardMetrics>,
}

impl Drop for Shard {
    fn drop(&mut self) {
        self.stop.send_replace(true);
        self.metrics.up.set(0.0);
    }
}

/// The share-keeping part of the merger, apart from the channels: which shard goes next.
#[derive(Debug, Default, Clone)]
pub struct Shares {
    /// Per shard: (size, rows taken, decaying).
    entries: Vec<(u64, f64)>,
}

impl Shares {
    /// Shard indices, the furthest behind its share first (ties: lower index first).
    pub fn order(&self) -> Vec<usize> {
        let size_sum: f64 = self.entries.iter().map(|&(size, _)| size.max(1) as f64).sum();
        let taken_sum: f64 = self.entries.iter().map(|&(_, taken)| taken).sum();
        let deficit = |i: usize| {
            let (size, taken) = self.entries[i];
            size.max(1) as f64 / size_sum * taken_sum - taken
        };
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_by(|&a, &b| deficit(b).total_cmp(&deficit(a)).then(a.cmp(&b)));
        order
    }

    /// Records `rows` taken from shard `i`, after decaying every count.
    pub fn take(&mut self, i: usize, rows: u64) {
        let keep = 1.0 - 1.0 / SHARE_WINDOW_BATCHES;
        for entry in &mut self.entries {
            entry.1 *= keep;
        }
        self.entries[i].1 += rows as f64;
    }
}

/// Resolves every entry; an entry that fails keeps `previous`'s addresses for it. Returns the
/// shards (address, and the DNS name it came from for TLS) and the entries that failed, with why.
async fn resolve(
    entries: &[String],
    previous: &BTreeMap<String, Vec<SocketAddr>>,
) -> (BTreeMap<String, Vec<SocketAddr>>, Vec<String>) {
    let mut resolved = BTreeMap::new();
    let mut failures = Vec::new();
    for entry in entries {
        let addresses = match entry.parse::<SocketAddr>() {
            Ok(address) => Ok(vec![address]),
            Err(_) => match tokio::time::timeout(CONNECT_TIMEOUT, tokio::net::lookup_host(entry.as_str())).await {
                Ok(Ok(found)) => {
                    let mut found: Vec<SocketAddr> = found.collect();
                    found.sort();
                    found.dedup();
                    if found.is_empty() {
                        Err("no address".to_string())
                    } else {
                        Ok(found)
                    }
                }
                Ok(Err(e)) => Err(e.to_string()),
                Err(_) => Err("lookup timed out".to_string()),
            },
        };
        match addresses {
            Ok(found) => {
                resolved.insert(entry.clone(), found);
            }
            Err(why) => {
                failures.push(format!("{entry}: {why}"));
                if let Some(kept) = previous.get(entry) {
                    resolved.insert(entry.clone(), kept.clone());
                }
            }
        }
    }
    (resolved, failures)
}

/// What the resolver task hands the merger: the entries' addresses and the failures of that pass.
type Resolution = Arc<(BTreeMap<String, Vec<SocketAddr>>, Vec<String>)>;

/// Resolves `entries` every [`RESOLVE_PERIOD`] (the first at once) in a task of its own, so a
/// slow DNS server (each lookup bounded by the connect timeout) never holds the merger's batches;
/// the newest resolution waits in the watch.
async fn resolve_every_period(entries: Vec<String>, out: watch::Sender<Option<Resolution>>) {
    let mut previous = BTreeMap::new();
    loop {
        let (found, failures) = resolve(&entries, &previous).await;
        previous = found.clone();
        if out.send(Some(Arc::new((found, failures)))).is_err() {
            return; // the merger is gone
        }
        tokio::time::sleep(RESOLVE_PERIOD).await;
    }
}

/// Aborts its task when dropped (the merger returns on many paths).
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

/// The host of a `host:port` entry when it is a DNS name (the name TLS checks), else None.
fn dns_name(entry: &str) -> Option<String> {
    if entry.parse::<SocketAddr>().is_ok() {
        return None;
    }
    entry.rsplit_once(':').map(|(host, _)| host.to_string())
}

/// Runs the feed until `stop` turns true, the receiver of `tx` is dropped, or the timeout
/// passes (then a [`FeedEvent::Failed`] is sent). Dropping `tx` on return tells the update thread
/// the feed ended.
pub async fn run_feed(config: FeedConfig, tx: mpsc::Sender<FeedEvent>, mut stop: watch::Receiver<bool>) {
    let config = Arc::new(config);
    let ready = Arc::new(Notify::new());
    let shards_gauge = metrics::gauge!(crate::metrics::SHARDS);
    let mut shards: Vec<Shard> = Vec::new();
    let mut shares = Shares::default();
    let (resolution_tx, mut resolution) = watch::channel::<Option<Resolution>>(None);
    let _resolver = AbortOnDrop(tokio::spawn(resolve_every_period(config.replay_addresses.clone(), resolution_tx)));
    let mut resolve_failures = 0u64;
    let mut applied: Option<Resolution> = None;
    let mut last_batch = Instant::now();
    let mut metrics_by_name: BTreeMap<ShardName, Arc<ShardMetrics>> = BTreeMap::new();
    loop {
        if *stop.borrow() {
            return;
        }
        // The shard set, whenever the resolver has a new resolution.
        // (Compared by pointer: `changed()` in the wait below marks a value seen before this reads it.)
        let current = resolution.borrow().clone();
        let newest = current.filter(|c| !applied.as_ref().is_some_and(|a| Arc::ptr_eq(a, c)));
        if let Some(newest) = newest {
            applied = Some(newest.clone());
            let (resolved, failures) = &*newest;
            for failure in failures {
                resolve_failures += 1;
                if resolve_failures <= 10 || resolve_failures.is_power_of_two() {
                    tracing::warn!(entry = %failure, "run.replay_addresses: cannot resolve (kept its previous addresses)");
                }
            }
            let mut wanted: BTreeMap<SocketAddr, Option<String>> = BTreeMap::new();
            for (entry, addresses) in resolved {
                for address in addresses {
                    wanted.entry(*address).or_insert_with(|| dns_name(entry));
                }
            }
            if wanted.len() > proto::sections::REPLAY_SHARDS_MAX {
                tracing::warn!(
                    resolved = wanted.len(),
                    max = proto::sections::REPLAY_SHARDS_MAX,
                    "run.replay_addresses resolve to more shards than the bound: the first ones are sampled"
                );
                wanted = wanted.into_iter().take(proto::sections::REPLAY_SHARDS_MAX).collect();
            }
            let before = shards.len();
            let mut kept = Vec::with_capacity(shards.len());
            let mut kept_shares = Shares::default();
            for (i, shard) in shards.drain(..).enumerate() {
                let address: SocketAddr = shard.name.parse().expect("a shard is named by its address");
                if wanted.remove(&address).is_some() {
                    kept_shares.entries.push(shares.entries[i]);
                    kept.push(shard);
                } else {
                    tracing::warn!(shard = %shard.name, "replay shard no longer resolved: dropped");
                }
            }
            shards = kept;
            shares = kept_shares;
            for (address, server_name) in wanted {
                let name: ShardName = address.to_string().into();
                let shard_metrics =
                    metrics_by_name.entry(name.clone()).or_insert_with(|| Arc::new(ShardMetrics::new(&name))).clone();
                // Bound: the shard's queue holds `prefetch` batches, as many as it makes ahead.
                let (shard_tx, shard_rx) = mpsc::channel(config.prefetch.max(1) as usize);
                let (stop_tx, stop_rx) = watch::channel(false);
                let last_error = Arc::new(Mutex::new(String::from("no attempt yet")));
                tokio::spawn(run_shard(
                    config.clone(),
                    address,
                    server_name,
                    shard_tx,
                    ready.clone(),
                    stop_rx,
                    stop.clone(),
                    last_error.clone(),
                    shard_metrics.clone(),
                ));
                tracing::info!(shard = %name, "replay shard added");
                shards.push(Shard {
                    name,
                    rx: shard_rx,
                    stop: stop_tx,
                    last_error,
                    size: 0,
                    inserts_total: 0,
                    metrics: shard_metrics,
                });
                shares.entries.push((0, 0.0));
            }
            if shards.len() != before {
                tracing::info!(shards = shards.len(), "replay shards");
            }
            shards_gauge.set(shards.len() as f64);
        }

        // The next batch: of the shards with one ready, the one furthest behind its share.
        let taken = shares.order().into_iter().find_map(|i| shards[i].rx.try_recv().ok().map(|b| (i, b)));
        let Some((i, mut batch)) = taken else {
            if last_batch.elapsed() >= config.timeout {
                let _ = tx.send(FeedEvent::Failed(give_up(&config, &shards))).await;
                return;
            }
            let resolver_gone = tokio::select! {
                _ = ready.notified() => false,
                changed = resolution.changed() => changed.is_err(),
                _ = tokio::time::sleep(MERGE_POLL) => false,
                _ = stop.wait_for(|stop| *stop) => return,
            };
            if resolver_gone {
                // The resolver ended (it only does when it panicked): keep the shards, no busy loop.
                tokio::time::sleep(MERGE_POLL).await;
            }
            continue;
        };
        let shard = &mut shards[i];
        shard.size = batch.size;
        shard.inserts_total = batch.inserts_total;
        shard.metrics.size.set(batch.size as f64);
        shard.metrics.rows.increment(batch.count as u64);
        shard.metrics.episodes.increment(batch.episodes.len() as u64);
        shares.entries[i].0 = batch.size;
        shares.take(i, batch.count as u64);
        let name = shard.name.clone();
        batch.inserts_total = shards.iter().map(|s| s.inserts_total).sum();
        if tx.send(FeedEvent::Batch(batch, name)).await.is_err() {
            return; // The update thread is done.
        }
        // Time spent waiting for the update thread is not replay's silence.
        last_batch = Instant::now();
    }
}

fn give_up(config: &FeedConfig, shards: &[Shard]) -> String {
    let detail: Vec<String> = shards
        .iter()
        .map(|s| format!("{}: {}", s.name, s.last_error.lock().map(|e| e.clone()).unwrap_or_default()))
        .collect();
    format!(
        "replay shards {:?}: no minibatch from any of them for {:.1} s (learner.replay_timeout_s); last errors: {}",
        config.replay_addresses,
        config.timeout.as_secs_f64(),
        if detail.is_empty() { "none resolved".to_string() } else { detail.join("; ") }
    )
}

/// One shard's stream: connect, forward its batches into `tx`, reconnect with bounded backoff,
/// until the shard is dropped (`shard_stop`), the feed stops, or the merger is gone.
#[allow(clippy::too_many_arguments)]
async fn run_shard(
    config: Arc<FeedConfig>,
    address: SocketAddr,
    server_name: Option<String>,
    tx: mpsc::Sender<SampleBatch>,
    ready: Arc<Notify>,
    mut shard_stop: watch::Receiver<bool>,
    mut stop: watch::Receiver<bool>,
    last_error: Arc<Mutex<String>>,
    metrics: Arc<ShardMetrics>,
) {
    let host_port = address.to_string();
    let mut backoff = BACKOFF_INITIAL;
    let mut streams_opened = 0u64;
    let set_error = |e: String| {
        if let Ok(mut last) = last_error.lock() {
            *last = e;
        }
    };
    loop {
        let attempt = open_stream(&host_port, server_name.as_deref(), &config);
        let opened = tokio::select! {
            opened = attempt => opened,
            _ = shard_stop.wait_for(|stop| *stop) => return,
            _ = stop.wait_for(|stop| *stop) => return,
        };
        match opened {
            Ok(mut stream) => {
                tracing::info!(shard = %host_port, "sampling from replay shard");
                metrics.up.set(1.0);
                streams_opened += 1;
                if streams_opened > 1 {
                    metrics.reconnects.increment(1);
                }
                backoff = BACKOFF_INITIAL;
                let why = loop {
                    let message = tokio::select! {
                        message = stream.message() => message,
                        _ = shard_stop.wait_for(|stop| *stop) => return,
                        _ = stop.wait_for(|stop| *stop) => return,
                    };
                    match message {
                        Ok(Some(batch)) => {
                            let sent = tokio::select! {
                                sent = tx.send(batch) => sent,
                                _ = shard_stop.wait_for(|stop| *stop) => return,
                                _ = stop.wait_for(|stop| *stop) => return,
                            };
                            if sent.is_err() {
                                return; // The merger is gone.
                            }
                            ready.notify_one();
                        }
                        Ok(None) => break "the sample stream ended".to_string(),
                        Err(status) => break format!("the sample stream broke: {status}"),
                    }
                };
                metrics.up.set(0.0);
                tracing::warn!(shard = %host_port, error = %why, "reconnecting to replay shard");
                set_error(why);
            }
            Err(error) => {
                tracing::debug!(shard = %host_port, %error, "replay shard not reachable");
                set_error(error);
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = shard_stop.wait_for(|stop| *stop) => return,
            _ = stop.wait_for(|stop| *stop) => return,
        }
        backoff = (backoff * 2).min(BACKOFF_MAX);
    }
}

async fn open_stream(
    host_port: &str,
    server_name: Option<&str>,
    config: &FeedConfig,
) -> Result<tonic::Streaming<SampleBatch>, String> {
    let channel = config.transport.connect(host_port, server_name, CONNECT_TIMEOUT).await?;
    let mut client = ReplayClient::new(channel)
        .max_decoding_message_size(config.message_bytes_max)
        .max_encoding_message_size(config.message_bytes_max);
    let request = SampleRequest { batch_size: config.batch_size, prefetch: config.prefetch };
    let response = tokio::time::timeout(CONNECT_TIMEOUT, client.sample(request))
        .await
        .map_err(|_| format!("Sample call timed out after {:.1} s", CONNECT_TIMEOUT.as_secs_f64()))?
        .map_err(|status| format!("Sample call failed: {status}"))?;
    Ok(response.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_follow_the_sizes() {
        // Sizes 3:1: of 4000 batches of 1 row, about 3000 come from the first shard.
        let mut shares = Shares { entries: vec![(300, 0.0), (100, 0.0)] };
        let mut counts = [0u32; 2];
        for _ in 0..4000 {
            let i = shares.order()[0];
            counts[i] += 1;
            shares.take(i, 1);
        }
        assert!((2950..=3050).contains(&counts[0]), "{counts:?}");
    }

    #[test]
    fn a_late_shard_is_not_owed_the_past() {
        let mut shares = Shares { entries: vec![(100, 0.0)] };
        for _ in 0..10_000 {
            shares.take(0, 1);
        }
        shares.entries.push((100, 0.0));
        let mut counts = [0u32; 2];
        for _ in 0..1000 {
            let i = shares.order()[0];
            counts[i] += 1;
            shares.take(i, 1);
        }
        // Equal sizes: after catching up over about one window it alternates.
        assert!(counts[1] < 700 && counts[0] > 300, "{counts:?}");
    }

    #[test]
    fn dns_names_are_kept_for_tls_and_ips_are_not() {
        assert_eq!(dns_name("explore-replay.explore.svc:50061").as_deref(), Some("explore-replay.explore.svc"));
        assert_eq!(dns_name("10.0.0.1:50061"), None);
        assert_eq!(dns_name("[::1]:50061"), None);
    }
}
