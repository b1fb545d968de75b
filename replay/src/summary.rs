//! The counters replay reports: [`ReplaySummary`] (`replay-summary.json`, the logs, the
//! metrics) with one [`ActorTrack`] per actor id. The store fills them
//! ([`ReplayStore::summary`](crate::store::ReplayStore::summary)); [`crate::metrics`] publishes
//! them. Also named as `replay::store::{ActorTrack, ReplaySummary}`.

use std::sync::atomic::AtomicU64;

/// What replay tracks per actor id.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ActorTrack {
    /// The actor id.
    pub actor_id: u32,
    /// Transitions accepted from it.
    pub transitions: u64,
    /// Highest policy version that acted.
    pub max_policy_version: u64,
    /// Sequence number of the last record received.
    pub last_sequence: u64,
    /// Records whose sequence was not the previous one plus one.
    pub sequence_gaps: u64,
}

/// The counters of the final summary (`replay-summary.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReplaySummary {
    pub size: u64,
    pub capacity: u64,
    pub inserts_total: u64,
    pub rejected_layout_total: u64,
    pub rejected_non_finite_total: u64,
    pub rejected_obs_dim_total: u64,
    pub samples_total: u64,
    pub batches_total: u64,
    pub rate_limit_wait_s_total: f64,
    pub episodes_total: u64,
    pub episodes_rejected_total: u64,
    pub episodes_dropped_total: u64,
    pub sequence_gaps_total: u64,
    /// Sequence numbers of a tracked actor never stored (overwritten in shared memory before
    /// replay read them, or refused by the record check).
    pub transitions_lost_total: u64,
    /// Times a tracked actor's sequence went back (the actor process restarted).
    pub actor_restarts_total: u64,
    pub actors_untracked_total: u64,
    /// Prioritised replay: priorities set from the learner's TD errors.
    pub priority_updates_total: u64,
    /// Prioritised replay: TD errors for keys no longer held (overwritten) or never issued.
    pub priority_updates_stale_total: u64,
    pub obs_dim: u32,
    /// Snapshots written to `<run-dir>/replay/` by this process.
    pub snapshots_total: u64,
    /// Snapshot writes that failed (each retried at the next interval).
    pub snapshot_failures_total: u64,
    /// Time the last snapshot took to write, seconds (0 before the first).
    pub last_snapshot_s: f64,
    /// Size of the last snapshot file, bytes (0 before the first).
    pub last_snapshot_bytes: u64,
    /// Rows restored from a snapshot at start (0 on a fresh start).
    pub restored_rows: u64,
    pub actors: Vec<ActorTrack>,
}

/// The snapshot counters, shared by the snapshot writer and the store's summary (atomics: the
/// writer never takes the store's lock for them).
#[derive(Debug, Default)]
pub struct SnapshotStats {
    /// Snapshots written.
    pub snapshots_total: AtomicU64,
    /// Snapshot writes that failed.
    pub failures_total: AtomicU64,
    /// The last snapshot's write time, seconds, as `f64::to_bits`.
    pub last_seconds_bits: AtomicU64,
    /// The last snapshot's size, bytes.
    pub last_bytes: AtomicU64,
    /// Rows restored at start.
    pub restored_rows: AtomicU64,
}
