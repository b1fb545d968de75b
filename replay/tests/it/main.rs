//! The replay crate's one integration-test binary: the ring, the rate limiter, the in-process
//! server over iceoryx2 and gRPC, and the binary's CLI and signal handling.
//!
//! Hermetic: every test has its own iceoryx2 service prefix (`replay-test-<pid>-<n>`) and its own
//! loopback port (bound to port 0).

use iceoryx2::prelude::*;
use proto::records::{EpisodeSummary, Transition, END_BUMPED, END_EXPLORED, FLAG_TERMINAL, LAYOUT_VERSION};
use proto::sections::{ReplaySection, RunSection};
use proto::services::{self, Limits};
use proto::v1;
use replay::store::{PriorityError, RateLimiter, ReplayStore, Ring, SampleOutcome, WaitOutcome};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

mod snapshot;

static NEXT: AtomicU32 = AtomicU32::new(0);

fn unique_prefix() -> String {
    format!("replay-test-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::SeqCst))
}

fn temp_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("{name}-{}-{}", std::process::id(), NEXT.fetch_add(1, Ordering::SeqCst)));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const OBS_DIM: usize = 50;

/// Record `i` of the test stream: every value derived from `i`, so a sampled row names its source.
fn record(i: u64, actor_id: u32) -> Transition {
    let mut t = Transition::zeroed();
    t.actor_id = actor_id;
    t.env_id = (i % 4) as u32;
    t.step_index = i as u32 + 1;
    t.episode_id = i / 10;
    t.sequence = i;
    t.policy_version = i / 7;
    t.obs_dim = OBS_DIM as u32;
    t.flags = if i.is_multiple_of(5) { FLAG_TERMINAL } else { 0 };
    t.reward = i as f32 * 0.5;
    t.action = [i as f32, -(i as f32)];
    for j in 0..OBS_DIM {
        t.obs[j] = i as f32 + j as f32 * 0.001;
        t.next_obs[j] = i as f32 + 1.0 + j as f32 * 0.001;
    }
    t
}

fn small_replay() -> ReplaySection {
    ReplaySection {
        capacity: 1_000,
        sample_min_size: 10,
        samples_per_insert: 16.0,
        samples_per_insert_tolerance: 1_000.0,
        rate_limit_timeout_ms: 50,
        prefetch_max: 4,
        subscriber_buffer: 64,
        slice_len_max: 64,
        episode_queue_max: 100,
        wait_timeout_ms: 20,
        metrics_address: String::new(),
        ..ReplaySection::default()
    }
}

// ---------------------------------------------------------------------------------------------
// Ring

/// Pushes `items` (in slices of `slice`) into a ring of `capacity` and checks length and order
/// against a model after every slice.
fn check_ring(capacity: usize, items: usize, slice: usize) {
    let mut ring = Ring::with_capacity(capacity);
    let mut model: Vec<u32> = Vec::new();
    let all: Vec<u32> = (0..items as u32).collect();
    for chunk in all.chunks(slice.max(1)) {
        if slice == 1 {
            ring.push(chunk[0]);
        } else {
            ring.extend_from_slice(chunk);
        }
        model.extend_from_slice(chunk);
        let keep = model.len().saturating_sub(capacity);
        let expected: Vec<u32> = model[keep..].to_vec();
        assert!(ring.len() <= capacity, "len {} > capacity {capacity}", ring.len());
        assert_eq!(ring.len(), expected.len());
        let got: Vec<u32> = ring.iter_oldest_first().copied().collect();
        assert_eq!(got, expected, "capacity {capacity} items {items} slice {slice}");
    }
    assert_eq!(ring.capacity(), capacity);
}

#[test]
fn ring_never_exceeds_capacity_and_overwrites_oldest_first() {
    for (capacity, items, slice) in
        [(1, 5, 1), (3, 5, 1), (3, 10, 2), (4, 4, 4), (5, 23, 3), (7, 100, 64), (64, 1000, 64), (10, 9, 1), (8, 50, 9)]
    {
        check_ring(capacity, items, slice);
    }
    let mut ring = Ring::with_capacity(3);
    for i in 1..=5u32 {
        ring.push(i);
    }
    assert_eq!(ring.iter_oldest_first().copied().collect::<Vec<_>>(), vec![3, 4, 5]);
}

