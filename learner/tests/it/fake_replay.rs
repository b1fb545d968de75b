//! A fake replay server for in-process runs: synthetic minibatches, episode summaries once the
//! test releases them, and a gate that holds every batch back until opened.

use std::net::SocketAddr;
use std::pin::Pin;

use proto::v1::replay_server::{Replay, ReplayServer};
use proto::v1::{EpisodeSummary, InsertAck, ReplayStats, SampleBatch, SampleRequest, StatsRequest, TransitionBatch};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

/// What the test controls.
#[derive(Clone)]
pub struct Controls {
    /// Batches flow once true.
    pub gate: watch::Sender<bool>,
    /// Batches carry episode summaries once true (two per batch).
    pub episodes: watch::Sender<bool>,
}

#[derive(Clone)]
struct FakeReplay {
    gate: watch::Receiver<bool>,
    episodes: watch::Receiver<bool>,
    obs_dim: u32,
}

/// A deterministic batch: `count` rows of small values; the first batch of a stream is
/// malformed (its obs column is short) to exercise the learner's refusal path.
fn batch(index: u64, count: u32, obs_dim: u32, episodes: Vec<EpisodeSummary>) -> SampleBatch {
    let rows = count as usize;
    let obs_dim_usize = obs_dim as usize;
    let f32s = |n: usize, scale: f32| -> Vec<u8> {
        (0..n).flat_map(|i| (((i as f32 + index as f32) * 0.37).sin() * scale).to_le_bytes()).collect()
    };
    let mut obs = f32s(rows * obs_dim_usize, 1.0);
    if index == 0 {
        obs.truncate(obs.len() - 4);
    }
    SampleBatch {
        count,
        obs_dim,
        action_dim: 2,
        obs: obs.into(),
        action: f32s(rows * 2, 0.3).into(),
        reward: f32s(rows, 1.0).into(),
        next_obs: f32s(rows * obs_dim_usize, 0.9).into(),
        terminal: (0..rows).map(|i| (i % 5 == 0) as u8).collect::<Vec<u8>>().into(),
        policy_version: vec![0; rows],
        episodes,
        inserts_total: 1000 + index * 10,
        ..Default::default()
    }
}

#[tonic::async_trait]
impl Replay for FakeReplay {
    type SampleStream = Pin<Box<dyn tokio_stream::Stream<Item = Result<SampleBatch, Status>> + Send>>;

    async fn sample(&self, request: Request<SampleRequest>) -> Result<Response<Self::SampleStream>, Status> {
        let request = request.into_inner();
        assert!(request.batch_size >= 1 && request.prefetch >= 1);
        let (tx, rx) = mpsc::channel(request.prefetch as usize);
        let mut gate = self.gate.clone();
        let episodes = self.episodes.clone();
        let obs_dim = self.obs_dim;
        tokio::spawn(async move {
            if gate.wait_for(|open| *open).await.is_err() {
                return;
            }
            let mut episode_id = 0u64;
            for index in 0u64.. {
                let summaries = if *episodes.borrow() {
                    (0..2)
                        .map(|_| {
                            episode_id += 1;
                            EpisodeSummary {
                                actor_id: 1,
                                env_id: (episode_id % 3) as u32,
                                episode_id,
                                episode_return: episode_id as f64 * 0.5,
                                coverage: 0.25,
                                steps: 100,
                                end_reason: "step_limit".into(),
                                policy_version: 0,
                                distance_m: 12.5,
                            }
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                // Every third batch carries episodes only.
                let count = if index % 3 == 2 { 0 } else { request.batch_size };
                if tx.send(Ok(batch(index, count, obs_dim, summaries))).await.is_err() {
                    return; // The learner hung up.
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn stats(&self, _request: Request<StatsRequest>) -> Result<Response<ReplayStats>, Status> {
        Ok(Response::new(ReplayStats::default()))
    }

    async fn insert(&self, _request: Request<Streaming<TransitionBatch>>) -> Result<Response<InsertAck>, Status> {
        Err(Status::unimplemented("the fake replay takes no inserts"))
    }

    async fn update_priorities(
        &self,
        _request: Request<proto::v1::PriorityUpdate>,
    ) -> Result<Response<proto::v1::PriorityAck>, Status> {
        Err(Status::failed_precondition("the fake replay samples uniformly"))
    }
}

/// Starts the fake replay on a free 127.0.0.1 port; returns its address and the controls. The
/// server runs until the test's runtime ends.
pub async fn start(obs_dim: u32) -> (SocketAddr, Controls) {
    let (gate, gate_rx) = watch::channel(false);
    let (episodes, episodes_rx) = watch::channel(false);
    let incoming = tonic::transport::server::TcpIncoming::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    let address = incoming.local_addr().unwrap();
    let service = FakeReplay { gate: gate_rx, episodes: episodes_rx, obs_dim };
    tokio::spawn(
        tonic::transport::Server::builder().add_service(ReplayServer::new(service)).serve_with_incoming(incoming),
    );
    (address, Controls { gate, episodes })
}
