//! Replay throughput: prints `BENCH <name> <median>` lines.
//!
//! - `sample_grpc_transitions_per_s`: rows per second the Sample stream delivers to a gRPC client
//!   on loopback (batch 256, prefetch 4; target >= 1,000,000/s).
//! - `insert_store_direct_transitions_per_s`: the store alone (validation and copy, no transport).
//! - `insert_iceoryx2_transitions_per_s`: records per second from an in-process iceoryx2
//!   publisher (slices of 64, one notify per slice) into the store, end to end.
//! - `insert_grpc_transitions_per_s`: the same records over the gRPC Insert client stream on
//!   loopback (batches of 64).
//! - `insert_iceoryx2_over_grpc_ratio`: the two above divided (target >= 10).
//! - `insert_iceoryx2_processes{1,2}_transitions_per_s`: records per second stored by the replay
//!   receive thread while 1 or 2 separate publisher processes (this binary re-run with
//!   `--publisher`, as actors would be) send slices of 64 as fast as they can; the share of
//!   records received is printed beside it (a saturated subscriber drops the oldest samples: the
//!   service overwrites rather than block an actor).
//!
//! Run: `cargo bench -p replay --bench replay_bench` (or `--profile dev` for a quicker build).

use benchkit::{fixed, median, print};
use iceoryx2::prelude::*;
use proto::records::{Transition, FLAG_TERMINAL};
use proto::sections::{ReplaySection, RunSection};
use proto::services::{self, Limits};
use proto::v1;
use replay::store::ReplayStore;
use std::sync::Arc;
use std::time::{Duration, Instant};

const OBS_DIM: usize = 50;
const SLICE: usize = 64;
const REPEATS: usize = 5;

fn record(i: u64) -> Transition {
    let mut t = Transition::zeroed();
    t.actor_id = 0;
    t.sequence = i;
    t.obs_dim = OBS_DIM as u32;
    t.flags = if i.is_multiple_of(100) { FLAG_TERMINAL } else { 0 };
    t.reward = (i % 13) as f32;
    t.action = [0.1, -0.2];
    for j in 0..OBS_DIM {
        t.obs[j] = j as f32;
        t.next_obs[j] = j as f32 + 0.5;
    }
    t
}

fn section() -> ReplaySection {
    ReplaySection {
        capacity: 200_000,
        sample_min_size: 1_000,
        samples_per_insert: 10_000.0,
        samples_per_insert_tolerance: 1e12,
        rate_limit_timeout_ms: 100,
        prefetch_max: 8,
        subscriber_buffer: 1024,
        slice_len_max: 1024,
        episode_queue_max: 1_000,
        wait_timeout_ms: 100,
        metrics_address: String::new(),
        ..ReplaySection::default()
    }
}

fn run_section(prefix: &str, address: &str) -> RunSection {
    RunSection {
        service_prefix: prefix.into(),
        actors_max: 4,
        replay_addresses: vec![address.into()],
        grpc_message_bytes_max: 64 << 20,
        seed: 1,
        ..RunSection::default()
    }
}

