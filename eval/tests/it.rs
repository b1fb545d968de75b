//! Evaluation: episode bookkeeping against scripted controllers, aggregates, figures and the CLI.

use eval::{figures, run_episode, summarize, EpisodeSpec};
use sim::config::SimConfig;
use sim::env::{Env, MapSource, Start, World};
use sim::explore::Explorer;
use sim::grid::GroundTruth;
use sim::robot::pose;
use std::process::Command;

/// A `w x h` metre room inside 0.2 m walls, 0.1 m cells, origin at the inner corner.
fn room(w: f64, h: f64) -> GroundTruth {
    let (cw, ch) = ((w / 0.1).round() as usize + 4, (h / 0.1).round() as usize + 4);
    let occupied =
        (0..cw * ch).map(|i| (i % cw) < 2 || (i / cw) < 2 || (i % cw) >= cw - 2 || (i / cw) >= ch - 2).collect();
    GroundTruth::new("room", cw, ch, 0.1, [-0.2, -0.2], occupied).unwrap()
}

/// Turns on the spot at full rate.
struct Spin;
impl Explorer for Spin {
    fn name(&self) -> &'static str {
        "spin"
    }
    fn reset(&mut self, _: &Env, _: u64) {}
    fn act(&mut self, env: &Env) -> [f32; 2] {
        [0.0, env.config().robot.w_max_radps as f32]
    }
}

/// Does nothing: bumped after `bump_identical_poses` periods.
struct Still;
impl Explorer for Still {
    fn name(&self) -> &'static str {
        "still"
    }
    fn reset(&mut self, _: &Env, _: u64) {}
    fn act(&mut self, _: &Env) -> [f32; 2] {
        [0.0, 0.0]
    }
}

fn spec(truth: GroundTruth, config: &SimConfig, x: f64, y: f64, figure: bool) -> EpisodeSpec {
    EpisodeSpec {
        group: "room".into(),
        map: "room".into(),
        source: MapSource::Fixed(World::new(truth, config.robot.radius_m)),
        start_label: "fixed".into(),
        start: Start::Pose(pose(x, y, 0.0)),
        seed: 3,
        figure,
        record: None,
        trace: false,
    }
}

#[test]
fn spinning_in_a_room_within_laser_range_sees_all_of_it() {
    // 2 x 2 m: every free cell is within 4.095 m of the centre. The laser covers 240 degrees, so
    // the blind 120 degrees need 120 / (0.4 rad/s * 1 s) = 5.2 -> 6 turns; at step 0 it has not
    // turned yet.
    let config = SimConfig::default();
    let result = run_episode(&config, &spec(room(2.0, 2.0), &config, 1.0, 1.0, true), &mut Spin).unwrap();
    assert_eq!(result.end, "explored");
    assert!(result.coverage >= 0.99, "{}", result.coverage);
    assert_eq!(result.distance_m, 0.0);
    assert_eq!(result.collisions, 0);
    assert!(!result.collided);
    let t99 = result.steps_to_99.expect("reached 99 %");
    assert!((3..=6).contains(&t99), "steps to 99 %: {t99}");
    assert_eq!(t99, result.steps, "the explored rule ends the episode at 99 %");
    assert!(result.steps_to_90.unwrap() <= t99);
    let png = result.figure_png.expect("figure asked for");
    assert_eq!(&png[1..4], b"PNG");
    assert!(result.steps_csv.is_none(), "no trace asked for");

    // Traced: a row per step, turning 0.4 rad per step on the spot; no frontier features here.
    let mut traced = spec(room(2.0, 2.0), &config, 1.0, 1.0, false);
    traced.trace = true;
    let rows = run_episode(&config, &traced, &mut Spin).unwrap().steps_csv.expect("trace asked for");
    let rows: Vec<Vec<&str>> = rows.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len() as u32, result.steps);
    for (k, r) in rows.iter().enumerate() {
        let theta: f64 = r[6].parse().unwrap();
        assert!((theta - 0.4 * (k + 1) as f64).abs() < 1e-3, "step {}: theta {theta}", k + 1);
        assert_eq!((r[7], r[8], r[11]), ("0.0000", "0.4000", "0.0000"));
        assert_eq!(&r[14..], ["", "", ""]);
    }
}

