//! The replay server's Prometheus metrics (global label `role="replay"`).
//!
//! The counters and gauges mirror the store's own counters: a task copies them from
//! [`ReplayStore::summary`](crate::store::ReplayStore::summary) every [`PUBLISH_PERIOD`], so the
//! insert and sample paths pay nothing for them. The rate-limiter wait is a histogram observed
//! by every sampling attempt (0 when it did not wait).

use crate::summary::ReplaySummary;
use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge, Counter, Gauge, Unit};
use std::time::Duration;

/// How often the store's counters are copied into the metrics.
pub const PUBLISH_PERIOD: Duration = Duration::from_millis(500);

/// Transitions held.
pub const SIZE: &str = "explore_replay_size";
/// Ring capacity, transitions.
pub const CAPACITY: &str = "explore_replay_capacity";
/// Transitions accepted.
pub const INSERTS_TOTAL: &str = "explore_replay_inserts_total";
/// Transitions drawn into minibatches.
pub const SAMPLES_TOTAL: &str = "explore_replay_samples_total";
/// Minibatches drawn.
pub const BATCHES_TOTAL: &str = "explore_replay_batches_total";
/// Transitions refused by replay's record check, by `reason` (`layout`, `invalid`).
pub const TRANSITIONS_REJECTED_TOTAL: &str = "explore_replay_transitions_rejected_total";
/// Sequence numbers of an actor that replay never stored: overwritten in shared memory before
/// replay read them, refused by the record check (also counted as rejected), or lost around an
/// actor restart.
pub const TRANSITIONS_LOST_TOTAL: &str = "explore_replay_transitions_lost_total";
/// Times an actor's sequence started over (the actor process restarted).
pub const ACTOR_RESTARTS_TOTAL: &str = "explore_replay_actor_restarts_total";
/// Episode summaries received.
pub const EPISODES_TOTAL: &str = "explore_replay_episodes_total";
/// Episode summaries refused by the record check.
pub const EPISODES_REJECTED_TOTAL: &str = "explore_replay_episodes_rejected_total";
/// Episode summaries dropped because the learner had not collected them (queue full).
pub const EPISODES_DROPPED_TOTAL: &str = "explore_replay_episodes_dropped_total";
/// Prioritised replay: priorities set from the learner's TD errors, by outcome.
pub const PRIORITY_UPDATES_TOTAL: &str = "explore_replay_priority_updates_total";
/// Actor ids seen.
pub const ACTORS: &str = "explore_replay_actors";
/// Snapshots of the store written to `<run-dir>/replay/`.
pub const SNAPSHOTS_TOTAL: &str = "explore_replay_snapshots_total";
/// Snapshot writes that failed (retried at the next interval).
pub const SNAPSHOT_FAILURES_TOTAL: &str = "explore_replay_snapshot_failures_total";
/// Time the last snapshot took to write, seconds.
pub const LAST_SNAPSHOT_SECONDS: &str = "explore_replay_last_snapshot_seconds";
/// Size of the last snapshot file, bytes.
pub const LAST_SNAPSHOT_BYTES: &str = "explore_replay_last_snapshot_bytes";
/// Time one sampling attempt waited for the rate limiter, seconds, histogram.
pub const RATE_LIMIT_WAIT_SECONDS: &str = "explore_replay_rate_limit_wait_seconds";

/// The replay server's histograms and their buckets, for [`proto::metrics::install`].
pub fn buckets() -> Vec<(&'static str, &'static [f64])> {
    vec![(RATE_LIMIT_WAIT_SECONDS, proto::metrics::DURATION_BUCKETS_S)]
}

/// Installs the exporter on `address` with `role="replay"`.
pub fn install(address: std::net::SocketAddr) -> Result<(), proto::metrics::MetricsError> {
    proto::metrics::install(&proto::metrics::ExporterSpec {
        address,
        field: "replay.metrics_address".into(),
        role: proto::metrics::Role::Replay,
        labels: Vec::new(),
        buckets: buckets(),
    })
}

/// The handles the publishing task sets.
pub struct ReplayMetrics {
    size: Gauge,
    capacity: Gauge,
    actors: Gauge,
    inserts: Counter,
    samples: Counter,
    batches: Counter,
    rejected_layout: Counter,
    rejected_invalid: Counter,
    lost: Counter,
    actor_restarts: Counter,
    episodes: Counter,
    episodes_rejected: Counter,
    episodes_dropped: Counter,
    priority_applied: Counter,
    priority_stale: Counter,
    snapshots: Counter,
    snapshot_failures: Counter,
    last_snapshot_seconds: Gauge,
    last_snapshot_bytes: Gauge,
}

