//! Storage and sampling: the preallocated [`Ring`], the sample-to-insert [`RateLimiter`], and the
//! [`ReplayStore`] that the receive thread inserts into and the gRPC samplers draw from.

use crate::priority::{Prioritization, SumTree};
pub use crate::summary::{ActorTrack, ReplaySummary};
use proto::records::{end_reason_name, EpisodeSummary, RecordError, Transition, ACTION_DIM};
use proto::sections::ReplaySection;
use proto::v1;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// A fixed-capacity ring: allocated once, never longer than its capacity, the oldest item
/// overwritten first.
#[derive(Debug)]
pub struct Ring<T> {
    items: Vec<T>,
    capacity: usize,
    /// Where the next item goes once the ring is full (the oldest item).
    next: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring of `capacity` items (bound: `replay.capacity`), its storage reserved up front.
    pub fn with_capacity(capacity: usize) -> Self {
        assert!(capacity > 0, "ring capacity must be positive");
        Self { items: Vec::with_capacity(capacity), capacity, next: 0 }
    }

    /// Writes zeros into the storage not yet used, so that the whole ring is resident memory
    /// from now on instead of growing page by page as it fills (its length is unchanged).
    pub fn make_resident(&mut self) {
        for slot in self.items.spare_capacity_mut() {
            *slot = std::mem::MaybeUninit::zeroed();
        }
    }

    /// Items held (never more than the capacity).
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether the ring holds nothing.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The capacity it was made with.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Appends one item, overwriting the oldest when full.
    pub fn push(&mut self, item: T) {
        if self.items.len() < self.capacity {
            self.items.push(item);
        } else {
            self.items[self.next] = item;
        }
        self.next = (self.next + 1) % self.capacity;
        debug_assert!(self.items.len() <= self.capacity);
    }

    /// Appends a slice in order (as many `push`es, with bulk copies).
    pub fn extend_from_slice(&mut self, mut items: &[T]) {
        while !items.is_empty() {
            let take = if self.items.len() < self.capacity {
                let take = items.len().min(self.capacity - self.items.len());
                self.items.extend_from_slice(&items[..take]);
                take
            } else {
                let take = items.len().min(self.capacity - self.next);
                self.items[self.next..self.next + take].copy_from_slice(&items[..take]);
                take
            };
            self.next = (self.next + take) % self.capacity;
            items = &items[take..];
        }
        assert!(self.items.len() <= self.capacity);
    }

    /// The item in storage slot `index` (< `len`); slots are in no time order once full.
    pub fn get(&self, index: usize) -> &T {
        &self.items[index]
    }

    /// Where the next item goes once the ring is full (the storage slot of the oldest item).
    pub fn next(&self) -> usize {
        self.next
    }

    /// Storage slots `start..end` (within `len`), in slot order.
    pub fn slots(&self, start: usize, end: usize) -> &[T] {
        &self.items[start..end]
    }

    /// A ring of `capacity` from its storage slots (at most `capacity`) and the slot the next
    /// item goes to once full: `next` must be `items.len() % capacity` while not full, and below
    /// `capacity` when full. `None` when the parts do not make a ring.
    pub fn from_parts(mut items: Vec<T>, capacity: usize, next: usize) -> Option<Self> {
        let consistent = capacity > 0
            && items.len() <= capacity
            && if items.len() < capacity { next == items.len() % capacity } else { next < capacity };
        if !consistent {
            return None;
        }
        items.reserve_exact(capacity - items.len());
        Some(Self { items, capacity, next })
    }

    /// Items from the oldest to the newest.
    pub fn iter_oldest_first(&self) -> impl Iterator<Item = &T> {
        let split = if self.items.len() < self.capacity { 0 } else { self.next };
        self.items[split..].iter().chain(self.items[..split].iter())
    }
}

/// Reverb's SampleToInsertRatio: a batch of `n` may be drawn once replay holds `min_size` items
/// and `samples_total + n <= inserts_total * samples_per_insert + tolerance`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    /// Target samples per insert.
    pub samples_per_insert: f64,
    /// Allowed lead of sampling over the target, samples.
    pub tolerance: f64,
    /// Size below which nothing is sampled.
    pub min_size: u64,
}

