//! The learner's Prometheus metrics (global label `role="learner"`), updated by the update
//! thread: once per update (a counter, three gauges, two histogram observations) and once per
//! batch for the policy lag.

use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge, histogram, Counter, Gauge};
use metrics::{Histogram, Unit};

/// DDPG updates done (by this process, from its starting point).
pub const UPDATES_TOTAL: &str = "explore_learner_updates_total";
/// Eq. 3 critic loss of the newest update.
pub const CRITIC_LOSS: &str = "explore_learner_critic_loss";
/// Eq. 5 actor loss of the newest update (= -mean Q(s, mu(s))).
pub const ACTOR_LOSS: &str = "explore_learner_actor_loss";
/// Behaviour-cloning term of the newest update (`agent.guide_weight` above 0 only).
pub const GUIDE_LOSS: &str = "explore_learner_guide_loss";
/// Share of the newest minibatch's rows the guide was cloned on (`agent.guide_weight` above 0).
pub const GUIDE_SHARE: &str = "explore_learner_guide_share";
/// Mean Q(s, a) of the newest minibatch's own actions.
pub const MEAN_Q: &str = "explore_learner_mean_q";
/// Time of one update (critic and actor steps, soft update), seconds, histogram.
pub const UPDATE_SECONDS: &str = "explore_learner_update_seconds";
/// Time the update thread waited for the next minibatch from the replay feed, seconds,
/// histogram.
pub const MINIBATCH_WAIT_SECONDS: &str = "explore_learner_minibatch_wait_seconds";
/// Newest published policy version.
pub const WEIGHT_VERSION: &str = "explore_learner_weight_version";
/// The learner's update count minus the policy version that chose a sampled transition's
/// action, updates, histogram (up to [`POLICY_LAG_ROWS_MAX`] rows per minibatch).
pub const POLICY_LAG_UPDATES: &str = "explore_learner_policy_lag_updates";
/// Episodes counted toward the budget.
pub const EPISODES_TOTAL: &str = "explore_learner_episodes_total";
/// Mean return of the stop rule's window.
pub const STOP_WINDOW_MEAN_RETURN: &str = "explore_learner_stop_window_mean_return";
/// Minibatches refused as malformed.
pub const MALFORMED_BATCHES_TOTAL: &str = "explore_learner_malformed_batches_total";
/// Sample streams from a replay shard opened after its first (it restarted or a stream broke),
/// label `shard`.
pub const REPLAY_RECONNECTS_TOTAL: &str = "explore_learner_replay_reconnects_total";
/// Replay shards the learner samples (the addresses `run.replay_addresses` resolve to).
pub const SHARDS: &str = "explore_learner_shards";
/// 1 while the shard's sample stream is open, else 0, label `shard` (`IP:port`).
pub const SHARD_UP: &str = "explore_learner_shard_up";
/// Rows the shard held at its newest batch, label `shard`.
pub const SHARD_SIZE: &str = "explore_learner_shard_size";
/// Rows taken from the shard, label `shard`.
pub const SHARD_ROWS_SAMPLED_TOTAL: &str = "explore_learner_shard_rows_sampled_total";
/// Episode summaries that came from the shard, label `shard`.
pub const SHARD_EPISODES_TOTAL: &str = "explore_learner_shard_episodes_total";
/// 1 when this process resumed from a checkpoint (`--resume`), 0 for a fresh start.
pub const RESUMED: &str = "explore_learner_resumed";
/// Checkpoints written.
pub const CHECKPOINTS_TOTAL: &str = "explore_learner_checkpoints_total";
/// Divergence-guard rollbacks: a non-finite loss or parameter put the agent back to its newest
/// checkpoint.
pub const ROLLBACKS_TOTAL: &str = "explore_learner_rollbacks_total";
/// Training seconds used over the whole run, resumes included (the wall-time budget's clock).
pub const TRAIN_SECONDS: &str = "explore_learner_train_seconds";
/// Training seconds at the first validation round that met the target (unset until then).
pub const TARGET_TRAIN_SECONDS: &str = "explore_learner_target_train_seconds";
/// Prioritised replay: rows whose |TD error| went to replay (`sent`), were dropped because the
/// sender's queue was full (`dropped`), or whose call to replay failed (`failed`).
pub const PRIORITY_ROWS_TOTAL: &str = "explore_learner_priority_rows_total";

