//! The whole system on a tiny config: transitions reach replay, the learner updates, actors get
//! weights and stamp them on their transitions, episode summaries reach the learner, the
//! episode budget ends the run, and local.sh exits 0 leaving no process and no shared memory.

use super::harness::*;
use std::io::Read;

#[test]
fn a_tiny_run_trains_end_to_end_and_leaves_nothing_behind() {
    let _machine = exclusive(); // checks /dev/shm
    let dir = run_dir("tiny");
    let shm_before = shm_files();
    let (replay_port, learner_port) = (free_port(), free_port());
    // A replay store of the default's size takes seconds to set up, and the actors start before
    // it is ready: their first rows must wait for it, not go to no subscriber.
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.push("replay.capacity=2000000".into());
    let mut run = local_sh(&dir, 2, &sets, &[]);
    let stdout = finished_ok(&mut run, &dir);

    // No process and no shared memory of the run is left.
    let pids = pids_from(&stdout);
    assert_eq!(pids.len(), 4, "replay, learner, 2 actors in: {stdout}");
    for pid in pids {
        assert!(!alive(pid), "process {pid} still running");
    }
    let leftover: Vec<String> = shm_files().into_iter().filter(|f| !shm_before.contains(f)).collect();
    assert!(leftover.is_empty(), "shared memory left behind: {leftover:?}");

    // The learner updated, and the episode budget ended the run.
    let learner = json(&dir.join("learner-summary.json"));
    assert_eq!(learner["stop_reason"], "episode_budget", "{learner}");
    assert!(learner["updates"].as_u64().unwrap() > 0, "{learner}");
    assert!(learner["episodes"].as_u64().unwrap() >= 200, "{learner}");
    let episodes = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert!(episodes.lines().count() > 200, "episodes.csv has a header and at least 200 episodes");
    assert!(std::fs::read_dir(dir.join("checkpoints")).unwrap().count() >= 1, "a final checkpoint");

    // Transitions reached replay, and carried policy versions > 0 from the learner's weights.
    let replay = json(&dir.join("replay-summary.json"));
    assert!(replay["inserts_total"].as_u64().unwrap() > 100, "{replay}");
    let actors = replay["actors"].as_array().unwrap();
    assert_eq!(actors.len(), 2, "{replay}");
    for a in actors {
        assert!(a["max_policy_version"].as_u64().unwrap() > 0, "actor never acted with learner weights: {replay}");
        // From each actor's first row (sequence 0) on, none missing.
        assert_eq!(a["sequence_gaps"], 0, "rows lost before or while replay received: {replay}");
    }
    assert_eq!(replay["transitions_lost_total"], 0, "{replay}");
    for id in 0..2 {
        let actor = json(&dir.join(format!("actor-{id}-summary.json")));
        assert!(actor["weights_received"].as_u64().unwrap() > 0, "{actor}");
        assert!(actor["max_published_policy_version"].as_u64().unwrap() > 0, "{actor}");
        assert_eq!(actor["weights_rejected"], 0, "{actor}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn prioritized_replay_takes_the_learners_td_errors_end_to_end() {
    // replay.priority_exponent > 0: replay draws by priority and sends keys and weights, the
    // learner sends each row's |TD error| back over UpdatePriorities.
    let _machine = shared();
    let dir = run_dir("prioritized");
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.push("replay.priority_exponent=0.6".into());
    sets.push("agent.minibatch_size=64".into());
    let mut run = local_sh(&dir, 1, &sets, &["--no-metrics"]);
    finished_ok(&mut run, &dir);
    let logs = |name: &str| std::fs::read_to_string(dir.join("logs").join(name)).unwrap_or_default();
    let learner = json(&dir.join("learner-summary.json"));
    let updates = learner["updates"].as_u64().unwrap();
    assert!(updates > 0, "{learner}");
    let replay = json(&dir.join("replay-summary.json"));
    let applied = replay["priority_updates_total"].as_u64().unwrap();
    let stale = replay["priority_updates_stale_total"].as_u64().unwrap();
    // One |TD error| per sampled row: most of the learner's rows came back (the last calls may
    // be cut off by the shutdown), none of them for an overwritten transition in this small run.
    let rows = updates * 64;
    let drawn = replay["samples_total"].as_u64().unwrap();
    assert!(applied >= rows / 2 && applied <= drawn, "{applied} priorities for {rows} rows ({drawn} drawn): {replay}");
    assert_eq!(stale, 0, "{replay}");
    assert!(!logs("learner.log").contains("sending priorities to replay failed"), "{}", logs("learner.log"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_bad_config_fails_the_start_with_the_processes_error() {
    let _machine = shared();
    for (name, bad, needle) in [
        ("bound", "replay.capacity=5", "replay.capacity"),
        ("unknown-field", "replay.capacityy=5", "unknown field `capacityy`"),
    ] {
        let dir = run_dir(&format!("bad-config-{name}"));
        let (replay_port, learner_port) = (free_port(), free_port());
        let mut sets = tiny_sets(replay_port, learner_port);
        sets.push(bad.into());
        let mut run = local_sh(&dir, 1, &sets, &[]);
        let status = run.child.wait().unwrap();
        let mut stderr = String::new();
        run.child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
        assert!(!status.success(), "{name}: a bad config must fail the start");
        assert!(stderr.contains("replay failed to start"), "{name}: {stderr}");
        assert!(stderr.contains(needle), "{name}: the process's error names the field: {stderr}");
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn local_sh_takes_the_actor_count_from_a_set_and_checks_it() {
    // `--set actor.actors_per_core=` wins over the file; a bad value stops local.sh before any
    // process starts (the bad replay capacity would fail the start if the --set were ignored).
    let dir = run_dir("actors-per-core-set");
    let output = std::process::Command::new("bash")
        .arg(root().join("deploy/local.sh"))
        .env("LOCAL_SH_BIN_DIR", binaries())
        .args(["--run-dir", dir.to_str().unwrap(), "--no-metrics"])
        .args(["--set", "actor.actors_per_core=2", "--set", "actor.actors_per_core=many"])
        .args(["--set", "replay.capacity=5"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("actors_per_core must be a positive number, got 'many'"), "{stderr}");
    assert!(!dir.join("logs").exists(), "nothing started");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_actor_refuses_weights_of_another_shape_and_keeps_acting() {
    let _machine = shared();
    let dir = run_dir("wrong-shape");
    let prefix = format!("e2e-shape-{}", std::process::id());
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.push("learner.episode_budget=100000000".into());
    let mut replay = Process::start("replay", "replay", &dir, &prefix, &sets, &[]);
    wait_for(60, "replay to answer", || replay_stats(replay_port));
    // The learner trains 40-unit networks; the actor expects the paper's 50.
    let mut learner_sets = sets.clone();
    learner_sets.push("agent.actor_hidden_sizes=[40, 40]".into());
    let mut learner = Process::start("learner", "learner", &dir, &prefix, &learner_sets, &[]);
    let mut actor = Process::start("actor-0", "actor", &dir, &prefix, &sets, &["--actor-id", "0"]);
    wait_for(120, "weights to be broadcast", || (learner_status(learner_port)?.weight_version > 0).then_some(()));
    let seen = wait_for(60, "the actor to go on publishing", || {
        let s = replay_stats(replay_port)?;
        let a = *s.actors.iter().find(|a| a.actor_id == 0)?;
        (a.transitions > 500).then_some(a)
    });
    assert_eq!(seen.max_policy_version, 0, "no transition may carry the refused weights' version");
    assert!(actor.terminate(), "the actor exits 0 on SIGTERM");
    let summary = json(&dir.join("actor-0-summary.json"));
    assert!(summary["weights_received"].as_u64().unwrap() > 0, "{summary}");
    assert_eq!(summary["weights_received"], summary["weights_rejected"], "every frame refused: {summary}");
    assert_eq!(summary["policy_version"], 0, "{summary}");
    // Stopped in local.sh's order, so each removes its shared memory (a failing test's guards
    // kill -9 instead).
    assert!(learner.terminate(), "the learner exits 0 on SIGTERM");
    assert!(replay.terminate(), "replay exits 0 on SIGTERM");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn unthrottled_actors_wait_at_the_insert_gate_so_the_replay_ratio_holds() {
    // Two actors with no tick sleep step far faster than the learner samples: replay's insert
    // gate must hold them at replay.samples_per_insert, so the rows inserted never run ahead of
    // what the learner's samples allow (sample_min_size + (samples + tolerance) / ratio).
    let _machine = shared();
    let dir = run_dir("insert-gate");
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend([
        "actor.tick_sleep_ms=0".into(),
        "replay.samples_per_insert=16.0".into(),
        "replay.samples_per_insert_tolerance=1000.0".into(),
        "learner.episode_budget=300".into(),
    ]);
    let mut run = local_sh(&dir, 2, &sets, &["--no-metrics"]);
    finished_ok(&mut run, &dir);
    let replay = json(&dir.join("replay-summary.json"));
    let inserts = replay["inserts_total"].as_u64().unwrap() as f64;
    let samples = replay["samples_total"].as_u64().unwrap() as f64;
    let allowed = 100.0 + (samples + 1000.0) / 16.0;
    // Slack: what the actors step between the gate closing and their seeing it (a few ticks of
    // 2 envs each; the gate is republished within 2 ms while it holds).
    assert!(inserts <= allowed + 200.0, "{inserts} rows inserted, {allowed} allowed by {samples} samples: {replay}");
    assert!(samples >= 16.0 * (inserts - 100.0) - 1000.0 - 16.0 * 200.0, "the learner sampled at the ratio: {replay}");
    let held: f64 =
        (0..2).map(|id| json(&dir.join(format!("actor-{id}-summary.json")))["gate_wait_s"].as_f64().unwrap()).sum();
    assert!(held > 0.0, "the unthrottled actors were held at the gate");
    std::fs::remove_dir_all(&dir).ok();
}