#[test]
fn standing_still_is_a_bump_and_counts_as_a_collision() {
    let config = SimConfig::default();
    let result = run_episode(&config, &spec(room(8.0, 6.0), &config, 4.0, 3.0, false), &mut Still).unwrap();
    assert_eq!(result.end, "bumped");
    assert_eq!(result.steps, config.episode.bump_identical_poses - 1);
    assert!(result.collided);
    assert!(result.coverage < 0.9);
    assert_eq!(result.steps_to_99, None);
    assert!(result.figure_png.is_none());
}

#[test]
fn episode_numbers_equal_stepping_the_env_by_hand() {
    let config = SimConfig::default();
    let truth = room(6.0, 4.0);
    let s = spec(truth.clone(), &config, 3.0, 2.0, false);
    let mut explorer = sim::explore::RandomWalk::default();
    let result = run_episode(&config, &s, &mut explorer).unwrap();
    let mut env = Env::with_map(&config, truth);
    env.reset(s.seed, &s.start).unwrap();
    let mut explorer = sim::explore::RandomWalk::default();
    explorer.reset(&env, s.seed);
    let (mut total, mut metres_95) = (0.0, None);
    while env.episode().end.is_none() {
        total += env.step(explorer.act(&env)).unwrap().reward;
        if metres_95.is_none() && env.coverage() >= 0.95 {
            metres_95 = Some(env.episode().distance_m);
        }
    }
    assert!(metres_95.is_some_and(|m| m > 0.0), "the walk drives to 95 %: {metres_95:?}");
    assert_eq!(result.metres_to_95, metres_95);
    assert_eq!(result.steps, env.episode().steps);
    assert!((result.return_sum - total).abs() < 1e-9);
    assert_eq!(result.coverage, env.coverage());
    assert_eq!(result.distance_m, env.episode().distance_m);
}

#[test]
fn summaries_aggregate_per_group() {
    let config = SimConfig::default();
    let a = run_episode(&config, &spec(room(2.0, 2.0), &config, 1.0, 1.0, false), &mut Spin).unwrap();
    let b = run_episode(&config, &spec(room(8.0, 6.0), &config, 4.0, 3.0, false), &mut Still).unwrap();
    let s = summarize(&[a.clone(), b.clone()]);
    assert_eq!(s.len(), 1);
    let g = &s[0];
    assert_eq!(g.episodes, 2);
    assert!((g.coverage_mean - 0.5 * (a.coverage + b.coverage)).abs() < 1e-12);
    assert_eq!(g.coverage_worst, b.coverage);
    assert_eq!(g.collision_rate, 0.5);
    assert_eq!(g.reached_99, 0.5);
    assert_eq!(g.steps_to_99_mean, Some(a.steps_to_99.unwrap() as f64));
    // Only the spin reaches 95 %, without driving.
    assert_eq!((a.metres_to_95, b.metres_to_95), (Some(0.0), None));
    assert_eq!((g.metres_to_95_mean, g.metres_after_95_mean), (Some(0.0), Some(0.0)));
    let table = eval::summary_table("x", &s);
    assert!(table.contains("room") && table.contains("50.0%"), "{table}");
    let csv = eval::episodes_csv(&[a, b]);
    assert_eq!(csv.lines().count(), 3);
}

#[test]
fn training_curve_is_a_png_of_the_right_size() {
    let episodes: Vec<(f64, f64)> = (0..120).map(|i| (i as f64 * 0.5 - 10.0, (i as f64 / 120.0).min(1.0))).collect();
    let png = figures::training_curve_png(&episodes, 50).unwrap();
    let decoder = png::Decoder::new(std::io::Cursor::new(&png));
    let reader = decoder.read_info().unwrap();
    assert_eq!((reader.info().width, reader.info().height), (900, 600));
    assert!(figures::training_curve_png(&[], 50).is_err());
    let avg = figures::moving_average(&[1.0, 2.0, 3.0, 4.0], 2);
    assert_eq!(avg, vec![1.0, 1.5, 2.5, 3.5]);
}

fn eval_bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_eval"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

