//! Replay snapshots: prints `BENCH <name> <value>` lines.
//!
//! A store of the default run's size (`configs/default.toml`: `replay.capacity`, and the
//! observation size of its `[laser]` and `[observation]`) is filled with synthetic valid records,
//! then:
//! - `snapshot_write_idle_s`, `snapshot_bytes`, `snapshot_write_mb_per_s`: one snapshot of the
//!   full store with nothing else running;
//! - `insert_{baseline,during_snapshot}_records_per_s` (slices of 64, one thread) and
//!   `sample_{baseline,during_snapshot}_batches_per_s` (batches of 256, another thread), over a
//!   window without a snapshot and over the time a snapshot is written (medians of
//!   [`REPEATS`] pairs, in the same run), with the `..._during_over_baseline_ratio`s;
//!   `insert_max_latency_{baseline,during_snapshot}_ms`: the longest single insert call;
//!   `snapshot_write_under_load_s`;
//! - `restore_s`, `restore_rows_per_s`: reading, checking and installing the newest snapshot.
//!
//! Run: `cargo bench -p replay --bench snapshot_bench`. `REPLAY_SNAPSHOT_BENCH_CAPACITY=200000`
//! (or a first argument) sizes the store for a quick run. Files go to a temp dir, removed at the
//! end.

use benchkit::{fixed, median, print};
use proto::records::{Transition, FLAG_TERMINAL};
use proto::runfile::RunFile;
use replay::snapshot;
use replay::store::{ReplayStore, SampleOutcome};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const SLICE: usize = 64;
const BATCH: u32 = 256;
const REPEATS: usize = 3;

fn record(i: u64, obs_dim: usize) -> Transition {
    let mut t = Transition::zeroed();
    t.sequence = i;
    t.episode_id = i / 500;
    t.step_index = (i % 500) as u32 + 1;
    t.obs_dim = obs_dim as u32;
    t.flags = if i.is_multiple_of(500) { FLAG_TERMINAL } else { 0 };
    t.reward = (i % 13) as f32 * 0.1;
    t.action = [0.1, -0.2];
    for j in 0..obs_dim {
        t.obs[j] = (i % 97) as f32 * 0.01 + j as f32;
        t.next_obs[j] = (i % 89) as f32 * 0.01 + j as f32;
    }
    t
}

fn insert_slice(store: &ReplayStore, slice: &mut [Transition], next: &mut u64) {
    for (k, r) in slice.iter_mut().enumerate() {
        r.sequence = *next + k as u64;
    }
    store.insert(slice);
    *next += slice.len() as u64;
}

/// Rates of an inserter and a sampler thread over the time `work` takes.
struct Window<R> {
    result: R,
    seconds: f64,
    inserts_per_s: f64,
    batches_per_s: f64,
    insert_max_ms: f64,
}

fn under_load<R>(store: &Arc<ReplayStore>, obs_dim: usize, work: impl FnOnce() -> R) -> Window<R> {
    let stop = Arc::new(AtomicBool::new(false));
    let measuring = Arc::new(AtomicBool::new(false));
    let max_ns = Arc::new(AtomicU64::new(0));
    let inserter = {
        let (store, stop, measuring, max_ns) = (store.clone(), stop.clone(), measuring.clone(), max_ns.clone());
        std::thread::spawn(move || {
            let mut slice: Vec<Transition> = (0..SLICE as u64).map(|i| record(i, obs_dim)).collect();
            let mut next = store.inserts_total();
            while !stop.load(Ordering::Relaxed) {
                let t = Instant::now();
                insert_slice(&store, &mut slice, &mut next);
                if measuring.load(Ordering::Relaxed) {
                    max_ns.fetch_max(t.elapsed().as_nanos() as u64, Ordering::Relaxed);
                }
            }
        })
    };
    let sampler = {
        let (store, stop) = (store.clone(), stop.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let SampleOutcome::Batch(_) = store.sample(BATCH, Duration::from_secs(1)) else { panic!("no batch") };
            }
        })
    };
    std::thread::sleep(Duration::from_millis(300)); // both running
    let (i0, b0) = (store.inserts_total(), store.summary().batches_total);
    measuring.store(true, Ordering::Relaxed);
    let start = Instant::now();
    let result = work();
    let seconds = start.elapsed().as_secs_f64();
    let (i1, b1) = (store.inserts_total(), store.summary().batches_total);
    stop.store(true, Ordering::Relaxed);
    inserter.join().expect("inserter");
    sampler.join().expect("sampler");
    Window {
        result,
        seconds,
        inserts_per_s: (i1 - i0) as f64 / seconds,
        batches_per_s: (b1 - b0) as f64 / seconds,
        insert_max_ms: max_ns.load(Ordering::Relaxed) as f64 / 1e6,
    }
}

