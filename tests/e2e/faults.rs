//! Faults: an actor killed with SIGKILL mid-run (replay and learner keep going, its node is
//! cleaned, a restarted actor rejoins), and the learner killed and restarted with `--resume`
//! (actors reconnect by themselves, training continues from the checkpoint).

use super::harness::*;

fn actor_seen(stats: &proto::v1::ReplayStats, id: u32) -> Option<proto::v1::ActorSeen> {
    stats.actors.iter().find(|a| a.actor_id == id).cloned()
}

#[test]
fn killed_actors_and_a_killed_learner_recover() {
    let _machine = exclusive(); // replay's sweep must be what cleans the dead node
    let dir = run_dir("faults");
    let prefix = format!("e2e-faults-{}", std::process::id());
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend(
        [
            "actor.tick_sleep_ms=2",
            "actor.reconnect_backoff_max_ms=200",
            "learner.episode_budget=100000000",
            "learner.checkpoint_every_updates=20",
        ]
        .map(String::from),
    );
    let mut replay = Process::start("replay", "replay", &dir, &prefix, &sets, &[]);
    wait_for(60, "replay to answer", || replay_stats(replay_port));
    let mut learner = Process::start("learner", "learner", &dir, &prefix, &sets, &[]);
    wait_for(60, "the learner to answer", || learner_status(learner_port));
    let mut actor0 = Process::start("actor-0", "actor", &dir, &prefix, &sets, &["--actor-id", "0"]);
    let mut actor1 = Process::start("actor-1", "actor", &dir, &prefix, &sets, &["--actor-id", "1"]);

    // Both actors act with learner weights.
    wait_for(120, "both actors to publish with weights", || {
        let s = replay_stats(replay_port)?;
        (actor_seen(&s, 0)?.max_policy_version > 0 && actor_seen(&s, 1)?.max_policy_version > 0).then_some(())
    });

    // kill -9 one actor: replay and learner keep going.
    actor1.kill_9();
    let before = replay_stats(replay_port).expect("replay up");
    let updates_before = learner_status(learner_port).expect("learner up").updates;
    wait_for(60, "inserts and updates to go on without actor 1", || {
        let s = replay_stats(replay_port)?;
        let l = learner_status(learner_port)?;
        (s.inserts_total > before.inserts_total + 200 && l.updates > updates_before + 10).then_some(())
    });
    // The dead actor's iceoryx2 node is cleaned by replay's periodic dead-node sweep.
    wait_for(30, "replay to clean the dead actor's node", || {
        std::fs::read_to_string(dir.join("logs/replay.log")).ok()?.contains("cleaned dead iceoryx2 nodes").then_some(())
    });
    // A restarted actor 1 rejoins: its transitions arrive again.
    let seen_before = actor_seen(&replay_stats(replay_port).unwrap(), 1).unwrap().transitions;
    let mut actor1 = Process::start("actor-1", "actor", &dir, &prefix, &sets, &["--actor-id", "1"]);
    wait_for(60, "the restarted actor's transitions", || {
        (actor_seen(&replay_stats(replay_port)?, 1)?.transitions > seen_before + 100).then_some(())
    });

    // kill -9 the learner, then restart it with --resume.
    wait_for(60, "a checkpoint", || {
        std::fs::read_dir(dir.join("checkpoints"))
            .ok()?
            .filter_map(|e| e.ok())
            .any(|e| e.file_name().to_string_lossy().ends_with(".bin"))
            .then_some(())
    });
    let version_before = replay_stats(replay_port).unwrap().actors.iter().map(|a| a.max_policy_version).max().unwrap();
    learner.kill_9();
    let mut learner = Process::start("learner", "learner", &dir, &prefix, &sets, &["--resume"]);
    let resumed = wait_for(60, "the resumed learner", || learner_status(learner_port));
    assert!(resumed.updates >= 20, "resumed from a checkpoint of at least 20 updates: {resumed:?}");
    // Actors reconnect by themselves and act with newer weights than before the kill.
    wait_for(120, "actors acting with weights newer than before the kill", || {
        let s = replay_stats(replay_port)?;
        (actor_seen(&s, 0)?.max_policy_version > version_before
            && actor_seen(&s, 1)?.max_policy_version > version_before)
            .then_some(())
    });

    // Orderly stop: actors, learner, replay, each exiting 0.
    assert!(actor0.terminate(), "actor 0 exits 0 on SIGTERM");
    assert!(actor1.terminate(), "actor 1 exits 0 on SIGTERM");
    assert!(learner.terminate(), "learner exits 0 on SIGTERM");
    assert!(replay.terminate(), "replay exits 0 on SIGTERM");
    std::fs::remove_dir_all(&dir).ok();
}