#[test]
fn a_resident_ring_holds_what_it_held_and_fills_the_same() {
    let mut ring = Ring::with_capacity(4);
    ring.push(7u32);
    ring.make_resident();
    assert_eq!((ring.len(), ring.capacity()), (1, 4), "making it resident adds no item");
    for i in 8..=12u32 {
        ring.push(i);
    }
    assert_eq!(ring.iter_oldest_first().copied().collect::<Vec<_>>(), vec![9, 10, 11, 12]);
    ring.make_resident(); // full: nothing left to touch
    assert_eq!(ring.len(), 4);
}

// ---------------------------------------------------------------------------------------------
// Rate limiter

#[test]
fn rate_limiter_follows_the_sample_to_insert_formula() {
    let limiter = RateLimiter { samples_per_insert: 2.0, tolerance: 10.0, min_size: 5 };
    // (size, inserts_total, samples_total, n, allowed)
    for (size, inserts, samples, n, allowed) in [
        (4, 4, 0, 1, false),   // below the min size
        (5, 5, 0, 20, true),   // 0 + 20 <= 5 * 2 + 10
        (5, 5, 0, 21, false),  // 21 > 20
        (5, 5, 10, 10, true),  // exactly at the bound
        (5, 5, 11, 10, false), // one over
        (100, 100, 200, 10, true),
        (100, 100, 201, 10, false),
    ] {
        assert_eq!(
            limiter.allows(size, inserts, samples, n),
            allowed,
            "size {size} inserts {inserts} samples {samples} n {n}"
        );
    }
    let zero = RateLimiter { samples_per_insert: 0.0, tolerance: 3.0, min_size: 1 };
    assert!(zero.allows(10, 10, 0, 3));
    assert!(!zero.allows(10, 1_000, 1, 3));
}

#[test]
fn the_insert_gate_holds_the_actors_once_rows_run_ahead_of_the_samples() {
    let limiter = RateLimiter { samples_per_insert: 2.0, tolerance: 10.0, min_size: 5 };
    // min_size + (samples + tolerance) / ratio, rounded down.
    assert_eq!(limiter.inserts_allowed(0), 10);
    assert_eq!(limiter.inserts_allowed(11), 15);
    assert_eq!(limiter.inserts_allowed(1_000), 510);
    let zero = RateLimiter { samples_per_insert: 0.0, tolerance: 3.0, min_size: 1 };
    assert_eq!(zero.inserts_allowed(0), u64::MAX, "no ratio, no gate");

    // The store's gate: open below the allowance, closed at it, open again once a batch is drawn.
    let mut section = small_replay();
    section.sample_min_size = 5;
    section.samples_per_insert = 2.0;
    section.samples_per_insert_tolerance = 10.0;
    let store = ReplayStore::new(&section, OBS_DIM as u32, 7, 4);
    let slice: Vec<Transition> = (0..9).map(|i| record(i, 0)).collect();
    store.insert(&slice);
    let gate = store.gate();
    assert_eq!((gate.inserts_total, gate.inserts_allowed, gate.holds()), (9, 10, false));
    store.insert(&[record(9, 0)]);
    assert!(store.gate().holds(), "10 rows of 10 allowed: {:?}", store.gate());
    let SampleOutcome::Batch(_) = store.sample(4, Duration::from_millis(10)) else { panic!("a batch") };
    let gate = store.gate();
    assert_eq!((gate.inserts_allowed, gate.holds()), (12, false), "4 samples allow 2 more rows");
    let mut stale = gate;
    stale.layout_version += 1;
    assert!(!stale.holds(), "a gate of another layout never holds");
}

