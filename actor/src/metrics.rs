//! The actor's Prometheus metrics. Every series carries the global labels `role="actor"` and
//! `actor="<id>"` (bounded by `run.actors_max`).
//!
//! Cost in the stepping loop: the handles are registered once ([`ActorMetrics::register`]);
//! per tick (K env steps) three counter additions ([`ActorMetrics::on_tick`]); per episode end
//! two histogram observations and a counter; per weight swap a gauge. `actor/benches/actor_metrics.rs`
//! measures it.

use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge, histogram, Counter, Gauge};
use metrics::{Histogram, Unit};
use proto::records;

/// Env steps taken (all K envs of the actor).
pub const ENV_STEPS_TOTAL: &str = "explore_actor_env_steps_total";
/// Episodes finished, by `reason` (`explored`, `bumped`, `step_limit`).
pub const EPISODES_TOTAL: &str = "explore_actor_episodes_total";
/// Episode return G, histogram.
pub const EPISODE_RETURN: &str = "explore_actor_episode_return";
/// Coverage at the episode's end, 0..1, histogram.
pub const EPISODE_COVERAGE_RATIO: &str = "explore_actor_episode_coverage_ratio";
/// Transitions sent to replay over shared memory.
pub const TRANSITIONS_PUBLISHED_TOTAL: &str = "explore_actor_transitions_published_total";
/// Transitions that failed the actor's own record check (never sent).
pub const TRANSITIONS_REJECTED_TOTAL: &str = "explore_actor_transitions_rejected_total";
/// Transitions sent while no replay subscriber was connected (lost).
pub const TRANSITIONS_DROPPED_TOTAL: &str = "explore_actor_transitions_dropped_total";
/// The policy version acting now (0 = the actor's initial policy).
pub const WEIGHT_VERSION: &str = "explore_actor_weight_version";
/// Weight frames received from the learner.
pub const WEIGHTS_RECEIVED_TOTAL: &str = "explore_actor_weights_received_total";
/// Weight frames refused (another shape or hash, corrupt).
pub const WEIGHTS_REJECTED_TOTAL: &str = "explore_actor_weights_rejected_total";
/// Learner publication to receipt at this actor, seconds, histogram.
pub const BROADCAST_LATENCY_SECONDS: &str = "explore_actor_broadcast_latency_seconds";
/// Weight streams opened after the first: each one is the learner coming back (a restart) or
/// a broken stream re-established.
pub const WEIGHT_STREAM_RECONNECTS_TOTAL: &str = "explore_actor_weight_stream_reconnects_total";

/// Each hold of the actor's envs at its replay server's insert gate (the learner had not yet
/// sampled the rows inserted `replay.samples_per_insert` times), seconds, histogram (its `_sum`
/// is the time held).
pub const GATE_WAIT_SECONDS: &str = "explore_actor_gate_wait_seconds";

/// Bounds of the episode-return histogram (the paper's stop rule is a mean return of 100).
pub const RETURN_BUCKETS: &[f64] =
    &[-50.0, -20.0, -10.0, -5.0, 0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0, 200.0, 300.0, 500.0];

/// The actor's histograms and their buckets, for [`proto::metrics::install`].
pub fn buckets() -> Vec<(&'static str, &'static [f64])> {
    vec![
        (EPISODE_RETURN, RETURN_BUCKETS),
        (EPISODE_COVERAGE_RATIO, proto::metrics::RATIO_BUCKETS),
        (BROADCAST_LATENCY_SECONDS, proto::metrics::DURATION_BUCKETS_S),
        (GATE_WAIT_SECONDS, proto::metrics::DURATION_BUCKETS_S),
    ]
}

/// Installs the exporter for actor `actor_id` on `address` (labels `role="actor"`,
/// `actor="<id>"`).
pub fn install(address: std::net::SocketAddr, actor_id: u32) -> Result<(), proto::metrics::MetricsError> {
    proto::metrics::install(&proto::metrics::ExporterSpec {
        address,
        field: "actor.metrics_address (+ actor id)".into(),
        role: proto::metrics::Role::Actor,
        labels: vec![("actor".into(), actor_id.to_string())],
        buckets: buckets(),
    })
}

/// The stepping loop's handles, registered once. No-ops when no exporter is installed.
#[derive(Clone)]
pub struct ActorMetrics {
    env_steps: Counter,
    transitions_published: Counter,
    transitions_rejected: Counter,
    transitions_dropped: Counter,
    /// Indexed by `END_* - 1`.
    episodes: [Counter; 3],
    episode_return: Histogram,
    episode_coverage: Histogram,
    weight_version: Gauge,
    weights_received: Counter,
    weights_rejected: Counter,
    gate_wait: Histogram,
}

