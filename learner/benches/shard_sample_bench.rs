//! The learner's sample rate from 1 and from 2 replay shards: prints `BENCH <name> <median>`.
//!
//! Real replay servers (`replay::serve`, each filled through its gRPC Insert stream with 50,000
//! records of the default 50-beam layout) on loopback, read by the learner's own feed
//! (`learner::feed::run_feed`: per-shard streams and queues, the by-size merger) with the default
//! minibatch (100 rows) and prefetch (4). Rows per second out of the feed over 1 s windows, 5
//! repeats, the median; then the same with two shards, in the same run.
//!
//! - `feed_rows_per_s_1_shard`, `feed_rows_per_s_2_shards`, `feed_2_over_1_shards_ratio`.
//! - `feed_2_shards_share_of_first`: the first shard's share of the rows (equal sizes: 0.5).
//!
//! On one machine both shards share its cores with the reader, so the ratio is a floor for
//! shards on hosts of their own. Run: `cargo bench -p learner --bench shard_sample_bench`.

use std::time::{Duration, Instant};

use benchkit::{fixed, median, print};
use learner::feed::{run_feed, FeedConfig, FeedEvent};
use proto::records::{Transition, FLAG_TERMINAL, RECORD_SIZE_BYTES};
use proto::sections::{ReplaySection, RunSection};
use proto::v1;

const OBS_DIM: usize = 50;
const RECORDS: u64 = 50_000;
const REPEATS: usize = 5;
const BATCH: u32 = 100;
const PREFETCH: u32 = 4;

fn record(i: u64) -> Transition {
    let mut t = Transition::zeroed();
    t.sequence = i;
    t.obs_dim = OBS_DIM as u32;
    t.flags = if i.is_multiple_of(100) { FLAG_TERMINAL } else { 0 };
    t.reward = (i % 13) as f32;
    t.action = [0.1, -0.2];
    for j in 0..OBS_DIM {
        t.obs[j] = (j as f32 * 0.01 + i as f32 * 1e-6).fract();
        t.next_obs[j] = t.obs[j] + 0.001;
    }
    t
}

/// Starts one shard on a free loopback port, filled; returns its address and its stop.
async fn shard(index: usize) -> (String, tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<()>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap().to_string();
    let config = replay::ReplayConfig {
        run: RunSection {
            service_prefix: format!("shard-bench-{}-{index}", std::process::id()),
            actors_max: 4,
            replay_addresses: vec![address.clone()],
            grpc_message_bytes_max: 64 << 20,
            ..RunSection::default()
        },
        replay: ReplaySection {
            capacity: RECORDS,
            sample_min_size: 1_000,
            // The rate limiter out of the way: the bench measures the transport.
            samples_per_insert: 10_000.0,
            samples_per_insert_tolerance: 1e12,
            prefetch_max: PREFETCH,
            ..ReplaySection::default()
        },
        run_dir: None,
        obs_dim: OBS_DIM as u32,
        fresh: false,
        transport: proto::auth::Transport::default(),
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        replay::serve(config, listener, async move {
            let _ = stopped.await;
        })
        .await
        .unwrap();
    });
    let mut client = loop {
        if let Ok(c) = v1::replay_client::ReplayClient::connect(format!("http://{address}")).await {
            break c.max_encoding_message_size(64 << 20);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let batches: Vec<v1::TransitionBatch> = (0..RECORDS)
        .collect::<Vec<_>>()
        .chunks(1024)
        .map(|chunk| {
            let mut bytes = Vec::with_capacity(chunk.len() * RECORD_SIZE_BYTES);
            for &i in chunk {
                bytes.extend_from_slice(record(i).as_bytes());
            }
            v1::TransitionBatch { count: chunk.len() as u32, records: bytes.into() }
        })
        .collect();
    let ack = client.insert(tokio_stream::iter(batches)).await.unwrap().into_inner();
    assert_eq!(ack.accepted, RECORDS);
    (address, stop, server)
}

/// Rows per second out of the feed (median of the windows) and the first shard's share.
async fn measure(shards: usize) -> (f64, f64) {
    let mut started = Vec::new();
    for i in 0..shards {
        started.push(shard(i).await);
    }
    let addresses: Vec<String> = started.iter().map(|(a, _, _)| a.clone()).collect();
    let (tx, mut rx) = tokio::sync::mpsc::channel(PREFETCH as usize);
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let feed = tokio::spawn(run_feed(
        FeedConfig {
            replay_addresses: addresses.clone(),
            batch_size: BATCH,
            prefetch: PREFETCH,
            message_bytes_max: 64 << 20,
            timeout: Duration::from_secs(30),
            transport: proto::auth::Transport::default(),
        },
        tx,
        stop_rx,
    ));
    // Warm up: every shard streaming.
    let warm = Instant::now();
    while warm.elapsed() < Duration::from_millis(500) {
        rx.recv().await.unwrap();
    }
    let (mut rates, mut first_rows, mut all_rows) = (Vec::new(), 0u64, 0u64);
    for _ in 0..REPEATS {
        let start = Instant::now();
        let mut rows = 0u64;
        while start.elapsed() < Duration::from_secs(1) {
            match rx.recv().await {
                Some(FeedEvent::Batch(batch, shard)) => {
                    rows += batch.count as u64;
                    if *shard == *addresses[0] {
                        first_rows += batch.count as u64;
                    }
                }
                other => panic!("the feed failed: {other:?}"),
            }
        }
        all_rows += rows;
        rates.push(rows as f64 / start.elapsed().as_secs_f64());
    }
    stop_tx.send_replace(true);
    drop(rx);
    let _ = feed.await;
    for (_, stop, server) in started {
        let _ = stop.send(());
        let _ = tokio::time::timeout(Duration::from_secs(10), server).await;
    }
    (median(rates), first_rows as f64 / all_rows.max(1) as f64)
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        let (one, _) = measure(1).await;
        let (two, share) = measure(2).await;
        print("feed_rows_per_s_1_shard", fixed(one, 0));
        print("feed_rows_per_s_2_shards", fixed(two, 0));
        print("feed_2_over_1_shards_ratio", fixed(two / one, 2));
        print("feed_2_shards_share_of_first", fixed(share, 3));
    });
}