#[test]
fn rate_limited_wait_times_out_wakes_on_insert_and_stops_on_shutdown() {
    let mut section = small_replay();
    section.sample_min_size = 100;
    section.samples_per_insert = 1.0;
    section.samples_per_insert_tolerance = 1.0;
    let store = Arc::new(ReplayStore::new(&section, OBS_DIM as u32, 7, 4));
    // Empty: below min size, the bounded wait returns after its timeout.
    assert_eq!(store.wait_until_allowed(1, Duration::from_millis(30)), WaitOutcome::TimedOut);
    assert!(store.stats().rate_limit_wait_s_total > 0.0);

    // An insert from another thread wakes the waiter (the timeout is only a bound).
    let inserter = {
        let store = store.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            let records: Vec<Transition> = (0..100).map(|i| record(i, 0)).collect();
            store.insert(&records)
        })
    };
    assert_eq!(store.wait_until_allowed(1, Duration::from_secs(30)), WaitOutcome::Ready);
    assert_eq!(inserter.join().unwrap().accepted, 100);

    // 100 inserts x 1 + 1 allows 101 samples.
    assert!(matches!(store.sample(101, Duration::from_millis(10)), replay::store::SampleOutcome::Batch(_)));
    assert!(matches!(store.sample(1, Duration::from_millis(10)), replay::store::SampleOutcome::TimedOut));
    assert_eq!(store.stats().samples_total, 101);

    store.shutdown();
    assert_eq!(store.wait_until_allowed(1, Duration::from_secs(30)), WaitOutcome::Shutdown);
}

#[test]
fn store_counts_rejects_and_tracks_actors() {
    let store = ReplayStore::new(&small_replay(), OBS_DIM as u32, 1, 4);
    let mut records: Vec<Transition> = (0..10).map(|i| record(i, 3)).collect();
    records[2].obs[7] = f32::NAN;
    records[4].layout_version = LAYOUT_VERSION + 1;
    records[6].obs_dim = 20; // another obs_dim than the stored records
    records.push(record(12, 3)); // sequence gap (10, 11 missing)
    let count = store.insert(&records);
    assert_eq!(count.accepted, 8);
    assert_eq!(count.rejected_layout, 1);
    assert_eq!(count.rejected_other, 2);
    let stats = store.stats();
    assert_eq!(stats.inserts_total, 8);
    assert_eq!(stats.size, 8);
    assert_eq!(stats.rejected_layout_total, 1);
    assert_eq!(stats.rejected_non_finite_total, 2);
    assert_eq!(stats.actors.len(), 1);
    assert_eq!(stats.actors[0].actor_id, 3);
    assert_eq!(stats.actors[0].transitions, 8);
    assert_eq!(stats.actors[0].last_sequence, 12);
    assert_eq!(stats.actors[0].max_policy_version, 12 / 7);
    let summary = store.summary();
    assert_eq!(summary.rejected_obs_dim_total, 1);
    assert!(summary.sequence_gaps_total >= 1);
    // Sequence numbers never stored: the three refused records and the two missing ones.
    assert_eq!(summary.transitions_lost_total, 5);
    assert_eq!(summary.actor_restarts_total, 0);
}

fn draw(store: &ReplayStore, n: u32) -> v1::SampleBatch {
    match store.sample(n, Duration::from_secs(1)) {
        SampleOutcome::Batch(batch) => *batch,
        other => panic!("no batch: {other:?}"),
    }
}

/// The record index each row of `batch` came from (its reward names it).
fn sources(batch: &v1::SampleBatch) -> Vec<u64> {
    f32s(&batch.reward).iter().map(|&r| (r * 2.0) as u64).collect()
}

