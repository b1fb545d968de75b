//! The weight subscription: a tokio runtime on its own thread streams `SubscribeWeights` from the
//! learner, reconnecting with bounded exponential backoff while the learner is away, and leaves
//! the newest frame in a one-slot [`Mailbox`] (latest wins). It also turns SIGTERM / SIGINT into
//! the actor's stop flag.

use crate::config::ActorConfig;
use anyhow::Result;
use proto::v1::learner_client::LearnerClient;
use proto::v1::WeightsRequest;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// One slot holding the newest weight frame not yet taken.
#[derive(Clone)]
pub struct Mailbox {
    slot: Arc<Mutex<Option<Vec<u8>>>>,
    /// Newest version put in the mailbox (0 = none yet).
    newest: Arc<AtomicU64>,
    /// Latched once a frame said the run's random warm-up is over.
    warmup_done: Arc<AtomicBool>,
    /// The run's env steps in the newest frame (0 = none yet).
    run_env_steps: Arc<AtomicU64>,
    /// Broadcast latencies (learner publication to receipt here), microseconds; the first
    /// `LATENCIES_MAX` only.
    latencies_us: Arc<Mutex<Vec<u64>>>,
    /// `explore_actor_broadcast_latency_seconds`.
    latency_histogram: metrics::Histogram,
}

impl Default for Mailbox {
    /// An empty mailbox; registers the latency histogram (create it after the exporter).
    fn default() -> Self {
        Self {
            slot: Arc::default(),
            newest: Arc::default(),
            warmup_done: Arc::default(),
            run_env_steps: Arc::default(),
            latencies_us: Arc::default(),
            latency_histogram: metrics::histogram!(crate::metrics::BROADCAST_LATENCY_SECONDS),
        }
    }
}

impl std::fmt::Debug for Mailbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mailbox").field("newest", &self.newest_version()).finish_non_exhaustive()
    }
}

/// Broadcast latencies kept per actor (a bound).
pub const LATENCIES_MAX: usize = 100_000;

impl Mailbox {
    /// Replaces whatever is waiting with `frame` of `version`, published by the learner at
    /// `published_unix_ns`.
    pub fn put(&self, version: u64, frame: Vec<u8>, published_unix_ns: i64) {
        let now_ns =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64);
        if published_unix_ns > 0 && now_ns >= published_unix_ns {
            self.latency_histogram.record((now_ns - published_unix_ns) as f64 * 1e-9);
            let mut latencies = self.latencies_us.lock().expect("latency lock");
            if latencies.len() < LATENCIES_MAX {
                latencies.push(((now_ns - published_unix_ns) / 1000) as u64);
            }
        }
        *self.slot.lock().expect("mailbox lock") = Some(frame);
        self.newest.store(version, Ordering::Relaxed);
    }

    /// The (p50, p99) broadcast latency so far, microseconds, if any weights arrived.
    pub fn latency_percentiles_us(&self) -> Option<(u64, u64)> {
        let mut latencies = self.latencies_us.lock().expect("latency lock").clone();
        if latencies.is_empty() {
            return None;
        }
        latencies.sort_unstable();
        let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
        Some((at(0.5), at(0.99)))
    }
    /// Latches that the run's random warm-up is over (a frame's `warmup_done`).
    pub fn set_warmup_done(&self) {
        self.warmup_done.store(true, Ordering::Relaxed);
    }

    /// Whether a frame said the run's random warm-up is over.
    pub fn warmup_done(&self) -> bool {
        self.warmup_done.load(Ordering::Relaxed)
    }

    /// Records the run's env steps a frame carried.
    pub fn set_run_env_steps(&self, env_steps: u64) {
        self.run_env_steps.fetch_max(env_steps, Ordering::Relaxed);
    }

    /// The run's env steps as the newest frame said (0 before any).
    pub fn run_env_steps(&self) -> u64 {
        self.run_env_steps.load(Ordering::Relaxed)
    }

    /// Takes the waiting frame, if any.
    pub fn take(&self) -> Option<Vec<u8>> {
        self.slot.lock().expect("mailbox lock").take()
    }
    /// Newest version received.
    pub fn newest_version(&self) -> u64 {
        self.newest.load(Ordering::Relaxed)
    }
}

