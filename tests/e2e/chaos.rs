//! Chaos: a tiny run under `deploy/local.sh`'s supervision loses a random process to SIGKILL
//! several times (replay, learner and actors, in a seeded order). After each kill training
//! must go on within 10 s with no hand step: the process is restarted, the learner resumes at or
//! after its newest checkpoint (never further back), a restarted replay restores its snapshot.
//! At the end Ctrl-C stops everything and leaves no process and no shared memory.

use super::harness::*;
use std::path::Path;
use std::time::{Duration, Instant};

/// Bound from a kill to training going on again.
const RESUME_WITHIN: Duration = Duration::from_secs(10);

/// The children of `parent` whose command line starts with `bin_dir/<name>`: (pid, name, the
/// `--actor-id` if any).
fn children(parent: u32) -> Vec<(u32, String, Option<u32>)> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else { return found };
    for entry in entries.filter_map(|e| e.ok()) {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // Fields after the parenthesised command: state, ppid, ...
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { continue };
        let mut fields = rest.split_whitespace();
        let (state, ppid) = (fields.next(), fields.next().and_then(|p| p.parse::<u32>().ok()));
        if ppid != Some(parent) || state == Some("Z") {
            continue;
        }
        let Ok(cmdline) = std::fs::read(format!("/proc/{pid}/cmdline")) else { continue };
        let args: Vec<String> = cmdline.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
        let Some(name) = args
            .iter()
            .filter_map(|a| Path::new(a).file_name()?.to_str())
            .find(|n| ["replay", "learner", "actor"].contains(n))
            .map(String::from)
        else {
            continue;
        };
        let actor_id = args.iter().position(|a| a == "--actor-id").and_then(|i| args.get(i + 1)?.parse().ok());
        found.push((pid, name, actor_id));
    }
    found
}

/// The pid of `victim` ("replay", "learner", "actor-N") among local.sh's children.
fn pid_of(parent: u32, victim: &str) -> Option<u32> {
    children(parent).into_iter().find_map(|(pid, name, id)| {
        let label = match id {
            Some(id) => format!("{name}-{id}"),
            None => name,
        };
        (label == victim).then_some(pid)
    })
}

/// The largest number in the file names `<prefix><digits>.bin` of `dir`.
fn newest_number(dir: &Path, prefix: &str) -> Option<u64> {
    std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix(prefix)?.strip_suffix(".bin")?.parse::<u64>().ok()
        })
        .max()
}

/// A seeded shuffle (Fisher-Yates on `sim::seed::splitmix64` draws).
fn shuffled<T>(mut items: Vec<T>, seed: u64) -> Vec<T> {
    for i in (1..items.len()).rev() {
        let j = (sim::seed::splitmix64(seed, i as u64) % (i as u64 + 1)) as usize;
        items.swap(i, j);
    }
    items
}