#[test]
fn prioritized_store_draws_by_td_error_weights_the_rows_and_skips_stale_keys() {
    let uniform = ReplayStore::new(&small_replay(), OBS_DIM as u32, 1, 4);
    uniform.insert(&(0..20).map(|i| record(i, 1)).collect::<Vec<_>>());
    let batch = draw(&uniform, 8);
    assert!(batch.key.is_empty() && batch.weight.is_empty(), "uniform batches carry no keys or weights");
    assert_eq!(uniform.update_priorities(&[1], &[1.0]), Err(PriorityError::Uniform));

    let replay =
        ReplaySection { priority_exponent: 1.0, importance_exponent: 0.5, priority_epsilon: 1e-3, ..small_replay() };
    let store = ReplayStore::new(&replay, OBS_DIM as u32, 1, 4);
    store.insert(&(0..100).map(|i| record(i, 1)).collect::<Vec<_>>());
    // New transitions share the largest priority so far: equal weights, keys = insert index.
    let batch = draw(&store, 100);
    assert_eq!(batch.key, sources(&batch));
    assert!(f32s(&batch.weight).iter().all(|&w| w == 1.0), "{:?}", f32s(&batch.weight));

    // Record 7 gets |td| 99, the others 1: leaves 99.001 against 99 x 1.001, so P(7) = 0.4998.
    let keys: Vec<u64> = (0..100).collect();
    let td: Vec<f32> = keys.iter().map(|&k| if k == 7 { 99.0 } else { 1.0 }).collect();
    let count = store.update_priorities(&keys, &td).unwrap();
    assert_eq!((count.applied, count.stale), (100, 0));
    let (mut sevens, mut rows) = (0, 0);
    for _ in 0..10 {
        let batch = draw(&store, 100);
        let weight = f32s(&batch.weight);
        assert_eq!(batch.key, sources(&batch));
        for (&source, &w) in sources(&batch).iter().zip(&weight) {
            rows += 1;
            if source == 7 {
                sevens += 1;
                // (N P)^-0.5 over the batch's largest (an other row's): sqrt(1.001 / 99.001).
                assert!((w as f64 - (1.001f64 / 99.001).sqrt()).abs() < 1e-5, "weight {w}");
            } else {
                assert_eq!(w, 1.0);
            }
        }
    }
    // Stratified draws: one in each hundredth of the total, so 49-51 of every 100 rows.
    assert!((480..=520).contains(&sevens), "{sevens} of {rows} rows from record 7, expected about half");

    // 1,000 more inserts wrap the ring: keys 0..100 are overwritten, new keys name new records.
    for chunk in (100..1100).collect::<Vec<u64>>().chunks(50) {
        store.insert(&chunk.iter().map(|&i| record(i, 1)).collect::<Vec<_>>());
    }
    let batch = draw(&store, 64);
    assert_eq!(batch.key, sources(&batch));
    assert!(batch.key.iter().all(|&k| (100..1100).contains(&k)), "{:?}", batch.key);
    let count = store.update_priorities(&[50, 1099, 5000], &[3.0, f32::NAN, 1.0]).unwrap();
    assert_eq!((count.applied, count.stale), (1, 2), "50 was overwritten, 5000 never stored");
    let summary = store.summary();
    assert_eq!((summary.priority_updates_total, summary.priority_updates_stale_total), (101, 2));
    assert_eq!(store.update_priorities(&[1, 2], &[1.0]), Err(PriorityError::Lengths { keys: 2, td: 1 }));
    let too_many = proto::PRIORITY_UPDATE_KEYS_MAX + 1;
    assert_eq!(
        store.update_priorities(&vec![0; too_many], &vec![0.0; too_many]),
        Err(PriorityError::TooMany { keys: too_many, max: proto::PRIORITY_UPDATE_KEYS_MAX })
    );
}

#[test]
fn store_obs_dim_comes_from_the_run_file_and_other_sizes_are_refused() {
    use proto::runfile::RunFile;
    let sets = |s: &[&str]| s.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let file = RunFile::parse("[laser]\nbeams = 30\n", "run.toml", &sets(&["observation.frontier=false"])).unwrap();
    let config = replay::ReplayConfig::from_run_file(&file, None).unwrap();
    assert_eq!(config.obs_dim, 30, "30 beams, no frontier features, no previous command (the default)");
    assert!(!config.fresh);
    let file = RunFile::parse("[laser]\nbeams = 30\n", "run.toml", &sets(&["observation.frontier=true"])).unwrap();
    assert_eq!(replay::ReplayConfig::from_run_file(&file, None).unwrap().obs_dim, config.obs_dim + 3);
    let bad = RunFile::parse("[laser]\nbeams = 0\n", "run.toml", &[]).unwrap();
    let error = replay::ReplayConfig::from_run_file(&bad, None).unwrap_err().to_string();
    assert!(error.starts_with("run.toml: laser.beams"), "{error}");

    // The very first slice may not set another size: the store's is fixed at creation.
    let store = ReplayStore::new(&small_replay(), OBS_DIM as u32, 1, 4);
    let mut other: Vec<Transition> = (0..5).map(|i| record(i, 0)).collect();
    for r in &mut other {
        r.obs_dim = 20;
    }
    let count = store.insert(&other);
    assert_eq!((count.accepted, count.rejected_other), (0, 5));
    assert_eq!(store.summary().rejected_obs_dim_total, 5);
    assert_eq!(store.insert(&[record(9, 0)]).accepted, 1);
    assert_eq!(store.summary().obs_dim, OBS_DIM as u32);
}

