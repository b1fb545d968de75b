//! The feed over several replay shards and the transport's token and TLS, over real gRPC on
//! loopback: fake shards of given sizes (every batch says the shard's size), one stopped and
//! started again on its port; priority updates routed to the shard that owns the keys; a wrong
//! or missing token refused; TLS with a private CA (deploy/tls-certs.sh).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use learner::feed::{run_feed, FeedConfig, FeedEvent, ShardName};
use proto::auth::Transport;
use proto::sections::RunSection;
use proto::v1::replay_server::{Replay, ReplayServer};
use proto::v1::{InsertAck, ReplayStats, SampleBatch, SampleRequest, StatsRequest, TransitionBatch};
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

const TOKEN: &str = "0123456789abcdef-shards";

#[derive(Clone)]
struct FakeShard {
    size: u64,
    killed: watch::Receiver<bool>,
    keys: Arc<Mutex<Vec<u64>>>,
}

#[tonic::async_trait]
impl Replay for FakeShard {
    type SampleStream = Pin<Box<dyn tokio_stream::Stream<Item = Result<SampleBatch, Status>> + Send>>;

    async fn sample(&self, request: Request<SampleRequest>) -> Result<Response<Self::SampleStream>, Status> {
        let request = request.into_inner();
        let (tx, rx) = mpsc::channel(request.prefetch.max(1) as usize);
        let mut killed = self.killed.clone();
        let size = self.size;
        tokio::spawn(async move {
            for index in 0u64.. {
                // About 1000 batches/s: a shard's supply, not a firehose that fills the socket.
                tokio::time::sleep(Duration::from_millis(1)).await;
                let batch = SampleBatch {
                    count: request.batch_size,
                    obs_dim: 4,
                    action_dim: 2,
                    inserts_total: size + index,
                    size,
                    // Bytes of a real minibatch's order (HTTP/2 flow control then holds a few
                    // batches in flight, as with real ones).
                    obs: vec![0u8; 32 << 10].into(),
                    ..Default::default()
                };
                let stopped = tokio::select! {
                    sent = tx.send(Ok(batch)) => if sent.is_err() { return } else { false },
                    _ = killed.wait_for(|k| *k) => true,
                };
                if stopped {
                    let _ = tx.send(Err(Status::unavailable("shard stopped"))).await;
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn stats(&self, _request: Request<StatsRequest>) -> Result<Response<ReplayStats>, Status> {
        Ok(Response::new(ReplayStats::default()))
    }

    async fn insert(&self, _request: Request<Streaming<TransitionBatch>>) -> Result<Response<InsertAck>, Status> {
        Err(Status::unimplemented("no inserts"))
    }

    async fn update_priorities(
        &self,
        request: Request<proto::v1::PriorityUpdate>,
    ) -> Result<Response<proto::v1::PriorityAck>, Status> {
        let update = request.into_inner();
        let applied = update.key.len() as u64;
        self.keys.lock().unwrap().extend(update.key);
        Ok(Response::new(proto::v1::PriorityAck { applied, stale: 0 }))
    }
}

/// A running fake shard.
struct Shard {
    address: SocketAddr,
    keys: Arc<Mutex<Vec<u64>>>,
    kill: watch::Sender<bool>,
    stop: Option<oneshot::Sender<()>>,
    server: tokio::task::JoinHandle<()>,
}

impl Shard {
    /// Serves on `address` (port 0 = a free one) with `transport`'s token and TLS.
    async fn start(address: SocketAddr, size: u64, transport: &Transport) -> Self {
        let listener = tokio::net::TcpListener::bind(address).await.unwrap();
        let address = listener.local_addr().unwrap();
        let (kill, killed) = watch::channel(false);
        let keys = Arc::new(Mutex::new(Vec::new()));
        let service = FakeShard { size, killed, keys: keys.clone() };
        let grpc =
            tonic::service::interceptor::InterceptedService::new(ReplayServer::new(service), transport.server_auth());
        let (stop, stopped) = oneshot::channel::<()>();
        let mut builder = transport.server().unwrap();
        let serve = builder.add_service(grpc).serve_with_incoming_shutdown(
            tonic::transport::server::TcpIncoming::from(listener),
            async move {
                let _ = stopped.await;
            },
        );
        let server = tokio::spawn(async move {
            serve.await.unwrap();
        });
        Self { address, keys, kill, stop: Some(stop), server }
    }

    /// Ends its streams with an error and stops accepting connections (the port is free again;
    /// the open connection closes once the learner has read what was sent).
    async fn stop(mut self) {
        self.kill.send_replace(true);
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        // Until the listener is closed: then nothing connects to this shard any more.
        let deadline = Instant::now() + Duration::from_secs(10);
        while tokio::net::TcpStream::connect(self.address).await.is_ok() {
            assert!(Instant::now() < deadline, "the fake shard stops listening");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        drop(self.server);
    }
}

fn transport(token: Option<&str>) -> Transport {
    Transport::from_parts(&RunSection::default(), token.map(String::from)).unwrap()
}

fn feed(
    addresses: Vec<String>,
    transport: Transport,
    timeout: Duration,
) -> (mpsc::Receiver<FeedEvent>, watch::Sender<bool>) {
    let (tx, rx) = mpsc::channel(2);
    let (stop_tx, stop_rx) = watch::channel(false);
    let config = FeedConfig {
        replay_addresses: addresses,
        batch_size: 8,
        prefetch: 2,
        message_bytes_max: 1 << 20,
        timeout,
        transport,
    };
    tokio::spawn(run_feed(config, tx, stop_rx));
    (rx, stop_tx)
}

/// The next batch's shard, or None on a feed failure or after 10 s.
async fn next_shard(rx: &mut mpsc::Receiver<FeedEvent>) -> Option<(ShardName, SampleBatch)> {
    match tokio::time::timeout(Duration::from_secs(10), rx.recv()).await {
        Ok(Some(FeedEvent::Batch(batch, shard))) => Some((shard, batch)),
        _ => None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_feed_samples_every_shard_by_size_and_goes_on_while_one_is_down() {
    let open = transport(None);
    let big = Shard::start("127.0.0.1:0".parse().unwrap(), 3_000, &open).await;
    let small = Shard::start("127.0.0.1:0".parse().unwrap(), 1_000, &open).await;
    let (big_name, small_name): (ShardName, ShardName) =
        (big.address.to_string().into(), small.address.to_string().into());
    let (mut rx, _stop) =
        feed(vec![big.address.to_string(), small.address.to_string()], open.clone(), Duration::from_secs(30));

    // Both always ready: rows follow the sizes, 3:1.
    let mut counts: BTreeMap<ShardName, u32> = BTreeMap::new();
    for _ in 0..50 {
        next_shard(&mut rx).await.expect("a batch");
    }
    let mut inserts_seen = 0;
    for _ in 0..800 {
        // A consumer slower than the shards (as the update thread is): each shard's queue is
        // full, and the merger's choice is the sizes'.
        tokio::time::sleep(Duration::from_millis(2)).await;
        let (shard, batch) = next_shard(&mut rx).await.expect("a batch");
        *counts.entry(shard).or_default() += 1;
        inserts_seen = batch.inserts_total;
    }
    let (b, s) = (counts[&big_name] as f64, counts[&small_name] as f64);
    println!("batches by shard over 800 (sizes 3000 : 1000): {counts:?}");
    assert!((2.5..=3.5).contains(&(b / s)), "{counts:?}");
    // The update thread sees the sum of the shards' insert counts.
    assert!(inserts_seen >= 4_000, "inserts_total {inserts_seen} is the sum over the shards");

    // The big shard goes down: the small one's batches go on at once.
    let big_address = big.address;
    big.stop().await;
    let down_at = Instant::now();
    let (mut from_small_while_down, mut from_big_after_stop) = (0, 0);
    let mut last_from_big = Duration::ZERO;
    while down_at.elapsed() < Duration::from_secs(2) {
        let (shard, _) = next_shard(&mut rx).await.expect("batches while one shard is down");
        if shard == small_name {
            from_small_while_down += 1;
        } else {
            from_big_after_stop += 1;
            last_from_big = down_at.elapsed();
        }
    }
    println!(
        "in the 2 s the first shard was down: {from_small_while_down} batches from the other, \
         {from_big_after_stop} from the stopped one (sent before it stopped: the last {:.3} s after)",
        last_from_big.as_secs_f64()
    );
    assert!(from_small_while_down > 200, "{from_small_while_down}");
    // What the stopped shard had sent before it stopped (its queue here, its stream's HTTP/2
    // window) drains at once, and nothing more comes.
    assert!(last_from_big < Duration::from_millis(500), "{last_from_big:?}");

    // It comes back on its port: it rejoins.
    let big = Shard::start(big_address, 3_000, &open).await;
    let back_at = Instant::now();
    loop {
        let (shard, _) = next_shard(&mut rx).await.expect("a batch");
        if shard == big_name {
            break;
        }
        assert!(back_at.elapsed() < Duration::from_secs(5), "the restarted shard rejoins within 5 s");
    }
    println!("the restarted shard was sampled again {:.2} s after it served", back_at.elapsed().as_secs_f64());
    big.stop().await;
    small.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dns_name_is_resolved_to_its_shards() {
    let open = transport(None);
    let shard = Shard::start("127.0.0.1:0".parse().unwrap(), 100, &open).await;
    // `localhost` may also resolve to ::1, where nothing listens: that shard is down, and the
    // feed goes on with the other.
    let (mut rx, _stop) = feed(vec![format!("localhost:{}", shard.address.port())], open, Duration::from_secs(30));
    let (name, _) = next_shard(&mut rx).await.expect("a batch through the name");
    assert_eq!(&*name, shard.address.to_string());
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn priority_updates_go_to_the_shard_that_owns_the_rows() {
    let open = transport(None);
    let a = Shard::start("127.0.0.1:0".parse().unwrap(), 10, &open).await;
    let b = Shard::start("127.0.0.1:0".parse().unwrap(), 10, &open).await;
    let (_stop_tx, stop_rx) = watch::channel(false);
    let sender = learner::priorities::spawn(open, 1 << 20, stop_rx);
    let (a_name, b_name): (ShardName, ShardName) = (a.address.to_string().into(), b.address.to_string().into());
    for i in 0..20u64 {
        let (shard, key) = if i % 2 == 0 { (a_name.clone(), 1000 + i) } else { (b_name.clone(), 2000 + i) };
        sender.send(shard, vec![key], vec![0.5]);
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while a.keys.lock().unwrap().len() + b.keys.lock().unwrap().len() < 20 {
        assert!(Instant::now() < deadline, "every update arrives");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let a_keys = a.keys.lock().unwrap().clone();
    let b_keys = b.keys.lock().unwrap().clone();
    assert!(a_keys.iter().all(|&k| (1000..2000).contains(&k)) && a_keys.len() == 10, "{a_keys:?}");
    assert!(b_keys.iter().all(|&k| k >= 2000) && b_keys.len() == 10, "{b_keys:?}");
    a.stop().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_or_wrong_token_is_refused_and_the_right_one_samples() {
    let guarded = transport(Some(TOKEN));
    let shard = Shard::start("127.0.0.1:0".parse().unwrap(), 100, &guarded).await;
    let addresses = vec![shard.address.to_string()];

    for (label, client) in [("no token", transport(None)), ("wrong token", transport(Some("fedcba9876543210-wrong")))] {
        let (mut rx, _stop) = feed(addresses.clone(), client, Duration::from_millis(1500));
        match tokio::time::timeout(Duration::from_secs(10), rx.recv()).await {
            Ok(Some(FeedEvent::Failed(message))) => {
                println!("{label}: {message}");
                assert!(message.contains("Unauthenticated") || message.contains("token"), "{label}: {message}");
            }
            other => panic!("{label}: expected the feed to give up, got {other:?}"),
        }
    }
    let (mut rx, _stop) = feed(addresses, guarded, Duration::from_secs(30));
    assert!(next_shard(&mut rx).await.is_some(), "the right token samples");
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_with_the_runs_ca_samples_and_plain_text_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/tls-certs.sh");
    let made = std::process::Command::new(&script).arg(dir.path()).args(["localhost", "127.0.0.1"]).output().unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let file = |name: &str| dir.path().join(name).display().to_string();
    let server_side =
        RunSection { tls_cert_file: file("server.pem"), tls_key_file: file("server.key"), ..RunSection::default() };
    let server = Transport::from_parts(&server_side, Some(TOKEN.into())).unwrap();
    let shard = Shard::start("127.0.0.1:0".parse().unwrap(), 100, &server).await;
    let addresses = [shard.address.to_string(), format!("localhost:{}", shard.address.port())];

    let client_side = RunSection { tls_ca_file: file("ca.pem"), ..RunSection::default() };
    let client = Transport::from_parts(&client_side, Some(TOKEN.into())).unwrap();
    let (mut rx, stop) = feed(addresses[..1].to_vec(), client.clone(), Duration::from_secs(30));
    assert!(next_shard(&mut rx).await.is_some(), "TLS to the IP in the certificate");
    stop.send_replace(true);
    // Through the DNS name: the certificate is checked against the name, not the IP.
    let (mut rx, stop) = feed(addresses[1..].to_vec(), client, Duration::from_secs(30));
    assert!(next_shard(&mut rx).await.is_some(), "TLS through the name in the certificate");
    stop.send_replace(true);

    let plain = transport(Some(TOKEN));
    let (mut rx, _stop) = feed(addresses[..1].to_vec(), plain, Duration::from_millis(1500));
    assert!(matches!(rx.recv().await, Some(FeedEvent::Failed(_))), "plain text to a TLS server gets nothing");
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_learner_will_not_listen_off_loopback_without_a_token() {
    let dir = tempfile::tempdir().unwrap();
    let overrides = vec!["learner.listen_address=\"0.0.0.0:0\"".to_string()];
    let config = run::RunConfig::parse(&crate::tiny_config_text("127.0.0.1:9"), "run.toml", &overrides).unwrap();
    let error = learner::start(config, dir.path(), false, learner::StopHandle::new()).await.unwrap_err().to_string();
    assert!(error.contains("learner.listen_address") && error.contains("not a loopback address"), "{error}");
    assert!(error.contains(proto::auth::TOKEN_ENV), "{error}");
}