#[test]
fn cli_writes_tables_files_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("random");
    let run = eval_bin()
        .args(["run", "--controller", "random", "--maps", "simple,heldout", "--heldout", "1", "--episodes", "1"])
        .args(["--set", "episode.max_steps=40", "--record", "1", "--trace", "--quiet", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("random") && stdout.contains("simple") && stdout.contains("heldout"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 3, "{csv}"); // paper start + 1 random on simple, 1 held-out
    assert!(csv.contains(",paper,"));
    assert_eq!(std::fs::read_to_string(out.join("episodes.jsonl")).unwrap().lines().count(), 3);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["groups"].as_array().unwrap().len(), 2);
    let figures: Vec<_> = std::fs::read_dir(out.join("figures")).unwrap().collect();
    assert_eq!(figures.len(), 2, "one per map group");
    for f in figures {
        assert!(f.unwrap().metadata().unwrap().len() > 1000);
    }

    // --trace: one row per step of every episode, each episode's last row its final coverage.
    let steps = std::fs::read_to_string(out.join("steps.csv")).unwrap();
    let columns = eval::STEPS_CSV_HEADER.trim_end().split(',').count();
    assert_eq!(columns, 17);
    assert!(steps.starts_with(eval::STEPS_CSV_HEADER));
    for episode in csv.lines().skip(1) {
        let e: Vec<&str> = episode.split(',').collect();
        let (map, seed, coverage, n): (&str, &str, &str, usize) = (e[1], e[3], e[7], e[9].parse().unwrap());
        let rows: Vec<Vec<&str>> =
            steps.lines().map(|l| l.split(',').collect::<Vec<_>>()).filter(|r| r[0] == map && r[2] == seed).collect();
        assert_eq!(rows.len(), n, "{map} {seed}");
        for (k, r) in rows.iter().enumerate() {
            assert_eq!(r.len(), columns);
            assert_eq!(r[3], (k + 1).to_string(), "steps in order");
            assert!(!r[16].is_empty(), "the default config's frontier features");
        }
        assert_eq!(rows[n - 1][10], coverage, "{map} {seed}");
    }

    // --record 1: the first episode of each group, readable back with its steps.
    let recordings: Vec<_> = std::fs::read_dir(out.join("recordings")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(recordings.len(), 2, "{recordings:?}");
    for path in &recordings {
        let info = recording::read_info(path).unwrap();
        assert!(info.channels.iter().any(|c| c.topic == "/scan" && c.message_count > 1), "{info}");
    }

    // report: one markdown row from the folder, its numbers those of summary.json.
    let report = eval_bin().arg("report").arg(format!("random walk={}", out.display())).output().unwrap();
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    let table = String::from_utf8_lossy(&report.stdout);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 3, "{table}");
    assert!(lines[0].contains("simple: mean / worst cov, coll, m, %/m"), "{table}");
    let simple = &summary["groups"][0];
    let cell = format!(
        " {:.1} / {:.1} %, {:.0} %, {:.0} m, {:.2} |",
        100.0 * simple["coverage_mean"].as_f64().unwrap(),
        100.0 * simple["coverage_worst"].as_f64().unwrap(),
        100.0 * simple["collision_rate"].as_f64().unwrap(),
        simple["distance_mean_m"].as_f64().unwrap(),
        simple["coverage_pct_per_m"].as_f64().unwrap()
    );
    assert!(lines[2].starts_with(&format!("| random walk |{cell}")), "{table}\nexpected {cell}");
    assert!(lines[2].ends_with(" - |"), "no training time: {table}");

    let csv_path = dir.path().join("episodes.csv");
    let mut text =
        String::from("actor_id,env_id,episode_id,return,coverage,steps,end_reason,policy_version,distance_m\n");
    for i in 0..30 {
        text.push_str(&format!("0,0,{i},{},{},10,step_limit,0,1.0\n", i as f64, 0.5));
    }
    std::fs::write(&csv_path, text).unwrap();
    let png = dir.path().join("curve.png");
    let curve = eval_bin().args(["curve", "--episodes"]).arg(&csv_path).arg("--out").arg(&png).output().unwrap();
    assert!(curve.status.success(), "{}", String::from_utf8_lossy(&curve.stderr));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

#[test]
fn cli_rejects_bad_input_with_a_clear_message() {
    let bad = eval_bin().args(["run", "--controller", "teleport", "--quiet"]).output().unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("teleport"));
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("e.csv");
    std::fs::write(&csv, "return,coverage\n1.0,0.5\nx,0.5\n").unwrap();
    let out = eval_bin().args(["curve", "--episodes"]).arg(&csv).args(["--out", "/dev/null"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3"), "{err}");
    let no_out = eval_bin().args(["run", "--controller", "random", "--trace", "--quiet"]).output().unwrap();
    assert!(!no_out.status.success());
    assert!(String::from_utf8_lossy(&no_out.stderr).contains("--trace needs --out"));
    let missing = eval_bin().args(["run", "--run", "/nonexistent/run", "--quiet"]).output().unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("/nonexistent/run"));
    // A group's start seeds are numbered within a block: more episodes than it holds are refused.
    for (flag, value) in [("--heldout", "100001"), ("--episodes", "100000")] {
        let big = eval_bin().args(["run", "--controller", "random", "--quiet", flag, value]).output().unwrap();
        assert!(!big.status.success());
        let err = String::from_utf8_lossy(&big.stderr);
        assert!(err.contains(flag) && err.contains("100000"), "{err}");
    }
}

#[test]
fn the_follower_drives_and_needs_the_features() {
    let out = eval_bin()
        .args(["run", "--controller", "follower", "--maps", "simple", "--episodes", "1", "--quiet"])
        .args(["--set", "episode.max_steps=60"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let plain = String::from_utf8_lossy(&out.stdout);
    assert!(plain.contains("follower") && plain.contains("simple"), "{plain}");
    let off = eval_bin()
        .args(["run", "--controller", "follower", "--quiet", "--set", "observation.frontier=false"])
        .args(["--set", "observation.previous_action=false", "--set", "agent.obs_dim=50"])
        .args(["--set", "reward.frontier_progress=0", "--set", "observation.frontier_goal=\"nearest\""])
        .args(["--set", "agent.guide_weight=0", "--set", "agent.guide_q_filter=false"])
        .output()
        .unwrap();
    assert!(!off.status.success());
    let error = String::from_utf8_lossy(&off.stderr);
    assert!(error.contains("--controller follower") && error.contains("needs observation.frontier = true"), "{error}");
}

#[test]
fn every_simulator_section_is_a_known_run_file_section() {
    for section in sim::config::SIM_SECTIONS {
        assert!(
            proto::sections::ALL_SECTIONS.contains(section),
            "{section} missing from proto::sections::ALL_SECTIONS"
        );
    }
}

#[test]
fn several_checkpoints_are_evaluated_as_the_mean_of_their_actors() {
    let dir = tempfile::tempdir().unwrap();
    let config_path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/default.toml"));
    let config = run::RunConfig::load(config_path, &[]).unwrap();
    std::fs::write(dir.path().join("learner-config.toml"), &config.resolved_toml).unwrap();
    // Two points of one training: the same network after 1 and after 3 updates.
    let mut agent = ddpg::Agent::new(&config.agent, &config.noise).unwrap();
    let (obs, act) = (config.agent.obs_dim, config.agent.action_dim);
    let mut batch = ddpg::Minibatch::with_capacity(8, obs, act);
    for i in 0..8 {
        let o: Vec<f32> = (0..obs).map(|j| ((i * obs + j) % 7) as f32 / 7.0).collect();
        batch.push(&o, &vec![0.1; act], i as f32 / 8.0, &o, false);
    }
    let mut paths = Vec::new();
    for updates in [1, 3] {
        while agent.update_count() < updates {
            agent.update(&batch);
        }
        let checkpoint = run::checkpoint::LearnerCheckpoint {
            updates,
            episodes: 0,
            train_seconds: 0.0,
            window: Vec::new(),
            agent: agent.checkpoint_bytes().unwrap(),
        };
        paths.push(run::checkpoint::write_checkpoint(&dir.path().join("rounds"), &checkpoint, 5).unwrap());
    }
    let run = |checkpoints: &[&std::path::PathBuf]| {
        let mut c = eval_bin();
        c.args(["run", "--run"]).arg(dir.path());
        for p in checkpoints {
            c.arg("--checkpoint").arg(p);
        }
        c.args(["--maps", "simple", "--episodes", "0", "--set", "episode.max_steps=5", "--format", "csv", "--quiet"]);
        c.output().unwrap()
    };
    let mean = run(&[&paths[0], &paths[1]]);
    let stderr = String::from_utf8_lossy(&mean.stderr);
    assert!(mean.status.success(), "{stderr}");
    assert!(stderr.contains("the mean of 2 checkpoints' weights") && stderr.contains("policy version 3"), "{stderr}");
    let (one, other) = (run(&[&paths[0]]), run(&[&paths[1]]));
    assert!(String::from_utf8_lossy(&one.stderr).contains("policy version 1"));
    // The mean drives the paper's start like neither end point (5 steps of other actions).
    let rows = |o: &std::process::Output| String::from_utf8_lossy(&o.stdout).lines().nth(1).unwrap().to_string();
    assert_ne!(rows(&mean), rows(&one), "the mean is not the first checkpoint");
    assert_ne!(rows(&mean), rows(&other), "the mean is not the second checkpoint");
    // Without --checkpoint, --run takes the run's final/ policy, else its average/ one, else its
    // best/ one.
    for (sub, path) in [("best", &paths[0]), ("average", &paths[1]), ("final", &paths[0])] {
        std::fs::create_dir_all(dir.path().join(sub)).unwrap();
        std::fs::copy(path, dir.path().join(sub).join(path.file_name().unwrap())).unwrap();
    }
    let default = run(&[]);
    assert!(String::from_utf8_lossy(&default.stderr).contains("policy version 1"), "final/ first");
    std::fs::remove_dir_all(dir.path().join("final")).unwrap();
    let default = run(&[]);
    assert!(String::from_utf8_lossy(&default.stderr).contains("policy version 3"), "then average/");
    std::fs::remove_dir_all(dir.path().join("average")).unwrap();
    let default = run(&[]);
    assert!(String::from_utf8_lossy(&default.stderr).contains("policy version 1"), "then best/");
    // A checkpoint of another network is refused, naming the file.
    let mut narrow = config.agent.clone();
    narrow.actor_hidden_sizes = [16, 16];
    let bytes = ddpg::Agent::new(&narrow, &config.noise).unwrap().checkpoint_bytes().unwrap();
    let checkpoint = run::checkpoint::LearnerCheckpoint {
        updates: 9,
        episodes: 0,
        train_seconds: 0.0,
        window: Vec::new(),
        agent: bytes,
    };
    let bad = run::checkpoint::write_checkpoint(&dir.path().join("other"), &checkpoint, 1).unwrap();
    let refused = run(&[&paths[0], &bad]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains(&bad.display().to_string()));
}

#[test]
fn a_folder_of_finer_map_files_is_one_group_run_on_the_sims_grid() {
    let dir = tempfile::tempdir().unwrap();
    let maps = dir.path().join("rooms-0.05");
    std::fs::create_dir_all(&maps).unwrap();
    let procedural = SimConfig::default().world.procedural;
    for i in 0..2u64 {
        let truth = sim::maps::procedural(&procedural, 0.05, sim::seed::held_out_seed(1, i)).unwrap();
        sim::ros_map::save_ros_map(&truth, &maps, &format!("heldout-{i}")).unwrap();
    }
    let out = dir.path().join("out");
    let run = eval_bin()
        .args(["run", "--controller", "frontier-gain", "--episodes", "1", "--quiet", "--maps"])
        .arg(&maps)
        .args(["--set", "episode.max_steps=40", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let csv = std::fs::read_to_string(out.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "one episode per map: {csv}");
    assert!(csv.contains("rooms-0.05") && csv.contains("heldout-0") && csv.contains("heldout-1"), "{csv}");
    let report = eval_bin()
        .args(["report", "--long", "setting,controller"])
        .arg(format!("rooms at 0.05 m|frontier-gain={}", out.display()))
        .output()
        .unwrap();
    assert!(report.status.success(), "{}", String::from_utf8_lossy(&report.stderr));
    let table = String::from_utf8_lossy(&report.stdout);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 3, "{table}");
    assert!(lines[0].starts_with("| setting | controller | mean / worst coverage | collisions |"), "{table}");
    assert!(lines[2].starts_with("| rooms at 0.05 m | frontier-gain | "), "{table}");
    let bad = eval_bin().args(["report", "--long", "a,b"]).arg(format!("one={}", out.display())).output().unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("1 cell(s) for the 2 column(s)"));
}