#[test]
fn store_counts_lost_transitions_and_actor_restarts() {
    let store = ReplayStore::new(&small_replay(), OBS_DIM as u32, 1, 4);
    let sequence = |s: &[u64], actor: u32| s.iter().map(|&i| record(i, actor)).collect::<Vec<_>>();
    store.insert(&sequence(&[0, 1, 2, 6, 7], 0)); // 3, 4, 5 overwritten in shared memory
    store.insert(&sequence(&[4, 5, 6], 1)); // joined late: nothing counted as lost
    store.insert(&sequence(&[0, 1], 0)); // actor 0 restarted
    store.insert(&sequence(&[3, 4], 0)); // and lost 2 of its new sequence
    let summary = store.summary();
    assert_eq!(summary.transitions_lost_total, 3 + 1);
    assert_eq!(summary.actor_restarts_total, 1);
    assert_eq!(summary.inserts_total, 12);
}

// ---------------------------------------------------------------------------------------------
// The server in-process: iceoryx2 in, gRPC out

struct Server {
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<replay::store::ReplaySummary, replay::ReplayError>>>,
    address: std::net::SocketAddr,
}

impl Server {
    async fn start(prefix: &str, run_dir: PathBuf) -> Self {
        Self::start_with(prefix, run_dir, false).await
    }