impl RateLimiter {
    /// From the `[replay]` section.
    pub fn from_section(replay: &ReplaySection) -> Self {
        Self {
            samples_per_insert: replay.samples_per_insert,
            tolerance: replay.samples_per_insert_tolerance,
            min_size: replay.sample_min_size,
        }
    }

    /// Whether a batch of `n` may be drawn now.
    pub fn allows(&self, size: u64, inserts_total: u64, samples_total: u64, n: u64) -> bool {
        size >= self.min_size
            && size > 0
            && (samples_total + n) as f64 <= inserts_total as f64 * self.samples_per_insert + self.tolerance
    }

    /// The insert side (Reverb's limiter blocks inserts too): the most rows inserted before
    /// `samples_total` must grow, `min_size` plus the rows whose samples (and the tolerance) the
    /// learner has drawn. Actors hold at this count, so more actors never lower the ratio.
    /// `u64::MAX` when `samples_per_insert` is 0 (no ratio to hold).
    pub fn inserts_allowed(&self, samples_total: u64) -> u64 {
        if self.samples_per_insert <= 0.0 {
            return u64::MAX;
        }
        let rows = ((samples_total as f64 + self.tolerance) / self.samples_per_insert).floor();
        self.min_size.saturating_add(rows.min(u64::MAX as f64 / 2.0) as u64)
    }
}

/// How a bounded wait of the sampler ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitOutcome {
    /// The rate limiter allows the batch now.
    Ready,
    /// The timeout passed first.
    TimedOut,
    /// The store is shutting down.
    Shutdown,
}

/// What one bounded sampling attempt gave.
#[derive(Debug)]
pub enum SampleOutcome {
    /// A full batch (with the episodes that arrived since the previous one).
    Batch(Box<v1::SampleBatch>),
    /// The rate limiter or the min size held the sampler for the whole timeout.
    TimedOut,
    /// The store is shutting down.
    Shutdown,
}

/// What one insert call accepted and refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct InsertCount {
    /// Records stored.
    pub accepted: u64,
    /// Records refused for their layout version.
    pub rejected_layout: u64,
    /// Records refused for their values (non-finite, flags, obs_dim).
    pub rejected_other: u64,
}

/// What a snapshot records of the store when its copy starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SnapshotStart {
    /// Ring slots held (`len`): the copy covers slots `0..len`.
    pub len: usize,
    /// Ring capacity.
    pub capacity: usize,
    /// The store's observation size.
    pub obs_dim: u32,
    /// Whether the store keeps priorities (one sum-tree leaf per slot).
    pub prioritized: bool,
}

/// The counters a snapshot records, read together under one lock.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SnapshotCounters {
    /// Ring slot the next insert goes to once full.
    pub next: u64,
    /// Records accepted so far.
    pub inserts_total: u64,
    /// Rows drawn so far (the rate limiter's count).
    pub samples_total: u64,
    /// Batches drawn so far.
    pub batches_total: u64,
    /// Episode summaries accepted so far.
    pub episodes_total: u64,
    /// Prioritised replay's largest leaf so far (1.0 when uniform).
    pub max_leaf: f64,
}

/// A store's contents read back from a snapshot, for [`ReplayStore::install`].
#[derive(Debug)]
pub struct RestoredState {
    /// The rows, each in the slot of its insert key (`key % capacity`).
    pub ring: Ring<Transition>,
    /// One leaf per held slot, when the snapshot kept priorities.
    pub leaves: Option<Vec<f64>>,
    /// The counters (`next` is the ring's own).
    pub counters: SnapshotCounters,
}

/// Prioritised replay's state: one leaf per ring slot.
struct Priorities {
    tree: SumTree,
    settings: Prioritization,
    /// The largest leaf value set so far: what a new transition gets, so that it is drawn
    /// at least once soon (Schaul et al.).
    max_leaf: f64,
}