/// Rows of one minibatch whose policy lag is observed. Rows are drawn uniformly by replay, so
/// the first rows are a uniform sample of the sampled transitions; the bound keeps the cost per
/// update small whatever the minibatch size.
pub const POLICY_LAG_ROWS_MAX: usize = 16;

/// Bounds of the policy-lag histogram, updates.
pub const POLICY_LAG_BUCKETS: &[f64] = &[
    0.0,
    1.0,
    2.0,
    5.0,
    10.0,
    20.0,
    50.0,
    100.0,
    200.0,
    500.0,
    1_000.0,
    2_000.0,
    5_000.0,
    10_000.0,
    20_000.0,
    50_000.0,
    100_000.0,
    1_000_000.0,
];

/// The learner's histograms and their buckets, for [`proto::metrics::install`].
pub fn buckets() -> Vec<(&'static str, &'static [f64])> {
    vec![
        (UPDATE_SECONDS, proto::metrics::DURATION_BUCKETS_S),
        (MINIBATCH_WAIT_SECONDS, proto::metrics::DURATION_BUCKETS_S),
        (POLICY_LAG_UPDATES, POLICY_LAG_BUCKETS),
    ]
}

/// Installs the exporter on `address` with `role="learner"`.
pub fn install(address: std::net::SocketAddr) -> Result<(), proto::metrics::MetricsError> {
    proto::metrics::install(&proto::metrics::ExporterSpec {
        address,
        field: "learner.metrics_address".into(),
        role: proto::metrics::Role::Learner,
        labels: Vec::new(),
        buckets: buckets(),
    })
}

/// The update thread's handles, registered once. No-ops without an exporter.
pub struct LearnerMetrics {
    pub(crate) updates: Counter,
    pub(crate) critic_loss: Gauge,
    pub(crate) actor_loss: Gauge,
    pub(crate) guide_loss: Gauge,
    pub(crate) guide_share: Gauge,
    pub(crate) mean_q: Gauge,
    pub(crate) update_seconds: Histogram,
    pub(crate) minibatch_wait_seconds: Histogram,
    pub(crate) weight_version: Gauge,
    pub(crate) policy_lag: Histogram,
    pub(crate) episodes: Counter,
    pub(crate) stop_window_mean_return: Gauge,
    pub(crate) malformed_batches: Counter,
    pub(crate) checkpoints: Counter,
    pub(crate) rollbacks: Counter,
    pub(crate) train_seconds: Gauge,
    pub(crate) target_train_seconds: Gauge,
}

