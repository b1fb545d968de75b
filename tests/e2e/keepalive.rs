//! Half-open peers: a process frozen with SIGSTOP keeps its sockets open and sends nothing (no
//! FIN, as after a cut link). The HTTP/2 keepalive pings of `proto::grpc` must notice it within
//! seconds: the streams break and, once the peer is back, are opened anew (counted as a
//! reconnect). Without keepalives the old streams would simply go on and count nothing.

use super::harness::*;
use std::time::Duration;

/// `name`'s value in the Prometheus text served on `port`, if it is there.
fn metric(port: u16, name: &str) -> Option<f64> {
    let (_, text) = http_get(port, "/metrics")?;
    text.lines()
        .filter(|l| l.starts_with(name) && l[name.len()..].starts_with([' ', '{']))
        .find_map(|l| l.rsplit(' ').next()?.parse().ok())
}

fn signal(process: &Process, signal: i32) {
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(process.child.id() as i32, signal) }, 0);
}

#[test]
fn frozen_peers_are_noticed_by_the_keepalives_and_the_streams_reopen() {
    let _machine = shared();
    let dir = run_dir("keepalive");
    let prefix = format!("e2e-keepalive-{}", std::process::id());
    let (replay_port, learner_port) = (free_port(), free_port());
    let (learner_metrics, actor_metrics) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend([
        "learner.episode_budget=100000000".to_string(),
        "actor.reconnect_backoff_max_ms=200".to_string(),
        format!("learner.metrics_address=\"127.0.0.1:{learner_metrics}\""),
        format!("actor.metrics_address=\"127.0.0.1:{actor_metrics}\""),
    ]);
    let mut replay = Process::start("replay", "replay", &dir, &prefix, &sets, &[]);
    wait_for(60, "replay to answer", || replay_stats(replay_port));
    let mut learner = Process::start("learner", "learner", &dir, &prefix, &sets, &[]);
    wait_for(60, "the learner to answer", || learner_status(learner_port));
    let mut actor = Process::start("actor-0", "actor", &dir, &prefix, &sets, &["--actor-id", "0"]);
    wait_for(120, "updates and weights at the actor", || {
        (learner_status(learner_port)?.updates > 20 && metric(actor_metrics, "explore_actor_weight_version")? > 0.0)
            .then_some(())
    });
    let reconnects = |port, name| metric(port, name).unwrap_or(0.0);
    assert_eq!(reconnects(actor_metrics, "explore_actor_weight_stream_reconnects_total"), 0.0);
    assert_eq!(reconnects(learner_metrics, "explore_learner_replay_reconnects_total"), 0.0);

    // The learner frozen for 8 s (twice the 4 s the keepalives need): the actor's weight stream
    // breaks; thawed, the learner is subscribed to again.
    signal(&learner, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(8));
    signal(&learner, libc::SIGCONT);
    wait_for(30, "the actor to open a new weight stream", || {
        (reconnects(actor_metrics, "explore_actor_weight_stream_reconnects_total") >= 1.0).then_some(())
    });

    // Replay frozen for 8 s: the learner's sample stream breaks and is opened again.
    signal(&replay, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(8));
    signal(&replay, libc::SIGCONT);
    wait_for(30, "the learner to open a new sample stream", || {
        (reconnects(learner_metrics, "explore_learner_replay_reconnects_total") >= 1.0).then_some(())
    });
    let updates = learner_status(learner_port).unwrap().updates;
    wait_for(30, "updates after the thaw", || (learner_status(learner_port)?.updates > updates + 20).then_some(()));

    assert!(actor.terminate(), "the actor exits 0 on SIGTERM");
    assert!(learner.terminate(), "the learner exits 0 on SIGTERM");
    assert!(replay.terminate(), "replay exits 0 on SIGTERM");
    std::fs::remove_dir_all(&dir).ok();
}
