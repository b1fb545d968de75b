//! Whole learner runs in-process against the fake replay: weights reach a subscriber, the
//! episode budget stops the run, files are written; resume publishes the resumed weights at
//! once and a stop request ends with reason `signal`; an unreachable replay is an error.

use std::path::Path;

use ddpg::Policy;
use learner::episodes::CSV_HEADER;
use learner::{StopHandle, StopReason};
use proto::v1::learner_client::LearnerClient;
use proto::v1::{StatusRequest, WeightsRequest};
use run::checkpoint::list_checkpoints;
use run::RunConfig;

use crate::fake_replay;

fn config(replay: std::net::SocketAddr, overrides: &[&str]) -> RunConfig {
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    RunConfig::parse(&crate::tiny_config_text(&replay.to_string()), "run.toml", &overrides).unwrap()
}

async fn client(address: std::net::SocketAddr) -> LearnerClient<tonic::transport::Channel> {
    LearnerClient::connect(format!("http://{address}")).await.unwrap()
}

fn read_summary(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("learner-summary.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn episode_rows(run_dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(run_dir.join("episodes.csv")).unwrap();
    let mut lines = text.lines().map(str::to_string);
    assert_eq!(lines.next().as_deref(), Some(CSV_HEADER));
    lines.collect()
}

/// A 3.5 s run against the fake replay with validation every second on 2 small rooms (the tiny
/// config's 4-beam robot, 20 steps), 2 rounds kept in rounds/, and `overrides` on top.
async fn validated_run(overrides: &[&str]) -> (tempfile::TempDir, RunConfig, learner::LearnerSummary) {
    validated_run_in(tempfile::tempdir().unwrap(), overrides).await
}

/// [`validated_run`] in a given (perhaps not empty) run directory.
async fn validated_run_in(
    run_dir: tempfile::TempDir,
    overrides: &[&str],
) -> (tempfile::TempDir, RunConfig, learner::LearnerSummary) {
    let (replay, controls) = fake_replay::start(4).await;
    controls.gate.send_replace(true);
    let mut all = vec![
        "learner.wall_time_max_s=3.5",
        "learner.validate_episodes=2",
        "learner.validate_every_updates=100",
        "learner.validate_rounds_kept=2",
        "episode.max_steps=20",
    ];
    all.extend_from_slice(overrides);
    let config = config(replay, &all);
    let started = std::time::Instant::now();
    let summary = learner::run(config.clone(), run_dir.path(), false, StopHandle::new()).await.unwrap();
    assert_eq!(summary.stop_reason, StopReason::WallTime);
    assert!(started.elapsed().as_secs_f64() >= 3.5);
    (run_dir, config, summary)
}

/// The agent in a checkpoint file of a run with `config`.
fn load_agent(config: &RunConfig, path: &Path) -> ddpg::Agent {
    let checkpoint = run::checkpoint::read_checkpoint(path).unwrap();
    ddpg::Agent::from_checkpoint_bytes(&config.agent, &config.noise, &checkpoint.agent).unwrap()
}

/// `policy`'s actions for three fixed observations: equal for equal actors.
fn probe_actions(config: &RunConfig, mut policy: Policy) -> Vec<f32> {
    let (obs_dim, n) = (config.agent.obs_dim, 3);
    let obs: Vec<f32> = (0..obs_dim * n).map(|i| (i % 5) as f32 / 5.0).collect();
    let mut out = vec![0.0; n * config.agent.action_dim];
    policy.act(&obs, n, &mut out);
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_broadcasts_weights_stops_on_the_episode_budget_and_resumes() {
    let run_dir = tempfile::tempdir().unwrap();
    let run_dir = run_dir.path();

    // First run: batches flow, no episodes until the subscriber holds weights.
    let (replay, controls) = fake_replay::start(4).await;
    let config = config(replay, &[]);
    let agent_config = config.agent.clone();
    let running = learner::start(config, run_dir, false, StopHandle::new()).await.unwrap();
    let mut learner = client(running.local_addr()).await;
    let mut weights =
        learner.subscribe_weights(WeightsRequest { actor_id: 1, have_version: 0 }).await.unwrap().into_inner();
    controls.gate.send_replace(true);
    let first = weights.message().await.unwrap().expect("weights before the end");
    assert!(first.version > 0 && first.version % 3 == 0, "version {}", first.version);
    assert_eq!(first.network_hash, agent_config.network_config_hash());
    let policy = Policy::from_weights(&agent_config, &first.frame).unwrap();
    assert_eq!(policy.version(), first.version);
    assert!(first.published_unix_ns > 0);
    let status = learner.status(StatusRequest {}).await.unwrap().into_inner();
    assert!(!status.finished);
    assert_eq!(status.episodes, 0);

    // Release the episodes: the budget (6) ends the run.
    controls.episodes.send_replace(true);
    let mut last_version = first.version;
    while let Some(next) = weights.message().await.unwrap() {
        assert!(next.version > last_version, "versions only grow: {} after {last_version}", next.version);
        Policy::from_weights(&agent_config, &next.frame).unwrap();
        last_version = next.version;
    }
    // The stream ended: the learner is shutting down.
    let summary = running.wait().await.unwrap();
    assert_eq!(summary.stop_reason, StopReason::EpisodeBudget);
    assert!(summary.episodes >= 6);
    assert!(summary.updates >= first.version);
    // The last version may be cut off by the shutdown; never a version the learner did not publish.
    assert!(last_version <= summary.weight_version);
    let json = read_summary(run_dir);
    assert_eq!(json["stop_reason"], "episode_budget");
    assert_eq!(json["updates"], summary.updates);
    assert_eq!(json["episodes"], summary.episodes);
    assert_eq!(json["weight_version"], summary.weight_version);
    assert!(json["mean_return_last_window"].as_f64().is_some());
    let rows = episode_rows(run_dir);
    assert_eq!(rows.len() as u64, summary.episodes);
    assert_eq!(rows[0], "1,1,1,0.5,0.25,100,step_limit,0,12.5");
    let checkpoints = list_checkpoints(&run_dir.join("checkpoints")).unwrap();
    assert!(!checkpoints.is_empty() && checkpoints.len() <= 2, "{checkpoints:?}");
    assert_eq!(checkpoints.last().unwrap().0, summary.updates, "the final checkpoint is the newest");
    assert!(run_dir.join("learner-config.toml").exists());

    // Second run, resumed with a larger budget; replay holds every batch back.
    let (replay, _controls) = fake_replay::start(4).await;
    let stop = StopHandle::new();
    let running = learner::start(config_for_resume(replay), run_dir, true, stop.clone()).await.unwrap();
    let mut learner = client(running.local_addr()).await;
    let mut weights =
        learner.subscribe_weights(WeightsRequest { actor_id: 2, have_version: 0 }).await.unwrap().into_inner();
    let resumed = weights.message().await.unwrap().expect("the resumed weights at once");
    assert_eq!(resumed.version, summary.updates);
    // A subscriber that already holds the version waits for a newer one; none comes.
    let status = learner.status(StatusRequest {}).await.unwrap().into_inner();
    assert_eq!(
        (status.updates, status.episodes, status.weight_version),
        (summary.updates, summary.episodes, summary.updates)
    );
    stop.request();
    assert!(weights.message().await.unwrap().is_none(), "the stream ends at shutdown");
    let resumed_summary = running.wait().await.unwrap();
    assert_eq!(resumed_summary.stop_reason, StopReason::Signal);
    assert_eq!(resumed_summary.updates, summary.updates);
    assert_eq!(resumed_summary.episodes, summary.episodes);
    assert_eq!(resumed_summary.mean_return_last_window, summary.mean_return_last_window);
    assert_eq!(read_summary(run_dir)["stop_reason"], "signal");
    // The episode log was appended to, not restarted (one header).
    assert_eq!(episode_rows(run_dir).len() as u64, summary.episodes);
}

fn config_for_resume(replay: std::net::SocketAddr) -> RunConfig {
    config(replay, &["learner.episode_budget=1000"])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resume_without_a_checkpoint_is_an_error() {
    let run_dir = tempfile::tempdir().unwrap();
    let (replay, _controls) = fake_replay::start(4).await;
    let error = learner::start(config(replay, &[]), run_dir.path(), true, StopHandle::new()).await.unwrap_err();
    assert!(format!("{error:#}").contains("no checkpoint to resume from"), "{error:#}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_replay_is_an_error_after_the_timeout() {
    let run_dir = tempfile::tempdir().unwrap();
    // A port nobody listens on: bound, then closed.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let config = config(closed, &["learner.replay_timeout_s=0.3"]);
    let error = learner::run(config, run_dir.path(), false, StopHandle::new()).await.unwrap_err();
    let message = format!("{error:#}");
    assert!(
        message.contains(&format!("replay shards [\"{closed}\"]"))
            && message.contains("replay_timeout_s")
            && message.contains(&format!("{closed}: cannot connect")),
        "{message}"
    );
    assert!(!run_dir.path().join("learner-summary.json").exists());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_update_bound_stops_a_run() {
    let run_dir = tempfile::tempdir().unwrap();
    let (replay, controls) = fake_replay::start(4).await;
    controls.gate.send_replace(true);
    let config = config(replay, &["learner.updates_max=7"]);
    let summary = learner::run(config, run_dir.path(), false, StopHandle::new()).await.unwrap();
    assert_eq!(summary.stop_reason, StopReason::UpdatesMax);
    assert_eq!(summary.updates, 7);
    assert_eq!(summary.weight_version, 6);
    assert_eq!(summary.episodes, 0);
    assert_eq!(summary.mean_return_last_window, None);
    let json = read_summary(run_dir.path());
    assert_eq!(json["stop_reason"], "updates_max");
    assert!(json["mean_return_last_window"].is_null());
    let kept: Vec<u64> =
        list_checkpoints(&run_dir.path().join("checkpoints")).unwrap().into_iter().map(|c| c.0).collect();
    assert_eq!(kept, vec![5, 7]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_wall_time_stops_a_run_and_validation_keeps_the_best_policy() {
    let (run_dir, config, _) = validated_run(&["learner.validate_metre_cost=0.01"]).await;
    assert_eq!(read_summary(run_dir.path())["stop_reason"], "wall_time");
    assert!(read_summary(run_dir.path())["average"].is_null(), "learner.final_average_rounds is 1");
    assert!(!run_dir.path().join("average").exists());
    let log = std::fs::read_to_string(run_dir.path().join("validation.csv")).unwrap();
    let rows: Vec<&str> = log.lines().skip(1).collect();
    assert!(rows.len() >= 2, "{log}");
    let is_best = |row: &str| row.split(',').nth(7) == Some("1");
    assert!(is_best(rows[0]), "the first round is the best so far: {log}");
    assert!(log.starts_with(
        "updates,elapsed_s,coverage_mean,coverage_worst,collision_rate,metres_mean,score,best,env_steps\n"
    ));
    for row in &rows {
        // score = coverage - collisions - 0.01 x metres (the CSV's rounding aside).
        let f: Vec<f64> = row.split(',').map(|v| v.parse().unwrap()).collect();
        assert!(f[5] > 0.0, "the robot drove: {row}");
        assert!((f[6] - (f[2] - f[4] - 0.01 * f[5])).abs() < 1e-4, "{row}");
    }
    // best/ holds exactly one checkpoint: the best round's, which loads as an agent.
    let best = list_checkpoints(&run_dir.path().join("best")).unwrap();
    assert_eq!(best.len(), 1);
    let best_updates: Vec<u64> =
        rows.iter().filter(|r| is_best(r)).map(|r| r.split(',').next().unwrap().parse().unwrap()).collect();
    assert_eq!(best[0].0, *best_updates.last().unwrap());
    load_agent(&config, &best[0].1);
    // rounds/ holds the newest 2 rounds' policies, whichever was best.
    let round_updates: Vec<u64> = rows.iter().map(|r| r.split(',').next().unwrap().parse().unwrap()).collect();
    let rounds: Vec<u64> = list_checkpoints(&run_dir.path().join("rounds")).unwrap().into_iter().map(|c| c.0).collect();
    assert_eq!(rounds, round_updates[round_updates.len() - 2..].to_vec(), "{log}");
    for (_, path) in list_checkpoints(&run_dir.path().join("rounds")).unwrap() {
        load_agent(&config, &path);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_average_policy_is_the_mean_of_the_newest_rounds() {
    use ddpg::burn::module::Module;
    // A margin of 10 keeps the mean whatever it scores.
    let overrides = ["learner.final_average_rounds=2", "learner.final_average_margin=10"];
    let (run_dir, config, summary) = validated_run(&overrides).await;
    let average = summary.average.clone().expect("validation rounds were done");
    assert_eq!(average.rounds, 2);
    assert!(average.kept && average.best_round_score.is_some(), "{average:?}");
    assert!(!run_dir.path().join("average-rejected").exists());
    let v = average.validation;
    assert!((0.0..=1.0).contains(&v.coverage_mean) && v.metres_mean > 0.0, "{average:?}");
    let json = read_summary(run_dir.path());
    assert_eq!(json["average"]["rounds"], 2);
    // serde_json's default float parser may be 1 ULP off (no `float_roundtrip` feature).
    let metres = json["average"]["metres_mean"].as_f64().expect("metres_mean is a number");
    assert!((metres - v.metres_mean).abs() <= 1e-12 * v.metres_mean, "the validation's numbers, flattened: {metres}");
    assert_eq!(json["average"]["last_round_updates"], average.last_round_updates);
    // rounds/ holds the round actors; average/ exactly one
    // checkpoint, tagged with the final update count.
    let rounds = list_checkpoints(&run_dir.path().join("rounds")).unwrap();
    assert_eq!(rounds.len(), 2);
    assert_eq!((average.first_round_updates, average.last_round_updates), (rounds[0].0, rounds[1].0));
    let kept = list_checkpoints(&run_dir.path().join("average")).unwrap();
    assert_eq!(kept.len(), 1);
    assert_eq!(kept[0].0, summary.updates);
    let load = |path: &Path| load_agent(&config, path);
    let actors: Vec<_> = rounds.iter().map(|(_, path)| load(path).actor().valid()).collect();
    let expected = Policy::from_actor(&config.agent, &ddpg::average_modules(&actors).unwrap(), 0);
    let act = |policy: Policy| probe_actions(&config, policy);
    let got = act(load(&kept[0].1).policy());
    assert_eq!(got, act(expected), "average/ holds the mean of the two round actors");
    assert_ne!(got, act(load(&rounds[1].1).policy()), "and not the newest round's own");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_average_that_validates_worse_than_the_best_round_is_set_aside() {
    // A margin of -10 asks the mean to beat the best round by 10, more than a score can: it is
    // rejected. An average/ left by an earlier end of the run must not stay the run's policy.
    let run_dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(run_dir.path().join("average")).unwrap();
    std::fs::write(run_dir.path().join("average").join("ckpt-000000000001.bin"), b"stale").unwrap();
    // Nor a final/ once the final selection is off (learner.final_select_episodes 0).
    std::fs::create_dir_all(run_dir.path().join("final")).unwrap();
    std::fs::write(run_dir.path().join("final").join("ckpt-000000000001.bin"), b"stale").unwrap();
    let overrides = ["learner.final_average_rounds=2", "learner.final_average_margin=-10"];
    let (run_dir, _, summary) = validated_run_in(run_dir, &overrides).await;
    let average = summary.average.clone().expect("validation rounds were done");
    assert!(!average.kept, "{average:?}");
    // The score compared with is the best of validation.csv's rounds.
    let log = std::fs::read_to_string(run_dir.path().join("validation.csv")).unwrap();
    let column = learner::validate::HEADER.split(',').position(|c| c == "score").unwrap();
    let score = |row: &str| row.split(',').nth(column).unwrap().parse::<f64>().unwrap();
    let best = log.lines().skip(1).map(score).fold(f64::MIN, f64::max);
    assert!((average.best_round_score.expect("rounds were scored") - best).abs() < 1e-4, "{average:?} vs {best}");
    let json = read_summary(run_dir.path());
    assert_eq!(json["average"]["kept"], false);
    assert!(!run_dir.path().join("average").exists(), "the stale average/ is gone");
    assert!(!run_dir.path().join("final").exists() && json["final"].is_null(), "and the stale final/");
    let rejected = list_checkpoints(&run_dir.path().join("average-rejected")).unwrap();
    assert_eq!(rejected.len(), 1);
    assert_eq!(rejected[0].0, summary.updates);
    assert_eq!(list_checkpoints(&run_dir.path().join("best")).unwrap().len(), 1, "best/ is the run's policy");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_final_selection_writes_the_pick_among_mean_best_and_rounds() {
    // The tiny run keeps 3 rounds; the candidates are their mean, the best round and the round
    // actors that are not the best one, scored on 3 rooms of their own.
    let overrides =
        ["learner.final_average_rounds=3", "learner.validate_rounds_kept=3", "learner.final_select_episodes=3"];
    let (run_dir, config, summary) = validated_run(&overrides).await;
    let dir = run_dir.path();
    let picked = summary.final_policy.clone().expect("validation rounds were done");
    let text = std::fs::read_to_string(dir.join("final-selection.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(learner::FINAL_SELECTION_HEADER));
    let column = |name: &str| learner::FINAL_SELECTION_HEADER.split(',').position(|c| c == name).unwrap();
    let rows: Vec<Vec<String>> = lines.map(|l| l.split(',').map(str::to_string).collect()).collect();
    assert_eq!(rows.len(), picked.candidates as usize, "{text}");
    let names: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(&names[..2], ["mean", "best"], "{text}");
    assert!(names[2..].iter().all(|n| *n == "round") && rows.len() >= 3, "{text}");
    let number = |row: &Vec<String>, name: &str| row[column(name)].parse::<f64>().unwrap();
    let chosen: Vec<&Vec<String>> = rows.iter().filter(|r| r[column("chosen")] == "1").collect();
    assert_eq!(chosen.len(), 1, "{text}");
    let chosen = chosen[0];
    assert_eq!(chosen[column("eligible")], "1");
    assert_eq!(chosen[0], picked.candidate);
    assert_eq!(number(chosen, "round_updates") as u64, picked.round_updates);
    // The rule, on the logged numbers: eligible = the fewest collisions and coverage within the
    // slack of the best such; the pick drives least per coverage among them.
    let fewest = rows.iter().map(|r| number(r, "collision_rate")).fold(f64::MAX, f64::min);
    let safest: Vec<&Vec<String>> = rows.iter().filter(|r| number(r, "collision_rate") <= fewest).collect();
    let top = safest.iter().map(|r| number(r, "coverage_mean")).fold(f64::MIN, f64::max);
    for row in &rows {
        let eligible = number(row, "collision_rate") <= fewest
            && number(row, "coverage_mean") >= top - config.learner.final_select_coverage_slack - 1e-5;
        assert_eq!(row[column("eligible")] == "1", eligible, "{row:?} in {text}");
        if eligible {
            assert!(number(row, "per_metre") <= number(chosen, "per_metre") + 1e-4, "{row:?} in {text}");
        }
    }
    let json = read_summary(dir);
    assert_eq!(json["final"]["candidate"], picked.candidate.as_str());
    assert_eq!(json["final"]["episodes"], 3);
    // final/ holds exactly one checkpoint, tagged with the final update count, whose actor is the
    // pick's: the best round's in best/, the mean's in average/ or average-rejected/, a round's
    // in rounds/.
    let kept = list_checkpoints(&dir.join("final")).unwrap();
    assert_eq!(kept.len(), 1);
    assert_eq!(kept[0].0, summary.updates);
    let source = match picked.candidate.as_str() {
        "best" => list_checkpoints(&dir.join("best")).unwrap().pop().unwrap().1,
        "mean" => {
            let folder = if summary.average.as_ref().unwrap().kept { "average" } else { "average-rejected" };
            list_checkpoints(&dir.join(folder)).unwrap().pop().unwrap().1
        }
        _ => {
            let rounds = list_checkpoints(&dir.join("rounds")).unwrap();
            rounds.into_iter().find(|(u, _)| *u == picked.round_updates).expect("the round is kept").1
        }
    };
    let act = |path: &Path| probe_actions(&config, load_agent(&config, path).policy());
    assert_eq!(act(&kept[0].1), act(&source));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_finished_run_is_not_trained_again_by_resume_if_checkpoint() {
    use std::io::{BufRead, BufReader};
    let (run_dir, config, summary) = validated_run(&[]).await;
    let dir = run_dir.path();
    assert_eq!(learner::finished_run(dir).unwrap().as_deref(), Some("wall_time"));
    let config_file = dir.join("run.toml");
    std::fs::write(&config_file, &config.resolved_toml).unwrap();
    let summary_before = std::fs::read(dir.join("learner-summary.json")).unwrap();
    let checkpoints_before = list_checkpoints(&dir.join("checkpoints")).unwrap();

    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["--config", config_file.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()])
        .arg("--resume-if-checkpoint")
        .env("RUST_LOG", "info")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Logs go to stdout or stderr: read both for the line.
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    for pipe in [
        Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stderr.take().unwrap()),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
    loop {
        let line =
            rx.recv_timeout(deadline.saturating_duration_since(std::time::Instant::now())).expect("the idle line");
        if line.contains("the run is finished") {
            assert!(line.contains("wall_time"), "{line}");
            break;
        }
    }
    // Idle: it neither trains nor rewrites anything, and stops on SIGTERM with exit 0.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    assert!(child.try_wait().unwrap().is_none(), "it waits for a signal");
    assert!(std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    assert_eq!(std::fs::read(dir.join("learner-summary.json")).unwrap(), summary_before);
    assert_eq!(list_checkpoints(&dir.join("checkpoints")).unwrap(), checkpoints_before);
    assert_eq!(checkpoints_before.last().unwrap().0, summary.updates);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_time_to_target_is_recorded_and_can_stop_the_run() {
    let run_dir = tempfile::tempdir().unwrap();
    let (replay, controls) = fake_replay::start(4).await;
    controls.gate.send_replace(true);
    // A target every round meets (any coverage, collisions allowed, and the nearest-frontier
    // explorer's per-metre... which a barely trained policy may miss: no per-metre condition).
    let config = config(
        replay,
        &[
            "learner.wall_time_max_s=60",
            "learner.validate_episodes=2",
            "learner.validate_every_updates=100",
            "episode.max_steps=20",
            "learner.target_coverage=0.0",
            "learner.target_collision_rate=1.0",
            "learner.target_per_metre_of=\"\"",
            "learner.stop_at_target=true",
        ],
    );
    let started = std::time::Instant::now();
    let summary = learner::run(config, run_dir.path(), false, StopHandle::new()).await.unwrap();
    assert_eq!(summary.stop_reason, StopReason::Target);
    assert!(started.elapsed().as_secs_f64() < 30.0, "stopped at the first round, not at the wall time");
    let json = read_summary(run_dir.path());
    assert_eq!(json["stop_reason"], "target");
    let reached = &json["target"]["reached"];
    assert_eq!(reached["updates"], 100, "the first round, at learner.validate_every_updates: {json}");
    assert!(reached["train_seconds"].as_f64().unwrap() > 0.0, "{json}");
    assert!(reached["env_steps"].as_u64().unwrap() >= 1000, "replay's inserts at the round: {json}");
    assert!(json["target"]["per_metre"].is_null(), "{json}");
    let log = std::fs::read_to_string(run_dir.path().join("validation.csv")).unwrap();
    assert!(log.starts_with(learner::validate::HEADER) && log.lines().count() >= 2, "{log}");

    // With the explorer's per-metre condition its figure is in the summary.
    let (dir, _, summary) = validated_run(&["learner.target_per_metre_of=\"frontier-nearest\""]).await;
    let json = read_summary(dir.path());
    let least = json["target"]["per_metre"].as_f64().expect("the explorer's coverage per metre");
    assert!(least > 0.0, "{json}");
    assert_eq!(json["target"]["coverage"], 0.95);
    assert_eq!(summary.target.as_ref().unwrap().target.per_metre, Some(least));
}