async fn connect(address: std::net::SocketAddr) -> v1::replay_client::ReplayClient<tonic::transport::Channel> {
    for _ in 0..100 {
        if let Ok(c) = v1::replay_client::ReplayClient::connect(format!("http://{address}")).await {
            return c.max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20);
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("no server at {address}");
}

fn grpc_batches(records: &[Transition]) -> Vec<v1::TransitionBatch> {
    records
        .chunks(SLICE)
        .map(|c| {
            let mut bytes = Vec::with_capacity(c.len() * proto::records::RECORD_SIZE_BYTES);
            for r in c {
                bytes.extend_from_slice(r.as_bytes());
            }
            v1::TransitionBatch { count: c.len() as u32, records: bytes.into() }
        })
        .collect()
}

/// (a) Sample stream throughput, and the gRPC half of (b).
async fn grpc_benches(records: &[Transition]) -> (f64, f64) {
    let prefix = format!("replay-bench-{}-grpc", std::process::id());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let config = replay::ReplayConfig {
        run: run_section(&prefix, &address.to_string()),
        replay: section(),
        run_dir: None,
        obs_dim: OBS_DIM as u32,
        fresh: false,
        transport: proto::auth::Transport::default(),
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(replay::serve(config, listener, async move {
        let _ = stopped.await;
    }));
    let mut client = connect(address).await;

    // gRPC Insert: all records, batches of 64, one client stream per repeat.
    let batches = grpc_batches(records);
    let mut insert_rates = Vec::new();
    for _ in 0..REPEATS {
        let batches = batches.clone();
        let start = Instant::now();
        let ack = client.insert(tokio_stream::iter(batches)).await.unwrap().into_inner();
        let elapsed = start.elapsed().as_secs_f64();
        assert_eq!(ack.accepted as usize, records.len());
        insert_rates.push(records.len() as f64 / elapsed);
    }

    // Sample: batch 256, prefetch 4; rows per second over 1 s windows.
    let batch_size = 256u32;
    let mut stream = client.sample(v1::SampleRequest { batch_size, prefetch: 4 }).await.unwrap().into_inner();
    let mut sample_rates = Vec::new();
    for _ in 0..REPEATS {
        let start = Instant::now();
        let mut rows = 0u64;
        while start.elapsed() < Duration::from_secs(1) {
            let batch = stream.message().await.unwrap().unwrap();
            rows += batch.count as u64;
        }
        sample_rates.push(rows as f64 / start.elapsed().as_secs_f64());
    }
    drop(stream);
    let _ = stop.send(());
    server.await.unwrap().unwrap();
    (median(sample_rates), median(insert_rates))
}

/// The iceoryx2 half of (b): publisher -> receive thread -> store, end to end. The publisher
/// keeps at most half a subscriber buffer of slices in flight, so nothing is overwritten.
fn iceoryx2_insert(records: &[Transition]) -> f64 {
    let prefix = format!("replay-bench-{}-iox", std::process::id());
    let replay = section();
    let run = run_section(&prefix, "127.0.0.1:1");
    let store = Arc::new(ReplayStore::new(&replay, OBS_DIM as u32, 1, 16));
    let receiver = replay::spawn_receiver(store.clone(), &run, &replay).unwrap();
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>().unwrap();
    let limits = Limits { actors_max: run.actors_max as usize, subscriber_buffer: replay.subscriber_buffer as usize };
    let publisher = services::transitions(&node, &prefix, limits)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(SLICE)
        .max_loaned_samples(4)
        .create()
        .unwrap();
    let notifier = services::wake(&node, &prefix, limits).unwrap().notifier_builder().create().unwrap();
    // Let the connection settle.
    std::thread::sleep(Duration::from_millis(100));
    let in_flight_max = (replay.subscriber_buffer as u64 / 2) * SLICE as u64;
    let mut rates = Vec::new();
    for _ in 0..REPEATS {
        let base = store.inserts_total();
        let start = Instant::now();
        let mut sent = 0u64;
        for slice in records.chunks(SLICE) {
            while sent - (store.inserts_total() - base) > in_flight_max {
                std::thread::yield_now();
            }
            let sample = publisher.loan_slice_uninit(slice.len()).unwrap();
            sample.write_from_slice(slice).send().unwrap();
            notifier.notify().unwrap();
            sent += slice.len() as u64;
        }
        while store.inserts_total() - base < sent {
            std::thread::yield_now();
        }
        rates.push(sent as f64 / start.elapsed().as_secs_f64());
    }
    store.shutdown();
    receiver.join().unwrap();
    median(rates)
}

/// The store alone: validate + copy slices of 64 under the lock, no transport.
fn store_insert(records: &[Transition]) -> f64 {
    let store = ReplayStore::new(&section(), OBS_DIM as u32, 1, 16);
    let mut rates = Vec::new();
    for _ in 0..REPEATS {
        let start = Instant::now();
        for slice in records.chunks(SLICE) {
            store.insert(slice);
        }
        rates.push(records.len() as f64 / start.elapsed().as_secs_f64());
    }
    median(rates)
}

/// The store alone, uniform against prioritised (`priority_exponent` 0.6), interleaved per
/// repeat: inserts (slices of 64) and the learner's loop (a batch of 100, then with priorities
/// that batch's 100 |TD errors| back). Returns per-repeat (uniform, prioritised) rates.
fn store_uniform_vs_prioritized(records: &[Transition]) -> Vec<[f64; 4]> {
    const BATCHES: usize = 5_000;
    let mut out = Vec::new();
    for _ in 0..REPEATS {
        let mut row = [0.0; 4];
        for (i, alpha) in [0.0, 0.6].into_iter().enumerate() {
            let store =
                ReplayStore::new(&ReplaySection { priority_exponent: alpha, ..section() }, OBS_DIM as u32, 1, 16);
            let start = Instant::now();
            for slice in records.chunks(SLICE) {
                store.insert(slice);
            }
            row[i] = records.len() as f64 / start.elapsed().as_secs_f64();
            let td: Vec<f32> = (0..100).map(|j| (j as f32 * 0.37).sin().abs()).collect();
            let start = Instant::now();
            for _ in 0..BATCHES {
                let replay::store::SampleOutcome::Batch(batch) = store.sample(100, Duration::from_secs(1)) else {
                    panic!("no batch")
                };
                if alpha > 0.0 {
                    store.update_priorities(&batch.key, &td).unwrap();
                }
            }
            row[2 + i] = (BATCHES * 100) as f64 / start.elapsed().as_secs_f64();
        }
        out.push(row);
    }
    out
}

/// Child mode: publish `count` records as actor `actor_id` on `prefix`, slices of 64, as fast as
/// possible.
fn publisher_process(prefix: &str, count: u64, actor_id: u32) {
    let node = NodeBuilder::new().signal_handling_mode(SignalHandlingMode::Disabled).create::<ipc::Service>().unwrap();
    let limits = Limits { actors_max: 4, subscriber_buffer: section().subscriber_buffer as usize };
    let publisher = services::transitions(&node, prefix, limits)
        .unwrap()
        .publisher_builder()
        .initial_max_slice_len(SLICE)
        .create()
        .unwrap();
    let notifier = services::wake(&node, prefix, limits).unwrap().notifier_builder().create().unwrap();
    std::thread::sleep(Duration::from_millis(200)); // let the connection settle
    let mut slice: Vec<Transition> = (0..SLICE as u64).map(record).collect();
    for r in &mut slice {
        r.actor_id = actor_id;
    }
    let mut sent = 0u64;
    while sent < count {
        for (i, r) in slice.iter_mut().enumerate() {
            r.sequence = sent + i as u64;
        }
        let sample = publisher.loan_slice_uninit(SLICE).unwrap();
        sample.write_from_slice(&slice).send().unwrap();
        let _ = notifier.notify();
        sent += SLICE as u64;
    }
}

/// 1 or 2 publisher processes into the replay receive thread: stored records per second.
fn iceoryx2_processes(processes: u32, per_process: u64) -> (f64, f64) {
    let prefix = format!("replay-bench-{}-proc{processes}", std::process::id());
    let replay = section();
    let run = run_section(&prefix, "127.0.0.1:1");
    let store = Arc::new(ReplayStore::new(&replay, OBS_DIM as u32, 1, 16));
    let receiver = replay::spawn_receiver(store.clone(), &run, &replay).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    let exe = std::env::current_exe().unwrap();
    let children: Vec<_> = (0..processes)
        .map(|id| {
            std::process::Command::new(&exe)
                .args(["--publisher", &prefix, &per_process.to_string(), &id.to_string()])
                .spawn()
                .unwrap()
        })
        .collect();
    // Time from the first stored record to the last (the children's start-up excluded).
    while store.inserts_total() == 0 {
        std::thread::yield_now();
    }
    let start = Instant::now();
    let mut last_change = Instant::now();
    let mut last = store.inserts_total();
    let mut end = start;
    while last_change.elapsed() < Duration::from_millis(300) {
        std::thread::sleep(Duration::from_millis(1));
        let now = store.inserts_total();
        if now != last {
            last = now;
            last_change = Instant::now();
            end = last_change;
        }
    }
    for mut child in children {
        assert!(child.wait().unwrap().success(), "publisher process failed");
    }
    store.shutdown();
    receiver.join().unwrap();
    let stored = store.inserts_total() as f64;
    (stored / (end - start).as_secs_f64(), stored / (processes as f64 * per_process as f64))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--publisher") {
        publisher_process(&args[i + 1], args[i + 2].parse().unwrap(), args[i + 3].parse().unwrap());
        return;
    }
    let records: Vec<Transition> = (0..200_000u64).map(record).collect();
    let direct = store_insert(&records);
    print("insert_store_direct_transitions_per_s", fixed(direct, 0));
    let pairs = store_uniform_vs_prioritized(&records);
    let column = |i: usize| median(pairs.iter().map(|r| r[i]).collect());
    let ratio = |a: usize, b: usize| median(pairs.iter().map(|r| r[a] / r[b]).collect());
    // Fresh stores (first touch of the ring's pages), so compare these two with each other.
    print("insert_store_fresh_uniform_transitions_per_s", fixed(column(0), 0));
    print("insert_store_fresh_prioritized_transitions_per_s", fixed(column(1), 0));
    print("insert_store_prioritized_over_uniform_ratio", fixed(ratio(1, 0), 2));
    print("sample_store_uniform_rows_per_s", fixed(column(2), 0));
    print("sample_and_update_store_prioritized_rows_per_s", fixed(column(3), 0));
    print("sample_store_prioritized_over_uniform_ratio", fixed(ratio(3, 2), 2));
    let iceoryx2 = iceoryx2_insert(&records);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let (sample, grpc_insert) = runtime.block_on(grpc_benches(&records));
    print("sample_grpc_transitions_per_s", fixed(sample, 0));
    print("insert_iceoryx2_transitions_per_s", fixed(iceoryx2, 0));
    print("insert_grpc_transitions_per_s", fixed(grpc_insert, 0));
    print("insert_iceoryx2_over_grpc_ratio", fixed(iceoryx2 / grpc_insert, 1));
    for processes in [1, 2] {
        let mut rates = Vec::new();
        let mut shares = Vec::new();
        for _ in 0..3 {
            let (rate, share) = iceoryx2_processes(processes, 1_000_000);
            rates.push(rate);
            shares.push(share);
        }
        print(format_args!("insert_iceoryx2_processes{processes}_transitions_per_s"), fixed(median(rates), 0));
        println!("INFO  processes{processes}: share of published records stored {:.3}", median(shares));
    }
}