fn main() {
    let config_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/default.toml");
    let file = RunFile::load(&config_path, &[]).expect("configs/default.toml loads");
    let config = replay::ReplayConfig::from_run_file(&file, None).expect("configs/default.toml is valid");
    let mut section = config.replay.clone();
    let size = std::env::args()
        .nth(1)
        .filter(|a| !a.starts_with('-'))
        .or_else(|| std::env::var("REPLAY_SNAPSHOT_BENCH_CAPACITY").ok())
        .map(|s| s.parse::<u64>().expect("a capacity"));
    if let Some(size) = size {
        section.capacity = size.max(1_000);
    }
    // Sampling is never held by the rate limiter here.
    section.samples_per_insert = 10_000.0;
    section.samples_per_insert_tolerance = 1e12;
    section.sample_min_size = 1_000;
    let obs_dim = config.obs_dim as usize;
    let capacity = section.capacity;
    println!(
        "INFO  capacity {capacity} rows, obs_dim {obs_dim} (configs/default.toml), row {} bytes",
        snapshot::row_bytes(config.obs_dim)
    );

    let dir = std::env::temp_dir().join(format!("replay-snapshot-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = Arc::new(ReplayStore::new(&section, config.obs_dim, 1, 16));
    let fill = Instant::now();
    let mut slice: Vec<Transition> = (0..SLICE as u64).map(|i| record(i, obs_dim)).collect();
    let mut next = 0u64;
    while next < capacity {
        insert_slice(&store, &mut slice, &mut next);
    }
    println!("INFO  filled {} rows in {:.1} s", store.len(), fill.elapsed().as_secs_f64());

    // (a) One snapshot of the full store, nothing else running.
    let idle = snapshot::write(&store, &dir, 2, &|| false).expect("snapshot").expect("not cancelled");
    print("snapshot_rows", idle.rows);
    print("snapshot_bytes", idle.bytes);
    print("snapshot_write_idle_s", fixed(idle.seconds, 3));
    print("snapshot_write_mb_per_s", fixed(idle.bytes as f64 / 1e6 / idle.seconds, 0));

    // (b) Inserts and samples from other threads, without and during a snapshot, pairwise.
    let window = Duration::from_secs_f64(idle.seconds.max(2.0));
    let mut rows: Vec<[f64; 7]> = Vec::new();
    for _ in 0..REPEATS {
        let base = under_load(&store, obs_dim, || std::thread::sleep(window));
        let during = under_load(&store, obs_dim, || {
            snapshot::write(&store, &dir, 2, &|| false).expect("snapshot").expect("not cancelled")
        });
        rows.push([
            base.inserts_per_s,
            during.inserts_per_s,
            base.batches_per_s,
            during.batches_per_s,
            base.insert_max_ms,
            during.insert_max_ms,
            during.result.seconds.max(during.seconds),
        ]);
    }
    let column = |i: usize| median(rows.iter().map(|r| r[i]).collect());
    let ratio = |a: usize, b: usize| median(rows.iter().map(|r| r[a] / r[b]).collect());
    print("insert_baseline_records_per_s", fixed(column(0), 0));
    print("insert_during_snapshot_records_per_s", fixed(column(1), 0));
    print("insert_during_over_baseline_ratio", fixed(ratio(1, 0), 2));
    print("sample_baseline_batches_per_s", fixed(column(2), 0));
    print("sample_during_snapshot_batches_per_s", fixed(column(3), 0));
    print("sample_during_over_baseline_ratio", fixed(ratio(3, 2), 2));
    print("insert_max_latency_baseline_ms", fixed(column(4), 2));
    print("insert_max_latency_during_snapshot_ms", fixed(column(5), 2));
    print("snapshot_write_under_load_s", fixed(column(6), 3));

    // (c) Restore the newest into a fresh store.
    drop(store);
    let restored = ReplayStore::new(&section, config.obs_dim, 1, 16);
    let r = snapshot::restore_newest(&restored, &dir).expect("restore").expect("a snapshot");
    assert_eq!(restored.len() as u64, capacity.min(r.rows));
    print("restore_s", fixed(r.seconds, 3));
    print("restore_rows_per_s", fixed(r.rows as f64 / r.seconds, 0));
    let _ = std::fs::remove_dir_all(&dir);
}
