//! The divergence guard with real processes: the learner's actor is poisoned with NaN after an
//! update (`EXPLORE_FAULT_NAN_AT_UPDATE`); the learner must roll back to its newest checkpoint,
//! count it, and go on training, and no actor may ever receive a non-finite frame.

use super::harness::*;

#[test]
fn a_diverged_learner_rolls_back_and_no_actor_gets_nan_weights() {
    let _machine = shared();
    let dir = run_dir("divergence");
    let prefix = format!("e2e-divergence-{}", std::process::id());
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend(
        [
            "learner.episode_budget=100000000",
            "learner.checkpoint_every_updates=20",
            "learner.broadcast_every_updates=5",
        ]
        .map(String::from),
    );
    let mut replay = Process::start("replay", "replay", &dir, &prefix, &sets, &[]);
    wait_for(60, "replay to answer", || replay_stats(replay_port));
    // Poisoned after update 47: between the checkpoint at 40 and the broadcast at 50.
    let env = [("EXPLORE_FAULT_NAN_AT_UPDATE", "47")];
    let mut learner = Process::start_with_env("learner", "learner", &dir, &prefix, &sets, &[], &env);
    wait_for(60, "the learner to answer", || learner_status(learner_port));
    let mut actor = Process::start("actor-0", "actor", &dir, &prefix, &sets, &["--actor-id", "0"]);

    // Training goes on well past the poisoned update.
    wait_for(180, "updates past the rollback", || (learner_status(learner_port)?.updates >= 120).then_some(()));
    let log = std::fs::read_to_string(dir.join("logs/learner.log")).unwrap();
    assert!(log.contains("fault injection"), "the fault was injected:\n{log}");
    assert!(log.contains("divergence guard: rolled back"), "the learner says it rolled back:\n{log}");
    assert!(log.contains("to_update=40"), "to the checkpoint at update 40:\n{log}");

    assert!(actor.terminate(), "the actor exits 0 on SIGTERM");
    assert!(learner.terminate(), "the learner exits 0 on SIGTERM");
    assert!(replay.terminate(), "replay exits 0 on SIGTERM");
    let summary = json(&dir.join("learner-summary.json"));
    assert_eq!(summary["rollbacks"], 1, "one rollback counted: {summary}");
    let actor_summary = json(&dir.join("actor-0-summary.json"));
    assert!(actor_summary["weights_received"].as_u64().unwrap() > 5, "{actor_summary}");
    assert_eq!(actor_summary["weights_rejected"], 0, "no frame the actor had to refuse: {actor_summary}");
    // Every checkpoint on disk loads finite (none was written from the poisoned agent).
    let config = run::RunConfig::load(&root().join("configs/default.toml"), &sets).unwrap();
    for entry in std::fs::read_dir(dir.join("checkpoints")).unwrap() {
        let path = entry.unwrap().path();
        let saved = run::checkpoint::read_checkpoint(&path).unwrap();
        let agent = ddpg::Agent::from_checkpoint_bytes(&config.agent, &config.noise, &saved.agent).unwrap();
        assert!(agent.is_finite(), "{} is finite", path.display());
    }
    std::fs::remove_dir_all(&dir).ok();
}