struct State {
    ring: Ring<Transition>,
    /// `Some` with `replay.priority_exponent` above 0.
    priorities: Option<Priorities>,
    priority_updates_total: u64,
    priority_updates_stale_total: u64,
    rng: ChaCha8Rng,
    inserts_total: u64,
    samples_total: u64,
    batches_total: u64,
    rejected_layout_total: u64,
    rejected_non_finite_total: u64,
    rejected_obs_dim_total: u64,
    rate_limit_wait_s_total: f64,
    /// Every stored record has this obs_dim (the run's observation size, fixed at creation), so
    /// every batch shares it; records of another are refused (`rejected_obs_dim_total`).
    obs_dim: u32,
    /// Bound: `replay.episode_queue_max`; the oldest is dropped when full.
    episodes: VecDeque<v1::EpisodeSummary>,
    episodes_total: u64,
    episodes_rejected_total: u64,
    episodes_dropped_total: u64,
    /// Bound: `actors_tracked_max` ids; records of further ids count in `actors_untracked_total`.
    actors: HashMap<u32, ActorTrack>,
    actors_untracked_total: u64,
    sequence_gaps_total: u64,
    transitions_lost_total: u64,
    actor_restarts_total: u64,
}

impl State {
    /// The per-actor tracks, by actor id.
    fn actors_by_id(&self) -> Vec<ActorTrack> {
        let mut actors: Vec<ActorTrack> = self.actors.values().copied().collect();
        actors.sort_by_key(|a| a.actor_id);
        actors
    }
}

/// The replay memory shared by the receive thread, the gRPC insert path and the samplers.
pub struct ReplayStore {
    state: Mutex<State>,
    /// Signalled by every insert and by shutdown; samplers wait on it in bounded waits.
    inserted: Condvar,
    shutdown: AtomicBool,
    /// Mirror of `State::inserts_total`, readable without the lock.
    inserts_total: AtomicU64,
    /// Mirror of `State::samples_total`, so the insert gate reads both counters without the lock.
    samples_total: AtomicU64,
    limiter: RateLimiter,
    episode_queue_max: usize,
    actors_tracked_max: usize,
    /// `explore_replay_rate_limit_wait_seconds` (a no-op without an exporter).
    rate_limit_wait: metrics::Histogram,
    /// Snapshot counters (written by the snapshot thread, read by `summary`).
    snapshot_stats: crate::summary::SnapshotStats,
}

/// Largest `SampleRequest::batch_size`, rows.
pub const BATCH_SIZE_MAX: u32 = 65_536;

/// Why a priority update was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PriorityError {
    /// `replay.priority_exponent` is 0: nothing to update.
    #[error("replay samples uniformly (replay.priority_exponent = 0): no priorities to update")]
    Uniform,
    /// The key and TD-error columns differ in length.
    #[error("{keys} keys but {td} TD errors")]
    Lengths {
        /// Keys sent.
        keys: usize,
        /// TD errors sent.
        td: usize,
    },
    /// More keys than replay takes in one call.
    #[error("{keys} keys in one update, at most {max}")]
    TooMany {
        /// Keys sent.
        keys: usize,
        /// [`proto::PRIORITY_UPDATE_KEYS_MAX`].
        max: usize,
    },
}

/// What a priority update applied.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PriorityCount {
    /// Priorities set.
    pub applied: u64,
    /// Keys whose transition is no longer held (or was never stored).
    pub stale: u64,
}

