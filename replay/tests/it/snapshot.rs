//! Snapshots: round trips (uniform and prioritised), a copy taken under concurrent inserts,
//! corrupt / truncated / mismatched files, `.partial` cleanup, pruning, capacity changes and
//! `--fresh` through the in-process server. Every test has its own temp dir, removed at the end.

use super::{record, small_replay, temp_dir, unique_prefix, Server, OBS_DIM};
use proto::records::Transition;
use proto::sections::ReplaySection;
use proto::v1;
use replay::snapshot;
use replay::store::{ReplayStore, SampleOutcome};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

fn store(section: &ReplaySection, seed: u64) -> ReplayStore {
    ReplayStore::new(section, OBS_DIM as u32, seed, 4)
}

fn insert_range(store: &ReplayStore, range: std::ops::Range<u64>) {
    let records: Vec<Transition> = range.map(|i| record(i, 1)).collect();
    for slice in records.chunks(64) {
        assert_eq!(store.insert(slice).accepted, slice.len() as u64);
    }
}

/// Every row and leaf of the store, in slot order.
fn contents(store: &ReplayStore) -> (Vec<Transition>, Vec<f64>) {
    let (mut rows, mut leaves) = (Vec::new(), Vec::new());
    store.snapshot_chunk(0, store.len(), &mut rows, &mut leaves);
    (rows, leaves)
}

fn batch(store: &ReplayStore, n: u32) -> v1::SampleBatch {
    match store.sample(n, Duration::from_secs(1)) {
        SampleOutcome::Batch(b) => *b,
        other => panic!("no batch: {other:?}"),
    }
}

fn write(store: &ReplayStore, dir: &Path, kept: usize) -> snapshot::Written {
    snapshot::write(store, dir, kept, &|| false).unwrap().expect("not cancelled")
}

fn prioritized() -> ReplaySection {
    ReplaySection { priority_exponent: 0.6, importance_exponent: 0.4, ..small_replay() }
}