#[test]
fn random_kills_under_local_sh_resume_within_ten_seconds() {
    let _machine = exclusive(); // checks /dev/shm
    let dir = run_dir("chaos");
    let shm_before = shm_files();
    let (replay_port, learner_port) = (free_port(), free_port());
    let mut sets = tiny_sets(replay_port, learner_port);
    sets.extend(
        [
            "learner.episode_budget=100000000",
            "learner.wall_time_max_s=900",
            "learner.checkpoint_every_updates=20",
            "learner.validate_episodes=0",
            "learner.final_select_episodes=0",
            "learner.final_average_rounds=1",
            "replay.snapshot_every_s=1",
            "actor.reconnect_backoff_max_ms=200",
        ]
        .map(String::from),
    );
    let mut run = local_sh(&dir, 2, &sets, &["--no-metrics"]);
    let parent = run.child.id();
    let updates = || learner_status(learner_port).map(|s| s.updates);
    wait_for(120, "training with a checkpoint and a replay snapshot", || {
        (updates()? >= 40
            && newest_number(&dir.join("checkpoints"), "ckpt-").is_some()
            && newest_number(&dir.join("replay"), "snapshot-").is_some())
        .then_some(())
    });

    let mut learner_restarted = None;
    let victims = shuffled(vec!["replay", "learner", "actor-0", "actor-1", "replay", "learner"], 29);
    for (round, victim) in victims.iter().enumerate() {
        let pid = wait_for(30, &format!("{victim} running"), || pid_of(parent, victim));
        let checkpoint = newest_number(&dir.join("checkpoints"), "ckpt-").unwrap_or(0);
        let snapshot = newest_number(&dir.join("replay"), "snapshot-").unwrap_or(0);
        let before = updates().expect("the learner answers before the kill");
        let killed = Instant::now();
        assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0, "kill -9 {victim} ({pid})");

        // Restarted: a new process of the same name.
        let new_pid = wait_for(RESUME_WITHIN.as_secs(), &format!("round {round}: {victim} restarted"), || {
            pid_of(parent, victim).filter(|&p| p != pid)
        });
        match *victim {
            "learner" => {
                learner_restarted = Some(Instant::now());
                let resumed = wait_for(RESUME_WITHIN.as_secs(), "the restarted learner to answer", updates);
                assert!(
                    resumed >= checkpoint,
                    "round {round}: the learner went back past its checkpoint ({resumed} < {checkpoint})"
                );
            }
            "replay" => {
                let stats =
                    wait_for(RESUME_WITHIN.as_secs(), "the restarted replay to answer", || replay_stats(replay_port));
                assert!(
                    stats.inserts_total >= snapshot && stats.size > 0,
                    "round {round}: replay restored its snapshot of {snapshot} inserts: {stats:?}"
                );
            }
            _ => {}
        }
        // Training goes on: updates beyond what the learner had (or resumed at).
        let floor = updates().unwrap_or(0).max(if *victim == "learner" { 0 } else { before });
        let left = RESUME_WITHIN.saturating_sub(killed.elapsed()).as_secs().max(1);
        wait_for(left, &format!("round {round}: updates after killing {victim}"), || {
            (updates()? > floor + 20).then_some(())
        });
        let took = killed.elapsed();
        assert!(took <= RESUME_WITHIN + Duration::from_secs(1), "round {round}: {victim} took {took:?}");
        eprintln!("chaos round {round}: {victim} {pid} -> {new_pid}, training again after {:.1} s", took.as_secs_f64());
    }

    // Ctrl-C: everything stops in order, nothing left.
    let pids: Vec<u32> = children(parent).into_iter().map(|(pid, ..)| pid).collect();
    assert_eq!(unsafe { libc::kill(parent as i32, libc::SIGINT) }, 0);
    let status = wait_for(60, "local.sh to stop", || run.child.try_wait().ok().flatten());
    assert_eq!(status.code(), Some(130), "local.sh exits 130 after a Ctrl-C: {status}");
    for pid in pids {
        assert!(!alive(pid), "process {pid} still running");
    }
    let leftover: Vec<String> = shm_files().into_iter().filter(|f| !shm_before.contains(f)).collect();
    assert!(leftover.is_empty(), "shared memory left behind: {leftover:?}");
    // The resumed learner went on with the run: its training seconds include the time of the
    // processes before it, its episode count is episodes.csv's rows, and its log was appended to.
    let summary = json(&dir.join("learner-summary.json"));
    let since_restart = learner_restarted.expect("the learner was a victim").elapsed().as_secs_f64();
    let train_seconds = summary["train_seconds"].as_f64().unwrap();
    assert!(
        train_seconds > since_restart + 2.0,
        "training seconds {train_seconds} carry over the restarts ({since_restart:.1} s since the last)"
    );
    let rows = std::fs::read_to_string(dir.join("episodes.csv")).unwrap().lines().count() as u64 - 1;
    assert_eq!(rows, summary["episodes"].as_u64().unwrap(), "episodes.csv holds one row per counted episode");
    let log = std::fs::read_to_string(dir.join("logs/learner.log")).unwrap();
    assert_eq!(log.matches("==== local.sh: restart").count(), 2, "the learner's log is appended to on each restart");
    // A restarted actor does not redo the run's random warm-up.
    for actor in ["actor-0", "actor-1"] {
        let log = std::fs::read_to_string(dir.join(format!("logs/{actor}.log"))).unwrap();
        let restarted = log.split("==== local.sh: restart").nth(1).expect("the actor was restarted");
        assert!(restarted.contains("warm-up is over"), "{actor} skipped the warm-up after its restart:\n{restarted}");
    }
    let restarts = std::fs::read_to_string(dir.join("restarts.log")).unwrap_or_default();
    assert_eq!(restarts.lines().count(), victims.len(), "one restarts.log line per kill:\n{restarts}");
    std::fs::remove_dir_all(&dir).ok();
}