impl LearnerMetrics {
    /// Describes the metrics and registers the update thread's handles.
    pub fn register() -> Self {
        describe_counter!(UPDATES_TOTAL, "DDPG updates done by this learner process.");
        describe_gauge!(CRITIC_LOSS, "Critic loss (Eq. 3) of the newest update.");
        describe_gauge!(ACTOR_LOSS, "Actor loss (Eq. 5, -mean Q(s, mu(s))) of the newest update.");
        describe_gauge!(
            GUIDE_LOSS,
            "Behaviour-cloning term of the newest update: mean squared distance of mu(s) to the guide action, in half ranges (agent.guide_weight > 0)."
        );
        describe_gauge!(
            GUIDE_SHARE,
            "Share of the newest minibatch's rows the guide was cloned on, after agent.guide_q_filter (agent.guide_weight > 0)."
        );
        describe_gauge!(MEAN_Q, "Mean Q(s, a) of the newest minibatch's own actions.");
        describe_histogram!(UPDATE_SECONDS, Unit::Seconds, "Time of one DDPG update, seconds.");
        describe_histogram!(
            MINIBATCH_WAIT_SECONDS,
            Unit::Seconds,
            "Time the update thread waited for the next minibatch from replay, seconds."
        );
        describe_gauge!(WEIGHT_VERSION, "Newest policy version published to the actors.");
        describe_histogram!(
            POLICY_LAG_UPDATES,
            "Learner update count minus the policy version that acted, per sampled transition (first 16 rows per batch)."
        );
        describe_counter!(EPISODES_TOTAL, "Episodes counted toward the episode budget.");
        describe_gauge!(STOP_WINDOW_MEAN_RETURN, "Mean return of the stop rule's window of recent episodes.");
        describe_counter!(MALFORMED_BATCHES_TOTAL, "Minibatches refused as malformed.");
        describe_counter!(REPLAY_RECONNECTS_TOTAL, "Sample streams from a replay shard opened after its first.");
        describe_gauge!(SHARDS, "Replay shards sampled (the addresses run.replay_addresses resolve to).");
        describe_gauge!(SHARD_UP, "1 while the replay shard's sample stream is open, else 0.");
        describe_gauge!(SHARD_SIZE, "Rows the replay shard held at its newest minibatch.");
        describe_counter!(SHARD_ROWS_SAMPLED_TOTAL, "Rows the learner took from the replay shard.");
        describe_counter!(SHARD_EPISODES_TOTAL, "Episode summaries that came from the replay shard.");
        describe_gauge!(RESUMED, "1 when this learner process resumed from a checkpoint, 0 for a fresh start.");
        describe_counter!(CHECKPOINTS_TOTAL, "Checkpoints written.");
        describe_counter!(
            ROLLBACKS_TOTAL,
            "Divergence-guard rollbacks: a non-finite loss or parameter put the agent back to its newest checkpoint."
        );
        describe_gauge!(TRAIN_SECONDS, Unit::Seconds, "Training seconds used over the whole run, resumes included.");
        describe_gauge!(
            TARGET_TRAIN_SECONDS,
            Unit::Seconds,
            "Training seconds at the first validation round that met the target (learner.target_*)."
        );
        describe_counter!(
            PRIORITY_ROWS_TOTAL,
            "Prioritised replay: sampled rows whose |TD error| was sent to replay, dropped (queue full) or failed (call failed)."
        );
        Self {
            updates: counter!(UPDATES_TOTAL),
            critic_loss: gauge!(CRITIC_LOSS),
            actor_loss: gauge!(ACTOR_LOSS),
            guide_loss: gauge!(GUIDE_LOSS),
            guide_share: gauge!(GUIDE_SHARE),
            mean_q: gauge!(MEAN_Q),
            update_seconds: histogram!(UPDATE_SECONDS),
            minibatch_wait_seconds: histogram!(MINIBATCH_WAIT_SECONDS),
            weight_version: gauge!(WEIGHT_VERSION),
            policy_lag: histogram!(POLICY_LAG_UPDATES),
            episodes: counter!(EPISODES_TOTAL),
            stop_window_mean_return: gauge!(STOP_WINDOW_MEAN_RETURN),
            malformed_batches: counter!(MALFORMED_BATCHES_TOTAL),
            checkpoints: counter!(CHECKPOINTS_TOTAL),
            rollbacks: counter!(ROLLBACKS_TOTAL),
            train_seconds: gauge!(TRAIN_SECONDS),
            target_train_seconds: gauge!(TARGET_TRAIN_SECONDS),
        }
    }

    /// Observes the policy lag of up to [`POLICY_LAG_ROWS_MAX`] rows at `updates` (a version
    /// newer than the learner's, after a resume from an older checkpoint, counts as 0).
    pub fn observe_policy_lag(&self, updates: u64, row_versions: &[u64]) {
        for &version in row_versions.iter().take(POLICY_LAG_ROWS_MAX) {
            self.policy_lag.record(updates.saturating_sub(version) as f64);
        }
    }
}