impl std::fmt::Debug for ActorMetrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ActorMetrics")
    }
}

impl ActorMetrics {
    /// Describes the metrics and registers their handles (after the exporter, if any, is
    /// installed).
    pub fn register() -> Self {
        describe_counter!(ENV_STEPS_TOTAL, "Env steps taken by the actor (all of its envs).");
        describe_counter!(EPISODES_TOTAL, "Episodes finished, by end reason.");
        describe_histogram!(EPISODE_RETURN, "Episode return G (sum of rewards).");
        describe_histogram!(EPISODE_COVERAGE_RATIO, "Coverage at the episode's end, fraction 0..1.");
        describe_counter!(TRANSITIONS_PUBLISHED_TOTAL, "Transitions sent to replay over shared memory.");
        describe_counter!(TRANSITIONS_REJECTED_TOTAL, "Transitions that failed the actor's record check (not sent).");
        describe_counter!(TRANSITIONS_DROPPED_TOTAL, "Transitions sent while no replay subscriber was connected.");
        describe_gauge!(WEIGHT_VERSION, "Policy version acting now (0 = the actor's initial policy).");
        describe_counter!(WEIGHTS_RECEIVED_TOTAL, "Weight frames received from the learner.");
        describe_counter!(WEIGHTS_REJECTED_TOTAL, "Weight frames refused (another shape or hash, corrupt).");
        describe_histogram!(
            BROADCAST_LATENCY_SECONDS,
            Unit::Seconds,
            "Weight broadcast latency, learner publication to receipt at the actor, seconds."
        );
        describe_counter!(
            WEIGHT_STREAM_RECONNECTS_TOTAL,
            "Weight streams opened after the first (the learner restarted or a stream broke)."
        );
        describe_histogram!(
            GATE_WAIT_SECONDS,
            Unit::Seconds,
            "Each hold of the actor's envs at the replay server's insert gate (the replay ratio), seconds."
        );
        let reason = |code| counter!(EPISODES_TOTAL, "reason" => records::end_reason_name(code));
        let metrics = Self {
            env_steps: counter!(ENV_STEPS_TOTAL),
            transitions_published: counter!(TRANSITIONS_PUBLISHED_TOTAL),
            transitions_rejected: counter!(TRANSITIONS_REJECTED_TOTAL),
            transitions_dropped: counter!(TRANSITIONS_DROPPED_TOTAL),
            episodes: [reason(records::END_EXPLORED), reason(records::END_BUMPED), reason(records::END_STEP_LIMIT)],
            episode_return: histogram!(EPISODE_RETURN),
            episode_coverage: histogram!(EPISODE_COVERAGE_RATIO),
            weight_version: gauge!(WEIGHT_VERSION),
            weights_received: counter!(WEIGHTS_RECEIVED_TOTAL),
            weights_rejected: counter!(WEIGHTS_REJECTED_TOTAL),
            gate_wait: histogram!(GATE_WAIT_SECONDS),
        };
        // Series that exist from the start read 0 rather than missing.
        metrics.weight_version.set(0.0);
        metrics
    }

    /// One tick: `env_steps` steps taken, `published` transitions sent (`dropped` of them to no
    /// subscriber), `rejected` refused by the record check.
    #[inline]
    pub fn on_tick(&self, env_steps: u64, published: u64, rejected: u64, dropped: u64) {
        self.env_steps.increment(env_steps);
        self.transitions_published.increment(published);
        if rejected > 0 {
            self.transitions_rejected.increment(rejected);
        }
        if dropped > 0 {
            self.transitions_dropped.increment(dropped);
        }
    }

    /// A hold at the insert gate ended after `seconds`.
    pub fn on_gate_wait(&self, seconds: f64) {
        self.gate_wait.record(seconds);
    }

    /// One episode end (`end_reason` an `END_*` code).
    pub fn on_episode(&self, end_reason: u32, episode_return: f64, coverage: f64) {
        let index = (end_reason.clamp(records::END_EXPLORED, records::END_STEP_LIMIT) - 1) as usize;
        self.episodes[index].increment(1);
        self.episode_return.record(episode_return);
        self.episode_coverage.record(coverage);
    }

    /// A weight frame received: `Some(version)` swapped in, `None` refused.
    pub fn on_weights(&self, swapped_in: Option<u64>) {
        self.weights_received.increment(1);
        match swapped_in {
            Some(version) => self.weight_version.set(version as f64),
            None => self.weights_rejected.increment(1),
        }
    }
}