impl ReplayMetrics {
    /// Describes the metrics and registers their handles.
    pub fn register() -> Self {
        describe_gauge!(SIZE, "Transitions held by replay.");
        describe_gauge!(CAPACITY, "Replay ring capacity, transitions.");
        describe_gauge!(ACTORS, "Actor ids replay has seen.");
        describe_counter!(INSERTS_TOTAL, "Transitions accepted by replay.");
        describe_counter!(SAMPLES_TOTAL, "Transitions drawn into minibatches.");
        describe_counter!(BATCHES_TOTAL, "Minibatches drawn.");
        describe_counter!(TRANSITIONS_REJECTED_TOTAL, "Transitions refused by replay's record check, by reason.");
        describe_counter!(
            TRANSITIONS_LOST_TOTAL,
            "Transitions missing from an actor's sequence: overwritten in shared memory before replay read them, or refused."
        );
        describe_counter!(ACTOR_RESTARTS_TOTAL, "Times an actor's sequence started over (the actor restarted).");
        describe_counter!(EPISODES_TOTAL, "Episode summaries received.");
        describe_counter!(EPISODES_REJECTED_TOTAL, "Episode summaries refused by the record check.");
        describe_counter!(EPISODES_DROPPED_TOTAL, "Episode summaries dropped from the full queue, uncollected.");
        describe_counter!(
            PRIORITY_UPDATES_TOTAL,
            "Prioritised replay: TD errors received from the learner, applied or stale (transition overwritten)."
        );
        describe_counter!(SNAPSHOTS_TOTAL, "Snapshots of the replay store written to <run-dir>/replay/.");
        describe_counter!(
            SNAPSHOT_FAILURES_TOTAL,
            "Replay snapshot writes that failed (retried at the next interval)."
        );
        describe_gauge!(LAST_SNAPSHOT_SECONDS, Unit::Seconds, "Time the last replay snapshot took to write, seconds.");
        describe_gauge!(LAST_SNAPSHOT_BYTES, Unit::Bytes, "Size of the last replay snapshot file, bytes.");
        describe_histogram!(
            RATE_LIMIT_WAIT_SECONDS,
            Unit::Seconds,
            "Time one sampling attempt waited for the rate limiter or the minimum size, seconds (0 = no wait)."
        );
        Self {
            size: gauge!(SIZE),
            capacity: gauge!(CAPACITY),
            actors: gauge!(ACTORS),
            inserts: counter!(INSERTS_TOTAL),
            samples: counter!(SAMPLES_TOTAL),
            batches: counter!(BATCHES_TOTAL),
            rejected_layout: counter!(TRANSITIONS_REJECTED_TOTAL, "reason" => "layout"),
            rejected_invalid: counter!(TRANSITIONS_REJECTED_TOTAL, "reason" => "invalid"),
            lost: counter!(TRANSITIONS_LOST_TOTAL),
            actor_restarts: counter!(ACTOR_RESTARTS_TOTAL),
            episodes: counter!(EPISODES_TOTAL),
            episodes_rejected: counter!(EPISODES_REJECTED_TOTAL),
            episodes_dropped: counter!(EPISODES_DROPPED_TOTAL),
            priority_applied: counter!(PRIORITY_UPDATES_TOTAL, "outcome" => "applied"),
            priority_stale: counter!(PRIORITY_UPDATES_TOTAL, "outcome" => "stale"),
            snapshots: counter!(SNAPSHOTS_TOTAL),
            snapshot_failures: counter!(SNAPSHOT_FAILURES_TOTAL),
            last_snapshot_seconds: gauge!(LAST_SNAPSHOT_SECONDS),
            last_snapshot_bytes: gauge!(LAST_SNAPSHOT_BYTES),
        }
    }

    /// Copies the store's counters.
    pub fn publish(&self, s: &ReplaySummary) {
        self.size.set(s.size as f64);
        self.capacity.set(s.capacity as f64);
        self.actors.set(s.actors.len() as f64);
        self.inserts.absolute(s.inserts_total);
        self.samples.absolute(s.samples_total);
        self.batches.absolute(s.batches_total);
        self.rejected_layout.absolute(s.rejected_layout_total);
        self.rejected_invalid.absolute(s.rejected_non_finite_total);
        self.lost.absolute(s.transitions_lost_total);
        self.actor_restarts.absolute(s.actor_restarts_total);
        self.episodes.absolute(s.episodes_total);
        self.episodes_rejected.absolute(s.episodes_rejected_total);
        self.episodes_dropped.absolute(s.episodes_dropped_total);
        self.priority_applied.absolute(s.priority_updates_total);
        self.priority_stale.absolute(s.priority_updates_stale_total);
        self.snapshots.absolute(s.snapshots_total);
        self.snapshot_failures.absolute(s.snapshot_failures_total);
        self.last_snapshot_seconds.set(s.last_snapshot_s);
        self.last_snapshot_bytes.set(s.last_snapshot_bytes as f64);
    }
}