    /// With `fresh`: as the binary's `--fresh`.
    async fn start_with(prefix: &str, run_dir: PathBuf, fresh: bool) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap();
        let run = RunSection {
            service_prefix: prefix.into(),
            actors_max: 4,
            replay_addresses: vec![address.to_string()],
            seed: 11,
            ..RunSection::default()
        };
        let config = replay::ReplayConfig {
            run,
            replay: small_replay(),
            run_dir: Some(run_dir),
            obs_dim: OBS_DIM as u32,
            fresh,
            transport: proto::auth::Transport::default(),
        };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(replay::serve(config, listener, async move {
            let _ = stopped.await;
        }));
        Self { stop: Some(stop), task: Some(task), address }
    }

    async fn client(&self) -> v1::replay_client::ReplayClient<tonic::transport::Channel> {
        // The server binds before `serve` is spawned; connecting may still race its start.
        for _ in 0..100 {
            if let Ok(client) = v1::replay_client::ReplayClient::connect(format!("http://{}", self.address)).await {
                return client.max_decoding_message_size(64 << 20);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!("replay server at {} did not accept connections", self.address);
    }

    async fn stop(mut self) -> replay::store::ReplaySummary {
        let _ = self.stop.take().unwrap().send(());
        self.task.take().unwrap().await.unwrap().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // On a failed test: still stop the receive thread and the server.
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// Polls Stats until `done` holds (bounded: 200 polls of 25 ms; a bound, not a timing assert).
async fn stats_until(
    client: &mut v1::replay_client::ReplayClient<tonic::transport::Channel>,
    done: impl Fn(&v1::ReplayStats) -> bool,
) -> v1::ReplayStats {
    let mut last = None;
    for _ in 0..200 {
        let stats = client.stats(v1::StatsRequest {}).await.unwrap().into_inner();
        if done(&stats) {
            return stats;
        }
        last = Some(stats);
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("stats never reached the expected state: {last:?}");
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

/// Every row of `batch` equals the published record its reward names.
/// (`stored`: the records 0..stored were in replay when the batch was drawn.)
fn check_batch_rows(batch: &v1::SampleBatch, batch_size: u32, stored: u64) {
    assert_eq!(batch.count, batch_size);
    assert_eq!(batch.obs_dim as usize, OBS_DIM);
    assert_eq!(batch.action_dim, 2);
    let n = batch.count as usize;
    let obs = f32s(&batch.obs);
    let next_obs = f32s(&batch.next_obs);
    let action = f32s(&batch.action);
    let reward = f32s(&batch.reward);
    assert_eq!((obs.len(), next_obs.len(), action.len(), reward.len()), (n * OBS_DIM, n * OBS_DIM, n * 2, n));
    assert_eq!(batch.terminal.len(), n);
    assert_eq!(batch.policy_version.len(), n);
    for row in 0..n {
        let i = (reward[row] * 2.0) as u64;
        assert!(i < stored, "row {row} names record {i}, only {stored} stored");
        let expected = record(i, 1);
        assert_eq!(&obs[row * OBS_DIM..(row + 1) * OBS_DIM], &expected.obs[..OBS_DIM]);
        assert_eq!(&next_obs[row * OBS_DIM..(row + 1) * OBS_DIM], &expected.next_obs[..OBS_DIM]);
        assert_eq!(&action[row * 2..row * 2 + 2], &expected.action);
        assert_eq!(batch.terminal[row], u8::from(expected.is_terminal()));
        assert_eq!(batch.policy_version[row], expected.policy_version);
    }
}

fn episode(actor_id: u32, episode_id: u64, end_reason: u32) -> EpisodeSummary {
    EpisodeSummary {
        layout_version: LAYOUT_VERSION,
        actor_id,
        env_id: 1,
        end_reason,
        episode_id,
        policy_version: 3,
        episode_return: 12.5 + episode_id as f64,
        coverage: 0.75,
        distance_m: 8.0,
        steps: 42,
        reserved: 0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn server_stores_shared_memory_transitions_and_streams_batches() {
    let prefix = unique_prefix();
    let run_dir = temp_dir("replay-it");
    let server = Server::start(&prefix, run_dir.clone()).await;
    let mut client = server.client().await;

    // The test actor: a publisher of slices, an episode publisher and the wake notifier.
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>().unwrap();
    let limits = Limits { actors_max: 4, subscriber_buffer: 64 };
    let transitions = services::transitions(&node, &prefix, limits).unwrap();
    let publisher = transitions.publisher_builder().initial_max_slice_len(64).create().unwrap();
    let episodes = services::episodes(&node, &prefix, limits).unwrap();
    let episode_publisher = episodes.publisher_builder().create().unwrap();
    let notifier = services::wake(&node, &prefix, limits).unwrap().notifier_builder().create().unwrap();

    // Before any transition (below the min size): episodes reach the learner in empty batches.
    let batch_size = 8;
    let mut stream = client.sample(v1::SampleRequest { batch_size, prefetch: 2 }).await.unwrap().into_inner();
    for (id, reason) in [(1, END_EXPLORED), (2, END_BUMPED)] {
        episode_publisher.send_copy(episode(1, id, reason)).unwrap();
    }
    notifier.notify().unwrap();
    let first = tokio::time::timeout(Duration::from_secs(20), stream.message()).await.unwrap().unwrap().unwrap();
    assert_eq!(first.count, 0);
    let mut got: Vec<(u64, String)> = first.episodes.iter().map(|e| (e.episode_id, e.end_reason.clone())).collect();
    // The two may come in one batch or two.
    if got.len() < 2 {
        let second = tokio::time::timeout(Duration::from_secs(20), stream.message()).await.unwrap().unwrap().unwrap();
        got.extend(second.episodes.iter().map(|e| (e.episode_id, e.end_reason.clone())));
    }
    assert_eq!(got, vec![(1, "explored".to_string()), (2, "bumped".to_string())]);
    assert_eq!(first.episodes[0].episode_return, 13.5);
    assert_eq!(first.episodes[0].steps, 42);

    // 200 records in slices of up to 64, one send per slice, plus one NaN and one bad layout.
    let published = 200u64;
    let mut records: Vec<Transition> = (0..published).map(|i| record(i, 1)).collect();
    let mut nan = record(published, 1);
    nan.next_obs[3] = f32::NAN;
    let mut bad_layout = record(published + 1, 1);
    bad_layout.layout_version = LAYOUT_VERSION + 7;
    records.insert(50, nan);
    records.insert(120, bad_layout);
    for slice in records.chunks(64) {
        let sample = publisher.loan_slice_uninit(slice.len()).unwrap();
        let sample = sample.write_from_slice(slice);
        sample.send().unwrap();
        notifier.notify().unwrap();
    }
    let stats = stats_until(&mut client, |s| {
        s.inserts_total + s.rejected_layout_total + s.rejected_non_finite_total >= published + 2
    })
    .await;
    assert_eq!(stats.inserts_total, published);
    assert_eq!(stats.rejected_non_finite_total, 1);
    assert_eq!(stats.rejected_layout_total, 1);
    assert_eq!(stats.size, published);
    assert_eq!(stats.capacity, 1_000);
    assert_eq!(stats.episodes_total, 2);
    assert_eq!(stats.actors.len(), 1);
    assert_eq!(stats.actors[0].actor_id, 1);
    assert_eq!(stats.actors[0].transitions, published);
    assert_eq!(stats.actors[0].last_sequence, published - 1);
    assert_eq!(stats.actors[0].max_policy_version, (published - 1) / 7);

    // Full batches whose rows decode to the published values; a later episode rides along.
    let mut full_batches = 0;
    let mut late_episode_seen = false;
    // Bounded well above what can be in flight: besides the prefetched batches, HTTP/2 flow
    // control windows hold many small batches between the server and this reader.
    for n in 0..5_000 {
        if n == 3 {
            episode_publisher.send_copy(episode(1, 9, END_EXPLORED)).unwrap();
            notifier.notify().unwrap();
            // Queued before the batches drawn from now on (those in flight precede it).
            stats_until(&mut client, |s| s.episodes_total >= 3).await;
        }
        let batch = tokio::time::timeout(Duration::from_secs(20), stream.message()).await.unwrap().unwrap().unwrap();
        late_episode_seen |= batch.episodes.iter().any(|e| e.episode_id == 9);
        if batch.count > 0 {
            // Drawn while inserts may still arrive: rows come from what was stored by then.
            assert!(batch.inserts_total <= published);
            check_batch_rows(&batch, batch_size, batch.inserts_total);
            full_batches += 1;
        }
        if full_batches >= 5 && late_episode_seen {
            break;
        }
    }
    assert!(full_batches >= 5 && late_episode_seen, "batches {full_batches}, late episode {late_episode_seen}");

    // Shutdown ends the stream (with OK or a transport error; never hangs: bounded by 20 s).
    let stats = client.stats(v1::StatsRequest {}).await.unwrap().into_inner();
    assert!(stats.samples_total >= 5 * batch_size as u64);
    let summary = server.stop().await;
    let ended = tokio::time::timeout(Duration::from_secs(20), async {
        // Ends on Ok(None) (the stream closed) or an error (the connection closed).
        while let Ok(Some(_)) = stream.message().await {}
    })
    .await;
    assert!(ended.is_ok(), "the Sample stream did not end on shutdown");
    assert_eq!(summary.inserts_total, published);
    let text = std::fs::read_to_string(run_dir.join(replay::SUMMARY_FILE)).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["inserts_total"], published);
    assert_eq!(json["rejected_layout_total"], 1);
    assert_eq!(json["rejected_non_finite_total"], 1);
    assert_eq!(json["actors"][0]["actor_id"], 1);
    assert_eq!(json["actors"][0]["transitions"], published);
    let _ = std::fs::remove_dir_all(&run_dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grpc_insert_is_validated_and_counted() {
    let prefix = unique_prefix();
    let run_dir = temp_dir("replay-it-insert");
    let server = Server::start(&prefix, run_dir.clone()).await;
    let mut client = server.client().await;
    let mut records: Vec<Transition> = (0..100).map(|i| record(i, 2)).collect();
    records[10].reward = f32::INFINITY;
    records[11].layout_version = 0;
    let batches: Vec<v1::TransitionBatch> = records
        .chunks(30)
        .map(|c| v1::TransitionBatch {
            count: c.len() as u32,
            records: c.iter().flat_map(|r| r.as_bytes().iter().copied()).collect::<Vec<u8>>().into(),
        })
        .collect();
    let ack = client.insert(tokio_stream::iter(batches)).await.unwrap().into_inner();
    assert_eq!((ack.accepted, ack.rejected), (98, 2));
    let stats = client.stats(v1::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!((stats.inserts_total, stats.rejected_layout_total, stats.rejected_non_finite_total), (98, 1, 1));

    // A malformed batch and a bad batch size are refused.
    let bad = v1::TransitionBatch { count: 2, records: vec![0u8; 10].into() };
    let status = client.insert(tokio_stream::iter(vec![bad])).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    let status = client.sample(v1::SampleRequest { batch_size: 0, prefetch: 1 }).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    let status = client.sample(v1::SampleRequest { batch_size: 65_537, prefetch: 1 }).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    // Priorities for a uniform replay are refused, naming the setting.
    let update = v1::PriorityUpdate { key: vec![1], td_abs: vec![0.5] };
    let status = client.update_priorities(update).await.unwrap_err();
    assert_eq!(status.code(), tonic::Code::FailedPrecondition);
    assert!(status.message().contains("replay.priority_exponent"), "{}", status.message());
    let summary = server.stop().await;
    assert_eq!(summary.inserts_total, 98);
    let _ = std::fs::remove_dir_all(&run_dir);
}

// ---------------------------------------------------------------------------------------------
// The binary

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn binary_reports_a_bad_config_once_and_fails() {
    let dir = temp_dir("replay-it-config");
    let config = dir.join("run.toml");
    std::fs::write(&config, "[replay]\ncapacity = 10\n").unwrap();
    let output =
        std::process::Command::new(env!("CARGO_BIN_EXE_replay")).arg("--config").arg(&config).output().unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    let expected = format!("error: {}: replay.capacity: ", config.display());
    assert_eq!(stderr.matches("error:").count(), 1, "{stderr}");
    assert!(stderr.contains(&expected), "{stderr}");

    // An override is checked the same way.
    std::fs::write(&config, "").unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_replay"))
        .arg("--config")
        .arg(&config)
        .args(["--set", "replay.prefetch_max=0"])
        .output()
        .unwrap();
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("replay.prefetch_max"));
    let _ = std::fs::remove_dir_all(&dir);
}

struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn binary_stops_on_sigterm_and_writes_its_summary() {
    let dir = temp_dir("replay-it-bin");
    let config = dir.join("run.toml");
    std::fs::write(&config, "[replay]\ncapacity = 1000\nsample_min_size = 10\n").unwrap();
    let address = format!("127.0.0.1:{}", free_port());
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_replay"))
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&dir)
        .args(["--set", &format!("run.service_prefix={}", unique_prefix())])
        .args(["--set", &format!("run.replay_addresses=[\"{address}\"]")])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut child = Child(child);
    let mut client = None;
    for _ in 0..200 {
        if let Ok(c) = v1::replay_client::ReplayClient::connect(format!("http://{address}")).await {
            client = Some(c);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut client = client.expect("the replay binary did not start serving");
    let stats = client.stats(v1::StatsRequest {}).await.unwrap().into_inner();
    assert_eq!(stats.capacity, 1000);
    let status = std::process::Command::new("kill").args(["-TERM", &child.0.id().to_string()]).status().unwrap();
    assert!(status.success());
    let mut exit = None;
    for _ in 0..400 {
        if let Some(status) = child.0.try_wait().unwrap() {
            exit = Some(status);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let exit = exit.expect("the replay binary did not exit after SIGTERM");
    assert!(exit.success(), "exit status {exit:?}");
    let text = std::fs::read_to_string(dir.join(replay::SUMMARY_FILE)).unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(json["capacity"], 1000);
    let _ = std::fs::remove_dir_all(&dir);
}