fn extend_f32_le(out: &mut Vec<u8>, values: &[f32]) {
    #[cfg(target_endian = "little")]
    {
        // SAFETY: f32 has no padding and any alignment works for u8; on a little-endian host its
        // in-memory bytes are the little-endian encoding.
        let bytes = unsafe { std::slice::from_raw_parts(values.as_ptr() as *const u8, std::mem::size_of_val(values)) };
        out.extend_from_slice(bytes);
    }
    #[cfg(not(target_endian = "little"))]
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// The gRPC form of an episode summary.
pub fn episode_to_proto(e: &EpisodeSummary) -> v1::EpisodeSummary {
    v1::EpisodeSummary {
        actor_id: e.actor_id,
        env_id: e.env_id,
        episode_id: e.episode_id,
        episode_return: e.episode_return,
        coverage: e.coverage,
        steps: e.steps,
        end_reason: end_reason_name(e.end_reason).to_string(),
        policy_version: e.policy_version,
        distance_m: e.distance_m,
    }
}

impl ReplayStore {
    /// An empty store sized from `[replay]` for records of `obs_dim` (the run's observation
    /// size, in `1..=OBS_CAPACITY`); the sampling stream is seeded with `seed`.
    /// `actors_tracked_max` bounds the per-actor table.
    pub fn new(replay: &ReplaySection, obs_dim: u32, seed: u64, actors_tracked_max: usize) -> Self {
        assert!(
            (1..=proto::records::OBS_CAPACITY as u32).contains(&obs_dim),
            "obs_dim {obs_dim} outside 1..={}",
            proto::records::OBS_CAPACITY
        );
        let priorities = (replay.priority_exponent > 0.0).then(|| Priorities {
            tree: SumTree::new(replay.capacity as usize),
            settings: Prioritization {
                alpha: replay.priority_exponent,
                beta: replay.importance_exponent,
                epsilon: replay.priority_epsilon,
            },
            max_leaf: 1.0,
        });
        let state = State {
            ring: Ring::with_capacity(replay.capacity as usize),
            priorities,
            priority_updates_total: 0,
            priority_updates_stale_total: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
            inserts_total: 0,
            samples_total: 0,
            batches_total: 0,
            rejected_layout_total: 0,
            rejected_non_finite_total: 0,
            rejected_obs_dim_total: 0,
            rate_limit_wait_s_total: 0.0,
            obs_dim,
            episodes: VecDeque::with_capacity(replay.episode_queue_max as usize),
            episodes_total: 0,
            episodes_rejected_total: 0,
            episodes_dropped_total: 0,
            actors: HashMap::with_capacity(actors_tracked_max),
            actors_untracked_total: 0,
            sequence_gaps_total: 0,
            transitions_lost_total: 0,
            actor_restarts_total: 0,
        };
        Self {
            state: Mutex::new(state),
            inserted: Condvar::new(),
            shutdown: AtomicBool::new(false),
            inserts_total: AtomicU64::new(0),
            samples_total: AtomicU64::new(0),
            limiter: RateLimiter::from_section(replay),
            episode_queue_max: replay.episode_queue_max as usize,
            actors_tracked_max: actors_tracked_max.max(1),
            rate_limit_wait: metrics::histogram!(crate::metrics::RATE_LIMIT_WAIT_SECONDS),
            snapshot_stats: crate::summary::SnapshotStats::default(),
        }
    }

    /// The observation size every stored record has.
    pub fn obs_dim(&self) -> u32 {
        self.lock().obs_dim
    }

    /// The snapshot counters (set by [`crate::snapshot`]).
    pub fn snapshot_stats(&self) -> &crate::summary::SnapshotStats {
        &self.snapshot_stats
    }

    /// Begins a snapshot copy: the ring's length, capacity, obs_dim and whether it keeps
    /// priorities, read under one short lock.
    pub fn snapshot_start(&self) -> SnapshotStart {
        let state = self.lock();
        SnapshotStart {
            len: state.ring.len(),
            capacity: state.ring.capacity(),
            obs_dim: state.obs_dim,
            prioritized: state.priorities.is_some(),
        }
    }

    /// Copies ring slots `start..end` (within the length at [`snapshot_start`](Self::snapshot_start);
    /// the ring never shrinks) into `rows`, and with priorities their leaves into `leaves`, under
    /// one lock hold. Both vectors are cleared first.
    pub fn snapshot_chunk(&self, start: usize, end: usize, rows: &mut Vec<Transition>, leaves: &mut Vec<f64>) {
        rows.clear();
        leaves.clear();
        let state = self.lock();
        rows.extend_from_slice(state.ring.slots(start, end));
        if let Some(p) = state.priorities.as_ref() {
            leaves.extend((start..end).map(|slot| p.tree.get(slot)));
        }
    }

    /// Ends a snapshot copy: every counter it records, read together under one lock.
    pub fn snapshot_counters(&self) -> SnapshotCounters {
        let state = self.lock();
        SnapshotCounters {
            next: state.ring.next() as u64,
            inserts_total: state.inserts_total,
            samples_total: state.samples_total,
            batches_total: state.batches_total,
            episodes_total: state.episodes_total,
            max_leaf: state.priorities.as_ref().map_or(1.0, |p| p.max_leaf),
        }
    }

    /// Replaces the rows and the continuity counters with a snapshot's (before serving starts).
    /// With priorities, the snapshot's leaves are set (a snapshot without them gives every held
    /// row the leaf 1.0); without, its leaves are dropped. The ring's capacity must be the
    /// store's.
    pub fn install(&self, restored: RestoredState) {
        let mut state = self.lock();
        let state = &mut *state;
        assert_eq!(restored.ring.capacity(), state.ring.capacity(), "a restored ring has the store's capacity");
        let len = restored.ring.len();
        if let Some(p) = state.priorities.as_mut() {
            let mut tree = SumTree::new(state.ring.capacity());
            match restored.leaves.as_deref() {
                Some(leaves) => tree.fill(leaves),
                None => tree.fill(&vec![1.0; len]),
            }
            p.tree = tree;
            p.max_leaf = if restored.leaves.is_some() { restored.counters.max_leaf } else { 1.0 };
        }
        state.ring = restored.ring;
        // Each actor's newest row (in insert order, so an actor process restarted before the
        // snapshot counts from its last process) is where its sequence goes on: the rows it
        // published after the snapshot, while no replay received them, count as lost.
        state.actors.clear();
        for row in state.ring.iter_oldest_first() {
            let tracked = state.actors.len();
            match state.actors.get_mut(&row.actor_id) {
                Some(track) => track.last_sequence = row.sequence,
                None if tracked < self.actors_tracked_max => {
                    let track =
                        ActorTrack { actor_id: row.actor_id, last_sequence: row.sequence, ..Default::default() };
                    state.actors.insert(row.actor_id, track);
                }
                None => {}
            }
        }
        state.inserts_total = restored.counters.inserts_total;
        state.samples_total = restored.counters.samples_total;
        self.samples_total.store(state.samples_total, Ordering::Release);
        state.batches_total = restored.counters.batches_total;
        state.episodes_total = restored.counters.episodes_total;
        self.inserts_total.store(state.inserts_total, Ordering::Release);
        self.snapshot_stats.restored_rows.store(len as u64, Ordering::Relaxed);
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock leaves plain counters behind: keep serving them.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Makes the ring's whole storage resident (see [`Ring::make_resident`]); call it before
    /// serving, it holds the lock while it writes.
    pub fn make_resident(&self) {
        self.lock().ring.make_resident();
    }

    /// Asks every waiter to stop; later waits return [`WaitOutcome::Shutdown`] at once.
    pub fn shutdown(&self) {
        self.shutdown.store(true, Ordering::SeqCst);
        let _guard = self.lock();
        self.inserted.notify_all();
    }

    /// Whether [`shutdown`](Self::shutdown) was called.
    pub fn is_shutdown(&self) -> bool {
        self.shutdown.load(Ordering::SeqCst)
    }

    /// The rate limiter in force.
    pub fn limiter(&self) -> RateLimiter {
        self.limiter
    }

    /// The insert gate the actors of this host read: rows inserted and the most allowed now
    /// (from the counters' mirrors: the receive thread asks every pass, without the lock).
    pub fn gate(&self) -> proto::records::InsertGate {
        proto::records::InsertGate {
            layout_version: proto::records::LAYOUT_VERSION,
            reserved: 0,
            inserts_total: self.inserts_total.load(Ordering::Acquire),
            inserts_allowed: self.limiter.inserts_allowed(self.samples_total.load(Ordering::Acquire)),
        }
    }

    /// Validates and stores a slice of records (all under one lock). Never blocks on samplers
    /// beyond their short critical sections. Bad records are counted and dropped.
    pub fn insert(&self, records: &[Transition]) -> InsertCount {
        if records.is_empty() {
            return InsertCount::default();
        }
        // Validate outside the lock.
        let mut verdicts_ok = true;
        for record in records {
            if record.validate().is_err() {
                verdicts_ok = false;
                break;
            }
        }
        let mut count = InsertCount::default();
        let mut state = self.lock();
        let state = &mut *state;
        if verdicts_ok {
            let dim = state.obs_dim;
            if records.iter().all(|r| r.obs_dim == dim) {
                for record in records {
                    self.track(state, record);
                }
                state.ring.extend_from_slice(records);
                count.accepted = records.len() as u64;
            } else {
                for record in records {
                    self.insert_one(state, record, Ok(()), &mut count);
                }
            }
        } else {
            for record in records {
                self.insert_one(state, record, record.validate(), &mut count);
            }
        }
        if let Some(p) = state.priorities.as_mut() {
            // Accepted records went into the ring in order: insert k sits in slot k % capacity.
            let capacity = state.ring.capacity() as u64;
            for key in state.inserts_total..state.inserts_total + count.accepted {
                p.tree.set((key % capacity) as usize, p.max_leaf);
            }
        }
        state.inserts_total += count.accepted;
        self.inserts_total.store(state.inserts_total, Ordering::Release);
        state.rejected_layout_total += count.rejected_layout;
        state.rejected_non_finite_total += count.rejected_other;
        if count.accepted > 0 {
            self.inserted.notify_all();
        }
        count
    }

    fn insert_one(
        &self,
        state: &mut State,
        record: &Transition,
        verdict: Result<(), RecordError>,
        count: &mut InsertCount,
    ) {
        match verdict {
            Err(e) if e.is_layout() => count.rejected_layout += 1,
            Err(_) => count.rejected_other += 1,
            Ok(()) => {
                if record.obs_dim != state.obs_dim {
                    count.rejected_other += 1;
                    state.rejected_obs_dim_total += 1;
                    return;
                }
                self.track(state, record);
                state.ring.push(*record);
                count.accepted += 1;
            }
        }
    }

    fn track(&self, state: &mut State, record: &Transition) {
        let tracked = state.actors.len();
        match state.actors.get_mut(&record.actor_id) {
            Some(actor) => {
                let expected = actor.last_sequence.wrapping_add(1);
                if record.sequence != expected {
                    actor.sequence_gaps += 1;
                    state.sequence_gaps_total += 1;
                    if record.sequence > expected {
                        state.transitions_lost_total += record.sequence - expected;
                    } else {
                        // One publisher keeps its order: a step back is a new process.
                        state.actor_restarts_total += 1;
                        state.transitions_lost_total += record.sequence;
                    }
                }
                actor.transitions += 1;
                actor.max_policy_version = actor.max_policy_version.max(record.policy_version);
                actor.last_sequence = record.sequence;
            }
            None if tracked < self.actors_tracked_max => {
                if record.sequence != 0 {
                    // Joined late or restarted: the first record seen is not sequence 0.
                    state.sequence_gaps_total += 1;
                }
                state.actors.insert(
                    record.actor_id,
                    ActorTrack {
                        actor_id: record.actor_id,
                        transitions: 1,
                        max_policy_version: record.policy_version,
                        last_sequence: record.sequence,
                        sequence_gaps: u64::from(record.sequence != 0),
                    },
                );
            }
            None => state.actors_untracked_total += 1,
        }
    }

    /// Validates and queues one episode summary (the oldest is dropped when the queue is full).
    /// Returns whether it was accepted.
    pub fn insert_episode(&self, episode: &EpisodeSummary) -> bool {
        let valid = episode.validate().is_ok();
        let proto_episode = valid.then(|| episode_to_proto(episode));
        let mut state = self.lock();
        let Some(proto_episode) = proto_episode else {
            state.episodes_rejected_total += 1;
            return false;
        };
        if state.episodes.len() >= self.episode_queue_max {
            state.episodes.pop_front();
            state.episodes_dropped_total += 1;
        }
        state.episodes.push_back(proto_episode);
        state.episodes_total += 1;
        true
    }

    /// Takes every queued episode summary.
    pub fn take_episodes(&self) -> Vec<v1::EpisodeSummary> {
        self.lock().episodes.drain(..).collect()
    }

    /// Records accepted so far (read without the lock).
    pub fn inserts_total(&self) -> u64 {
        self.inserts_total.load(Ordering::Acquire)
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.lock().ring.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Waits (at most `timeout`, in waits on the insert signal) until a batch of `n` is allowed.
    /// The time waited counts in `rate_limit_wait_s_total`.
    pub fn wait_until_allowed(&self, n: u64, timeout: Duration) -> WaitOutcome {
        let (_state, outcome) = self.wait_allowed(self.lock(), n, timeout);
        outcome
    }

    fn wait_allowed<'a>(
        &'a self,
        mut state: MutexGuard<'a, State>,
        n: u64,
        timeout: Duration,
    ) -> (MutexGuard<'a, State>, WaitOutcome) {
        let start = Instant::now();
        let deadline = start + timeout;
        let mut waited = false;
        let outcome = loop {
            if self.is_shutdown() {
                break WaitOutcome::Shutdown;
            }
            if self.limiter.allows(state.ring.len() as u64, state.inserts_total, state.samples_total, n) {
                break WaitOutcome::Ready;
            }
            let now = Instant::now();
            if now >= deadline {
                break WaitOutcome::TimedOut;
            }
            waited = true;
            state = self.inserted.wait_timeout(state, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        };
        let waited_s = if waited { start.elapsed().as_secs_f64() } else { 0.0 };
        state.rate_limit_wait_s_total += waited_s;
        self.rate_limit_wait.record(waited_s);
        (state, outcome)
    }

    /// Sets the priorities of sampled rows from the learner's |TD errors|, by the keys their
    /// batch carried. Keys of transitions overwritten since (or never stored) are counted as
    /// stale and skipped; a non-finite TD error counts as 0.
    pub fn update_priorities(&self, keys: &[u64], td_abs: &[f32]) -> Result<PriorityCount, PriorityError> {
        if keys.len() != td_abs.len() {
            return Err(PriorityError::Lengths { keys: keys.len(), td: td_abs.len() });
        }
        if keys.len() > proto::PRIORITY_UPDATE_KEYS_MAX {
            return Err(PriorityError::TooMany { keys: keys.len(), max: proto::PRIORITY_UPDATE_KEYS_MAX });
        }
        let mut state = self.lock();
        let state = &mut *state;
        let (inserts, capacity) = (state.inserts_total, state.ring.capacity() as u64);
        let Some(p) = state.priorities.as_mut() else { return Err(PriorityError::Uniform) };
        let mut count = PriorityCount::default();
        for (&key, &td) in keys.iter().zip(td_abs) {
            if key >= inserts || inserts - key > capacity {
                count.stale += 1;
                continue;
            }
            let leaf = p.settings.leaf_value(td as f64);
            p.max_leaf = p.max_leaf.max(leaf);
            p.tree.set((key % capacity) as usize, leaf);
            count.applied += 1;
        }
        state.priority_updates_total += count.applied;
        state.priority_updates_stale_total += count.stale;
        Ok(count)
    }

    /// Draws a batch of `n` (with replacement) once the rate limiter allows it, waiting at most
    /// `timeout`: uniformly, or by priority (stratified: one draw in each of `n` equal slices of
    /// the total, with keys and importance weights). The batch carries the episode summaries
    /// queued since the last batch.
    pub fn sample(&self, n: u32, timeout: Duration) -> SampleOutcome {
        assert!(n > 0 && n <= BATCH_SIZE_MAX);
        let (mut state, outcome) = self.wait_allowed(self.lock(), n as u64, timeout);
        match outcome {
            WaitOutcome::Shutdown => return SampleOutcome::Shutdown,
            WaitOutcome::TimedOut => return SampleOutcome::TimedOut,
            WaitOutcome::Ready => {}
        }
        let state = &mut *state;
        let rows = n as usize;
        let dim = state.obs_dim as usize;
        let len = state.ring.len();
        let mut obs = Vec::with_capacity(rows * dim * 4);
        let mut next_obs = Vec::with_capacity(rows * dim * 4);
        let mut action = Vec::with_capacity(rows * ACTION_DIM * 4);
        let mut reward = Vec::with_capacity(rows * 4);
        let mut terminal = Vec::with_capacity(rows);
        let mut policy_version = Vec::with_capacity(rows);
        let prioritized_rows = if state.priorities.is_some() { rows } else { 0 };
        let mut keys = Vec::with_capacity(prioritized_rows);
        let mut leaves = Vec::with_capacity(prioritized_rows);
        let mut weight = Vec::with_capacity(prioritized_rows * 4);
        let capacity = state.ring.capacity() as u64;
        // Stratified: row i draws from the i-th of `rows` equal slices of the priority total.
        let slice = state.priorities.as_ref().map_or(0.0, |p| p.tree.total() / rows as f64);
        for row in 0..rows {
            let slot = match state.priorities.as_ref() {
                None => state.rng.random_range(0..len),
                Some(p) => {
                    let found = p.tree.find((row as f64 + state.rng.random::<f64>()) * slice);
                    debug_assert!(found < len, "leaves past the ring's length are 0");
                    let slot = found.min(len - 1);
                    // The newest insert index k with k % capacity == slot.
                    let newest = state.inserts_total - 1;
                    keys.push(slot as u64 + (newest - slot as u64) / capacity * capacity);
                    leaves.push(p.tree.get(slot));
                    slot
                }
            };
            let record = state.ring.get(slot);
            debug_assert_eq!(record.obs_dim as usize, dim);
            extend_f32_le(&mut obs, &record.obs[..dim]);
            extend_f32_le(&mut next_obs, &record.next_obs[..dim]);
            extend_f32_le(&mut action, &record.action);
            extend_f32_le(&mut reward, std::slice::from_ref(&record.reward));
            terminal.push(u8::from(record.is_terminal()));
            policy_version.push(record.policy_version);
        }
        if let Some(p) = state.priorities.as_ref() {
            let mut weights = Vec::with_capacity(rows);
            p.settings.weights(&leaves, p.tree.total(), len, &mut weights);
            extend_f32_le(&mut weight, &weights);
        }
        state.samples_total += n as u64;
        self.samples_total.store(state.samples_total, Ordering::Release);
        state.batches_total += 1;
        SampleOutcome::Batch(Box::new(v1::SampleBatch {
            count: n,
            obs_dim: dim as u32,
            action_dim: ACTION_DIM as u32,
            obs: obs.into(),
            action: action.into(),
            reward: reward.into(),
            next_obs: next_obs.into(),
            terminal: terminal.into(),
            policy_version,
            episodes: state.episodes.drain(..).collect(),
            inserts_total: state.inserts_total,
            size: state.ring.len() as u64,
            key: keys,
            weight: weight.into(),
        }))
    }

    /// The counters as the `Stats` RPC answers them.
    pub fn stats(&self) -> v1::ReplayStats {
        let state = self.lock();
        let actors = state
            .actors_by_id()
            .into_iter()
            .map(|a| v1::ActorSeen {
                actor_id: a.actor_id,
                transitions: a.transitions,
                max_policy_version: a.max_policy_version,
                last_sequence: a.last_sequence,
            })
            .collect();
        v1::ReplayStats {
            size: state.ring.len() as u64,
            capacity: state.ring.capacity() as u64,
            inserts_total: state.inserts_total,
            rejected_non_finite_total: state.rejected_non_finite_total,
            rejected_layout_total: state.rejected_layout_total,
            samples_total: state.samples_total,
            rate_limit_wait_s_total: state.rate_limit_wait_s_total,
            episodes_total: state.episodes_total,
            actors,
        }
    }

    /// Every counter, for `replay-summary.json` and the logs.
    pub fn summary(&self) -> ReplaySummary {
        let state = self.lock();
        let actors = state.actors_by_id();
        ReplaySummary {
            size: state.ring.len() as u64,
            capacity: state.ring.capacity() as u64,
            inserts_total: state.inserts_total,
            rejected_layout_total: state.rejected_layout_total,
            rejected_non_finite_total: state.rejected_non_finite_total,
            rejected_obs_dim_total: state.rejected_obs_dim_total,
            samples_total: state.samples_total,
            batches_total: state.batches_total,
            rate_limit_wait_s_total: state.rate_limit_wait_s_total,
            episodes_total: state.episodes_total,
            episodes_rejected_total: state.episodes_rejected_total,
            episodes_dropped_total: state.episodes_dropped_total,
            sequence_gaps_total: state.sequence_gaps_total,
            transitions_lost_total: state.transitions_lost_total,
            actor_restarts_total: state.actor_restarts_total,
            actors_untracked_total: state.actors_untracked_total,
            priority_updates_total: state.priority_updates_total,
            priority_updates_stale_total: state.priority_updates_stale_total,
            obs_dim: state.obs_dim,
            snapshots_total: self.snapshot_stats.snapshots_total.load(Ordering::Relaxed),
            snapshot_failures_total: self.snapshot_stats.failures_total.load(Ordering::Relaxed),
            last_snapshot_s: f64::from_bits(self.snapshot_stats.last_seconds_bits.load(Ordering::Relaxed)),
            last_snapshot_bytes: self.snapshot_stats.last_bytes.load(Ordering::Relaxed),
            restored_rows: self.snapshot_stats.restored_rows.load(Ordering::Relaxed),
            actors,
        }
    }
}