fn round_trip(section: ReplaySection) {
    let dir = temp_dir("replay-snap-trip");
    let original = store(&section, 5);
    insert_range(&original, 0..1500); // wraps the ring of 1,000
    if section.priority_exponent > 0.0 {
        let keys: Vec<u64> = (500..1500).step_by(3).collect();
        let td: Vec<f32> = keys.iter().map(|&k| (k % 17) as f32 * 0.3).collect();
        assert_eq!(original.update_priorities(&keys, &td).unwrap().applied, keys.len() as u64);
    }
    assert!(original.insert_episode(&super::episode(1, 0, proto::records::END_BUMPED)));
    let written = write(&original, &dir, 2);
    assert_eq!(written.rows, 1000);
    assert_eq!(written.inserts_total, 1500);
    assert_eq!(written.bytes, std::fs::metadata(&written.path).unwrap().len());
    assert_eq!(written.path.file_name().unwrap(), snapshot::file_name(1500).as_str());

    let restored = store(&section, 5);
    let r = snapshot::restore_newest(&restored, &dir).unwrap().expect("a snapshot");
    assert_eq!((r.rows, r.snapshot_rows, r.inserts_total), (1000, 1000, 1500));
    assert_eq!(contents(&restored), contents(&original), "rows and leaves");
    let (a, b) = (original.summary(), restored.summary());
    assert_eq!((b.size, b.inserts_total, b.episodes_total, b.restored_rows), (a.size, a.inserts_total, 1, 1000));
    // Queued episode summaries are not kept: drop the original's before comparing batches.
    assert_eq!(original.take_episodes().len(), 1);
    // Same seed, same contents: the same draws, keys and weights.
    for i in 0..5 {
        assert!(batch(&original, 64) == batch(&restored, 64), "batch {i} differs");
    }
    insert_range(&original, 1500..1600);
    insert_range(&restored, 1500..1600);
    assert!(batch(&original, 32) == batch(&restored, 32), "batch after inserts differs");
    assert_eq!(contents(&restored), contents(&original));

    // samples_total and batches_total go on where they were.
    let again = write(&original, &dir, 2);
    let third = store(&section, 5);
    snapshot::restore_newest(&third, &dir).unwrap().unwrap();
    let (a, c) = (original.summary(), third.summary());
    assert_eq!((c.samples_total, c.batches_total, c.inserts_total), (a.samples_total, a.batches_total, 1600));
    assert_eq!(again.inserts_total, 1600);
    assert_eq!(snapshot::list(&dir).unwrap().len(), 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn uniform_store_round_trips_rows_counters_and_draws() {
    round_trip(small_replay());
}

#[test]
fn prioritized_store_round_trips_rows_leaves_and_draws() {
    round_trip(prioritized());
}

#[test]
fn ring_not_full_round_trips_and_an_empty_store_too() {
    let dir = temp_dir("replay-snap-partial-ring");
    let empty = store(&small_replay(), 1);
    assert_eq!(write(&empty, &dir, 1).rows, 0);
    let restored = store(&small_replay(), 1);
    assert_eq!(snapshot::restore_newest(&restored, &dir).unwrap().unwrap().rows, 0);
    assert!(restored.is_empty());

    let original = store(&small_replay(), 1);
    insert_range(&original, 0..300);
    write(&original, &dir, 1);
    let restored = store(&small_replay(), 1);
    snapshot::restore_newest(&restored, &dir).unwrap().unwrap();
    assert_eq!(contents(&restored), contents(&original));
    assert_eq!(restored.inserts_total(), 300);
    assert_eq!(snapshot::list(&dir).unwrap().len(), 1, "snapshots_kept = 1");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rows_an_actor_published_while_replay_was_down_count_as_lost_after_a_restore() {
    let dir = temp_dir("snapshot-lost");
    let original = store(&small_replay(), 1);
    insert_range(&original, 0..100);
    // Actor 2 restarted before the snapshot: its newest process is at sequence 19, not 49.
    let actor_2: Vec<Transition> = (0..50).chain(0..20).map(|i| record(i, 2)).collect();
    assert_eq!(original.insert(&actor_2).accepted, 70);
    assert_eq!(original.summary().actor_restarts_total, 1);
    write(&original, &dir, 2);

    let restored = store(&small_replay(), 1);
    snapshot::restore_newest(&restored, &dir).unwrap().unwrap();
    // Actor 1 goes on at 130 (100..129 reached no replay), actor 2 at 20 (nothing missed), a new
    // actor 3 at 0.
    let rows: Vec<Transition> =
        (130..140).map(|i| record(i, 1)).chain((20..30).map(|i| record(i, 2))).chain([record(0, 3)]).collect();
    assert_eq!(restored.insert(&rows).accepted, 21);
    let s = restored.summary();
    assert_eq!((s.transitions_lost_total, s.sequence_gaps_total, s.actor_restarts_total), (30, 1, 0), "{s:?}");
    let last: Vec<(u32, u64, u64)> = s.actors.iter().map(|a| (a.actor_id, a.last_sequence, a.sequence_gaps)).collect();
    assert_eq!(last, vec![(1, 139, 1), (2, 29, 0), (3, 0, 0)]);

    // Without a snapshot the same rows are one gap for actor 1, its lost rows unknown.
    let fresh = store(&small_replay(), 1);
    fresh.insert(&rows);
    let s = fresh.summary();
    assert_eq!((s.transitions_lost_total, s.sequence_gaps_total), (0, 2), "{s:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The row a record of this test stream must be, from its own sequence number.
fn assert_whole(rows: &[Transition]) {
    for r in rows {
        assert_eq!(*r, record(r.sequence, 1), "a torn row");
    }
}

fn snapshot_under_inserts(section: ReplaySection) {
    let dir = temp_dir("replay-snap-busy");
    let section = ReplaySection { capacity: 50_000, ..section };
    let busy = Arc::new(store(&section, 3));
    insert_range(&busy, 0..60_000); // full before the copy starts
    let inserter = {
        let busy = busy.clone();
        std::thread::spawn(move || {
            // Several wraps while the snapshot is written.
            let mut next = 60_000u64;
            for _ in 0..3_000 {
                insert_range(&busy, next..next + 64);
                next += 64;
            }
            next
        })
    };
    let sampler = {
        let busy = busy.clone();
        std::thread::spawn(move || {
            for _ in 0..200 {
                batch(&busy, 256);
            }
        })
    };
    let written = write(&busy, &dir, 2);
    let inserted = inserter.join().unwrap();
    sampler.join().unwrap();
    assert!(written.inserts_total >= 60_000 && written.inserts_total <= inserted);
    let state = snapshot::read(&written.path, OBS_DIM as u32, 50_000).unwrap();
    assert_eq!(state.ring.len(), 50_000);
    let rows: Vec<Transition> = state.ring.iter_oldest_first().copied().collect();
    assert_whole(&rows);
    if section.priority_exponent > 0.0 {
        let leaves = state.leaves.expect("leaves");
        assert!(leaves.iter().all(|&v| v.is_finite() && v > 0.0));
    }
    // And it installs: the restored store samples.
    let restored = store(&section, 3);
    snapshot::restore_newest(&restored, &dir).unwrap().unwrap();
    assert_eq!(restored.inserts_total(), written.inserts_total);
    assert_whole(&contents(&restored).0);
    assert_eq!(batch(&restored, 16).count, 16);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_snapshot_taken_during_inserts_and_sampling_has_only_whole_rows() {
    snapshot_under_inserts(small_replay());
    snapshot_under_inserts(prioritized());
}

#[test]
fn a_snapshot_started_on_a_ring_that_is_not_full_leaves_later_rows_out() {
    let dir = temp_dir("replay-snap-busy-partial");
    let section = ReplaySection { capacity: 1_000_000, ..small_replay() };
    let busy = Arc::new(store(&section, 3));
    insert_range(&busy, 0..100_000);
    let inserter = {
        let busy = busy.clone();
        std::thread::spawn(move || insert_range(&busy, 100_000..200_000))
    };
    let written = write(&busy, &dir, 2);
    inserter.join().unwrap();
    let state = snapshot::read(&written.path, OBS_DIM as u32, 1_000_000).unwrap();
    let len = state.ring.len() as u64;
    assert!((100_000..=200_000).contains(&len));
    assert_eq!((written.inserts_total, state.counters.inserts_total), (len, len));
    let rows: Vec<Transition> = state.ring.iter_oldest_first().copied().collect();
    assert!(rows.iter().enumerate().all(|(i, r)| r.sequence == i as u64), "slot i holds insert i");
    assert_whole(&rows);
    let _ = std::fs::remove_dir_all(&dir);
}

fn one_snapshot(dir: &Path) -> std::path::PathBuf {
    let original = store(&small_replay(), 1);
    insert_range(&original, 0..1200);
    write(&original, dir, 2).path
}

#[test]
fn a_corrupt_byte_is_a_checksum_error_naming_the_file() {
    let dir = temp_dir("replay-snap-corrupt");
    let path = one_snapshot(&dir);
    let mut bytes = std::fs::read(&path).unwrap();
    // The low mantissa byte of row 10's first obs value: still a valid row, only the checksum sees it.
    let offset = snapshot::HEADER_BYTES as usize + 10 * snapshot::row_bytes(OBS_DIM as u32) + 64;
    bytes[offset] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let error = snapshot::restore_newest(&store(&small_replay(), 1), &dir).unwrap_err().to_string();
    assert!(error.contains(&path.display().to_string()), "{error}");
    assert!(error.contains("checksum mismatch"), "{error}");

    // A corrupt header field is reported as corruption too, not as a mismatch of configuration.
    bytes[offset] ^= 0x01;
    bytes[8 + 4 + 4] ^= 0x01; // obs_dim
    std::fs::write(&path, &bytes).unwrap();
    let error = snapshot::restore_newest(&store(&small_replay(), 1), &dir).unwrap_err().to_string();
    assert!(error.contains("checksum mismatch") && error.contains("obs_dim"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_truncated_file_is_a_clear_error() {
    let dir = temp_dir("replay-snap-truncated");
    let path = one_snapshot(&dir);
    let size = std::fs::metadata(&path).unwrap().len();
    for cut in [size - 1, size / 2, 20] {
        let file = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        file.set_len(cut).unwrap();
        drop(file);
        let error = snapshot::restore_newest(&store(&small_replay(), 1), &dir).unwrap_err().to_string();
        assert!(error.contains(&path.display().to_string()) && error.contains("truncated"), "{error}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn another_obs_dim_is_refused() {
    let dir = temp_dir("replay-snap-obs-dim");
    let path = one_snapshot(&dir);
    let other = ReplayStore::new(&small_replay(), 40, 1, 4);
    let error = snapshot::restore_newest(&other, &dir).unwrap_err().to_string();
    assert!(error.contains(&path.display().to_string()), "{error}");
    assert!(error.contains(&format!("obs_dim {OBS_DIM}")) && error.contains("observation size is 40"), "{error}");
    assert!(other.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn another_capacity_keeps_the_newest_rows_or_is_refused() {
    let dir = temp_dir("replay-snap-capacity");
    one_snapshot(&dir); // 1,200 inserted into 1,000
    let smaller = store(&ReplaySection { capacity: 300, sample_min_size: 10, ..small_replay() }, 1);
    let r = snapshot::restore_newest(&smaller, &dir).unwrap().unwrap();
    assert_eq!((r.rows, r.snapshot_rows, r.inserts_total), (300, 1000, 1200));
    let rows = contents(&smaller).0;
    // Insert k sits in slot k % 300: the newest 300 are 900..1200.
    assert!(rows.iter().enumerate().all(|(slot, r)| r.sequence % 300 == slot as u64 && r.sequence >= 900));
    // It goes on inserting at the right slot.
    insert_range(&smaller, 1200..1201);
    assert_eq!(contents(&smaller).0[0].sequence, 1200);

    let larger = store(&ReplaySection { capacity: 5_000, ..small_replay() }, 1);
    let error = snapshot::restore_newest(&larger, &dir).unwrap_err().to_string();
    assert!(error.contains("replay.capacity is 5000") && error.contains("at most 1000"), "{error}");

    // A ring that was not full goes into a larger one.
    let _ = std::fs::remove_dir_all(&dir);
    let dir = temp_dir("replay-snap-capacity-grow");
    let original = store(&small_replay(), 1);
    insert_range(&original, 0..700);
    write(&original, &dir, 1);
    let larger = store(&ReplaySection { capacity: 5_000, ..small_replay() }, 1);
    assert_eq!(snapshot::restore_newest(&larger, &dir).unwrap().unwrap().rows, 700);
    assert_eq!(contents(&larger).0, contents(&original).0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_partial_file_is_removed_at_start_and_only_the_newest_kept_remain() {
    let dir = temp_dir("replay-snap-files");
    std::fs::write(dir.join("snapshot-0000000000000042.bin.partial"), b"half a file").unwrap();
    let fresh = store(&small_replay(), 1);
    assert_eq!(snapshot::restore_newest(&fresh, &dir).unwrap(), None, "a partial is no snapshot");
    assert!(!dir.join("snapshot-0000000000000042.bin.partial").exists());

    let original = store(&small_replay(), 1);
    for round in 0..5u64 {
        insert_range(&original, round * 100..(round + 1) * 100);
        write(&original, &dir, 2);
    }
    let names: Vec<String> =
        snapshot::list(&dir).unwrap().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(names, [snapshot::file_name(400), snapshot::file_name(500)]);
    let files = std::fs::read_dir(&dir).unwrap().count();
    assert_eq!(files, 2, "no .partial left behind");
    let restored = store(&small_replay(), 1);
    assert_eq!(snapshot::restore_newest(&restored, &dir).unwrap().unwrap().inserts_total, 500);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_cancelled_write_leaves_nothing() {
    let dir = temp_dir("replay-snap-cancel");
    let original = store(&ReplaySection { capacity: 20_000, ..small_replay() }, 1);
    insert_range(&original, 0..20_000);
    assert_eq!(snapshot::write(&original, &dir, 2, &|| true).unwrap(), None);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
    let _ = std::fs::remove_dir_all(&dir);
}

async fn size(server: &Server) -> u64 {
    server.client().await.stats(v1::StatsRequest {}).await.unwrap().into_inner().size
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serve_restores_refuses_a_corrupt_snapshot_and_fresh_starts_empty() {
    let run_dir = temp_dir("replay-snap-serve");
    let dir = run_dir.join(snapshot::DIR);
    std::fs::create_dir_all(&dir).unwrap();
    let path = one_snapshot(&dir);

    // Restored before serving; the final snapshot at shutdown is counted.
    let server = Server::start_with(&unique_prefix(), run_dir.clone(), false).await;
    assert_eq!(size(&server).await, 1000);
    let summary = server.stop().await;
    assert_eq!((summary.restored_rows, summary.inserts_total, summary.snapshots_total), (1000, 1200, 1));
    assert!(summary.last_snapshot_bytes > 0);

    // A corrupt newest snapshot: serve fails, naming the file and --fresh.
    let newest = snapshot::list(&dir).unwrap().pop().unwrap();
    let mut bytes = std::fs::read(&newest).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    std::fs::write(&newest, &bytes).unwrap();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let config = replay::ReplayConfig {
        run: proto::sections::RunSection { service_prefix: unique_prefix(), ..Default::default() },
        replay: small_replay(),
        run_dir: Some(run_dir.clone()),
        obs_dim: OBS_DIM as u32,
        fresh: false,
        transport: proto::auth::Transport::default(),
    };
    let error = replay::serve(config, listener, async {}).await.unwrap_err().to_string();
    assert!(error.contains(&newest.display().to_string()) && error.contains("--fresh"), "{error}");

    // --fresh: the snapshots are moved aside and replay starts empty.
    let server = Server::start_with(&unique_prefix(), run_dir.clone(), true).await;
    assert_eq!(size(&server).await, 0);
    let summary = server.stop().await;
    assert_eq!((summary.restored_rows, summary.inserts_total), (0, 0));
    let aside: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("fresh-"))
        .collect();
    assert_eq!(aside.len(), 1);
    assert!(aside[0].path().join(path.file_name().unwrap()).exists(), "the old snapshot was moved, not deleted");
    // What remains is the empty run's final snapshot.
    assert_eq!(snapshot::list(&dir).unwrap(), [dir.join(snapshot::file_name(0))]);
    let _ = std::fs::remove_dir_all(&run_dir);
}