/// Starts the subscription thread; it ends when `stop` is set.
pub fn spawn_subscription(
    config: &ActorConfig,
    mailbox: Mailbox,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>> {
    let address = config.run.learner_address.clone();
    let transport = proto::auth::Transport::from_run(&config.run)?;
    let actor_id = config.actor_id;
    let message_bytes_max = config.run.grpc_message_bytes_max as usize;
    let backoff_initial = Duration::from_millis(config.actor.reconnect_backoff_initial_ms);
    let backoff_max = Duration::from_millis(config.actor.reconnect_backoff_max_ms);
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    Ok(std::thread::Builder::new().name("weights".into()).spawn(move || {
        runtime.block_on(async move {
            let stopper = stop.clone();
            tokio::spawn(async move {
                use tokio::signal::unix::{signal, SignalKind};
                let (Ok(mut term), Ok(mut int)) = (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
                else {
                    return;
                };
                tokio::select! { _ = term.recv() => {}, _ = int.recv() => {} }
                stopper.store(true, Ordering::Relaxed);
            });
            let mut backoff = backoff_initial;
            let mut streams_opened = 0u64;
            let mut refusals = 0u64;
            let reconnects = metrics::counter!(crate::metrics::WEIGHT_STREAM_RECONNECTS_TOTAL);
            while !stop.load(Ordering::Relaxed) {
                let result =
                    subscribe_once(&transport, &address, actor_id, message_bytes_max, &mailbox, &stop, &mut || {
                        streams_opened += 1;
                        if streams_opened > 1 {
                            reconnects.increment(1);
                        }
                    })
                    .await;
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                match result {
                    Ok(true) => backoff = backoff_initial, // got weights before the stream ended
                    Ok(false) => {}
                    Err(error) => match error.downcast_ref::<tonic::Status>() {
                        // A wrong or missing token is the run's config, not a passing outage.
                        Some(status) if status.code() == tonic::Code::Unauthenticated => {
                            refusals += 1;
                            // Bounded logging: the first ten, then at powers of two.
                            if refusals <= 10 || refusals.is_power_of_two() {
                                tracing::error!(actor_id, learner = %address, message = status.message(), refusals,
                                    "the learner refused this actor's token");
                            }
                        }
                        _ => tracing::debug!(actor_id, %error, ?backoff, "learner unavailable; retrying"),
                    },
                }
                // Bounded backoff, woken early by stop.
                let deadline = tokio::time::Instant::now() + backoff;
                while tokio::time::Instant::now() < deadline && !stop.load(Ordering::Relaxed) {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                backoff = (backoff * 2).min(backoff_max);
            }
        });
    })?)
}

/// One subscription: connect, stream until it breaks or `stop`. `Ok(true)` if weights arrived.
/// `opened` is called once the stream is open.
async fn subscribe_once(
    transport: &proto::auth::Transport,
    address: &str,
    actor_id: u32,
    message_bytes_max: usize,
    mailbox: &Mailbox,
    stop: &AtomicBool,
    opened: &mut (dyn FnMut() + Send),
) -> Result<bool> {
    let channel = transport.connect(address, None, Duration::from_secs(2)).await.map_err(anyhow::Error::msg)?;
    let mut client = LearnerClient::new(channel).max_decoding_message_size(message_bytes_max);
    let request = WeightsRequest { actor_id, have_version: mailbox.newest_version() };
    let mut stream = client.subscribe_weights(request).await?.into_inner();
    opened();
    let mut received = false;
    loop {
        let next = tokio::time::timeout(Duration::from_millis(200), stream.message()).await;
        if stop.load(Ordering::Relaxed) {
            return Ok(received);
        }
        match next {
            Err(_) => continue, // no new weights yet: re-check stop
            Ok(Ok(Some(weights))) => {
                if weights.warmup_done {
                    mailbox.set_warmup_done();
                }
                mailbox.set_run_env_steps(weights.env_steps);
                mailbox.put(weights.version, weights.frame.to_vec(), weights.published_unix_ns);
                received = true;
            }
            Ok(Ok(None)) => return Ok(received),
            Ok(Err(status)) => return Err(status.into()),
        }
    }
}
