//! A recorded episode read back: schemas, channels, counts, timestamps and contents against the
//! episode that produced it.

use super::{meta, record_episode, sim_config, temp_dir, State};
use base64::Engine;
use recording::messages::StepMessage;
use recording::{read_info, read_messages, topics, RecordedMessage, RecorderConfig};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};

const STEP_S: f64 = 0.25;

fn expected_time_ns(start_ns: u64, step_index: usize) -> u64 {
    start_ns + (step_index as f64 * STEP_S * 1e9).round() as u64
}

/// States (0 = after reset) at which the grid and path are expected.
fn grid_states(grid_every_steps: u32, last: usize, ended: bool) -> Vec<usize> {
    (0..=last)
        .filter(|&k| k == 0 || (grid_every_steps > 0 && k % grid_every_steps as usize == 0) || (ended && k == last))
        .collect()
}

fn json(message: &RecordedMessage) -> Value {
    serde_json::from_slice(&message.data).unwrap_or_else(|e| panic!("{}: not JSON: {e}", message.topic))
}

fn time_of(value: &Value) -> u64 {
    value["timestamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + value["timestamp"]["nsec"].as_u64().unwrap()
}

/// The property names of a schema.
fn properties(schema: &Value) -> BTreeSet<String> {
    schema["properties"].as_object().expect("properties").keys().cloned().collect()
}

fn set(names: &[&str]) -> BTreeSet<String> {
    names.iter().map(|s| s.to_string()).collect()
}

/// Records one episode with `grid_every_steps` and checks everything against it.
fn check(name: &str, grid_every_steps: u32, max_steps: u32, steps_max: u32, seed: u64) -> (usize, bool) {
    let dir = temp_dir(name);
    let path = dir.join("episode.mcap");
    let sim = sim_config(max_steps);
    let config = RecorderConfig { grid_every_steps, max_bytes: 64 << 20 };
    let (states, summary, env) = record_episode(&path, &sim, &config, seed, steps_max).expect("records");
    let last = states.len() - 1;
    let ended = env.episode().end.is_some();
    assert_eq!(summary.path, path);
    assert!(!summary.truncated);
    assert_eq!(summary.last_recorded_step, Some(last as u32));
    assert_eq!(summary.steps_seen, last as u32);
    assert_eq!(summary.episode_end, env.episode().end);
    assert!(!dir.join("episode.mcap.partial").exists(), "partial file left behind");

    let info = read_info(&path).expect("reads back");
    assert_eq!(info.bytes, summary.bytes);
    assert_eq!(info.bytes, std::fs::metadata(&path).unwrap().len());

    // Schemas: Foxglove's names, jsonschema, with Foxglove's fields.
    let schemas: BTreeMap<&str, Value> = info
        .schemas
        .iter()
        .map(|s| {
            assert_eq!(s.encoding, "jsonschema", "{}", s.name);
            let value: Value = serde_json::from_slice(&s.data).expect("schema is JSON");
            assert_eq!(value["title"], s.name.as_str());
            assert_eq!(value["type"], "object");
            (s.name.as_str(), value)
        })
        .collect();
    let names: Vec<&str> = schemas.keys().copied().collect();
    assert_eq!(
        names,
        ["explore.Step", "foxglove.FrameTransform", "foxglove.Grid", "foxglove.LaserScan", "foxglove.PosesInFrame"]
    );
    assert_eq!(
        properties(&schemas["foxglove.LaserScan"]),
        set(&["timestamp", "frame_id", "pose", "start_angle", "end_angle", "ranges", "intensities"])
    );
    assert_eq!(
        properties(&schemas["foxglove.Grid"]),
        set(&[
            "timestamp",
            "frame_id",
            "pose",
            "column_count",
            "cell_size",
            "row_stride",
            "cell_stride",
            "fields",
            "data"
        ])
    );
    assert_eq!(
        properties(&schemas["foxglove.FrameTransform"]),
        set(&["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"])
    );
    assert_eq!(properties(&schemas["foxglove.PosesInFrame"]), set(&["timestamp", "frame_id", "poses"]));
    assert_eq!(schemas["foxglove.Grid"]["properties"]["data"]["contentEncoding"], "base64");

    // Channels: topic -> schema, json, and the counts the episode implies.
    let grids = grid_states(grid_every_steps, last, ended);
    let expected: [(&str, &str, usize); 6] = [
        (topics::SCAN, "foxglove.LaserScan", last + 1),
        (topics::TF, "foxglove.FrameTransform", last + 1),
        (topics::STEP, "explore.Step", last),
        (topics::MAP, "foxglove.Grid", grids.len()),
        (topics::PATH, "foxglove.PosesInFrame", grids.len()),
        (topics::TRUTH, "foxglove.Grid", 1),
    ];
    assert_eq!(info.channels.len(), expected.len());
    for (topic, schema, count) in expected {
        let channel = info.channel(topic).unwrap_or_else(|| panic!("no channel {topic}"));
        assert_eq!(channel.schema_name.as_deref(), Some(schema), "{topic}");
        assert_eq!(channel.message_encoding, "json", "{topic}");
        assert_eq!(channel.message_count, count as u64, "{topic}");
    }
    let start_ns = meta(seed).start_time_ns;
    assert_eq!(info.first_log_time_ns, Some(start_ns));
    assert_eq!(info.last_log_time_ns, Some(expected_time_ns(start_ns, last)));

    // Metadata.
    for (key, value) in [
        ("actor_id", "3"),
        ("env_id", "1"),
        ("episode_id", "17"),
        ("map_name", "simple"),
        ("policy_version", "42"),
        ("step_s", "0.25"),
    ] {
        assert_eq!(info.metadata_value("episode", key), Some(value), "episode.{key}");
    }
    assert_eq!(info.metadata_value("episode", "seed"), Some(seed.to_string().as_str()));
    assert_eq!(info.metadata_value("episode", "start_time_ns"), Some(start_ns.to_string().as_str()));
    assert_eq!(info.metadata_value("recording", "truncated"), Some("false"));
    assert_eq!(info.metadata_value("recording", "last_recorded_step"), Some(last.to_string().as_str()));
    let end = env.episode().end.map_or("none", |e| e.as_str());
    assert_eq!(info.metadata_value("recording", "episode_end"), Some(end));

    // Messages: times monotone in file order; each topic's k-th message at its state's time,
    // the JSON timestamp equal to log and publish time; keys exactly the schema's properties.
    let messages = read_messages(&path).expect("messages");
    assert_eq!(messages.len() as u64, info.message_count);
    assert!(messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns), "log times not monotone");
    let mut by_topic: BTreeMap<&str, Vec<(&RecordedMessage, Value)>> = BTreeMap::new();
    for message in &messages {
        let value = json(message);
        assert_eq!(time_of(&value), message.log_time_ns, "{}", message.topic);
        assert_eq!(message.publish_time_ns, message.log_time_ns);
        let channel = info.channel(&message.topic).unwrap();
        let schema = &schemas[channel.schema_name.as_deref().unwrap()];
        let keys: BTreeSet<String> = value.as_object().unwrap().keys().cloned().collect();
        assert_eq!(keys, properties(schema), "{} keys", message.topic);
        by_topic.entry(message.topic.as_str()).or_default().push((message, value));
    }
    for (topic, list) in &by_topic {
        for (i, (message, _)) in list.iter().enumerate() {
            assert_eq!(message.sequence, i as u32, "{topic} sequence");
        }
    }
    check_scans_and_poses(&by_topic, &states, start_ns);
    check_steps(&by_topic, &states, start_ns);
    check_grids(&by_topic, &grids, &env, start_ns);
    let _ = std::fs::remove_dir_all(&dir);
    (last, ended)
}

fn check_scans_and_poses(by_topic: &BTreeMap<&str, Vec<(&RecordedMessage, Value)>>, states: &[State], start_ns: u64) {
    let beams = states[0].ranges_m.len();
    let fov = sim::config::SimConfig::default().laser.fov_deg.to_radians();
    for (k, ((message, scan), state)) in by_topic[topics::SCAN].iter().zip(states).enumerate() {
        assert_eq!(message.log_time_ns, expected_time_ns(start_ns, k), "scan {k} time");
        assert_eq!(scan["frame_id"], recording::ROBOT_FRAME);
        let ranges: Vec<f64> = scan["ranges"].as_array().unwrap().iter().map(|r| r.as_f64().unwrap()).collect();
        assert_eq!(ranges, state.ranges_m, "scan {k} ranges");
        assert_eq!(ranges.len(), beams);
        assert!((scan["start_angle"].as_f64().unwrap() + 0.5 * fov).abs() < 1e-9);
        assert!((scan["end_angle"].as_f64().unwrap() - 0.5 * fov).abs() < 1e-9);
    }
    for (k, ((message, tf), state)) in by_topic[topics::TF].iter().zip(states).enumerate() {
        assert_eq!(message.log_time_ns, expected_time_ns(start_ns, k), "tf {k} time");
        assert_eq!(tf["parent_frame_id"], recording::MAP_FRAME);
        assert_eq!(tf["child_frame_id"], recording::ROBOT_FRAME);
        let t = state.pose.translation.vector;
        assert_eq!(tf["translation"]["x"].as_f64().unwrap(), t.x);
        assert_eq!(tf["translation"]["y"].as_f64().unwrap(), t.y);
        let (z, w) = (tf["rotation"]["z"].as_f64().unwrap(), tf["rotation"]["w"].as_f64().unwrap());
        let yaw = 2.0 * z.atan2(w);
        let diff = (yaw - state.pose.rotation.angle()).rem_euclid(std::f64::consts::TAU);
        assert!(!(1e-9..=std::f64::consts::TAU - 1e-9).contains(&diff), "tf {k} yaw");
    }
}

fn check_steps(by_topic: &BTreeMap<&str, Vec<(&RecordedMessage, Value)>>, states: &[State], start_ns: u64) {
    let mut return_sum = 0.0;
    for ((message, _), state) in by_topic[topics::STEP].iter().zip(&states[1..]) {
        let step: StepMessage = serde_json::from_slice(&message.data).expect("explore.Step");
        let (outcome, action) = state.outcome.expect("a step");
        return_sum += outcome.reward;
        let k = outcome.info.step_index;
        assert_eq!(step.step_index, k);
        assert_eq!(message.log_time_ns, expected_time_ns(start_ns, k as usize), "step {k} time");
        assert_eq!(step.reward, outcome.reward);
        assert_eq!(step.explored, outcome.info.explored);
        assert_eq!(step.coverage, outcome.info.coverage);
        assert!((step.return_sum - return_sum).abs() < 1e-9);
        assert_eq!([step.action.v_mps as f32, step.action.w_radps as f32], action);
        assert_eq!(
            (step.terminal, step.truncated, step.blocked),
            (outcome.terminal, outcome.truncated, outcome.info.blocked)
        );
        assert_eq!(step.end.as_deref(), outcome.info.end.map(|e| e.as_str()));
    }
}

fn check_grids(
    by_topic: &BTreeMap<&str, Vec<(&RecordedMessage, Value)>>,
    grids: &[usize],
    env: &sim::env::Env,
    start_ns: u64,
) {
    let truth = &env.world().truth;
    let map = env.occupancy();
    let decode = |grid: &Value| -> Vec<u8> {
        assert_eq!(grid["frame_id"], recording::MAP_FRAME);
        assert_eq!(grid["column_count"].as_u64().unwrap(), truth.width() as u64);
        assert_eq!(grid["cell_size"]["x"].as_f64().unwrap(), truth.resolution_m());
        assert_eq!(grid["cell_size"]["y"].as_f64().unwrap(), truth.resolution_m());
        assert_eq!(grid["cell_stride"].as_u64().unwrap(), 1);
        assert_eq!(grid["row_stride"].as_u64().unwrap(), truth.width() as u64);
        assert_eq!(grid["pose"]["position"]["x"].as_f64().unwrap(), truth.origin_m().x);
        assert_eq!(grid["pose"]["position"]["y"].as_f64().unwrap(), truth.origin_m().y);
        let fields = grid["fields"].as_array().unwrap();
        assert_eq!(fields.len(), 1);
        assert_eq!(fields[0]["offset"], 0);
        assert_eq!(fields[0]["type"], 1, "UINT8");
        let data = base64::engine::general_purpose::STANDARD.decode(grid["data"].as_str().unwrap()).expect("base64");
        assert_eq!(data.len(), truth.width() * truth.height());
        data
    };
    let map_messages = &by_topic[topics::MAP];
    for ((message, grid), &k) in map_messages.iter().zip(grids) {
        assert_eq!(message.log_time_ns, expected_time_ns(start_ns, k), "grid at state {k}");
        let cells = decode(grid);
        if k == 0 {
            // Only what the first scan saw differs from unknown (50 %).
            assert!(cells.iter().any(|&c| c != 50) && cells.iter().filter(|&&c| c == 50).count() > cells.len() / 2);
        }
    }
    // The last grid is the map at the end of the recording, cell for cell.
    let (_, last_grid) = map_messages.last().unwrap();
    if grids.last() == Some(&(env.episode().steps as usize)) {
        let cells = decode(last_grid);
        for (i, &c) in cells.iter().enumerate() {
            assert_eq!(c, (map.probability(i) * 100.0).round() as u8, "cell {i}");
        }
    }
    let (_, truth_grid) = &by_topic[topics::TRUTH][0];
    let cells = decode(truth_grid);
    for (i, &c) in cells.iter().enumerate() {
        assert_eq!(c, if truth.is_occupied(i) { 100 } else { 0 }, "truth cell {i}");
    }
    // The path at state k has k + 1 poses, the last one the robot's pose then.
    for ((_, path), &k) in by_topic[topics::PATH].iter().zip(grids) {
        assert_eq!(path["frame_id"], recording::MAP_FRAME);
        assert_eq!(path["poses"].as_array().unwrap().len(), k + 1, "path at state {k}");
    }
}

#[test]
fn an_episode_to_its_end_reads_back_as_it_ran() {
    let (steps, ended) = check("to-end", 7, 120, 1_000, 12);
    // The case where the end adds a grid of its own.
    assert!(ended && steps % 7 != 0, "{steps} steps, ended {ended}: pick another seed");
}

#[test]
fn grid_rates_give_the_expected_grid_counts() {
    for (name, grid_every_steps, max_steps, seed) in [
        ("every-step", 1, 30, 1),
        ("start-and-end", 0, 40, 2),
        ("rarer-than-episode", 1_000, 25, 3),
        ("five", 5, 60, 4),
    ] {
        let (_, ended) = check(name, grid_every_steps, max_steps, 1_000, seed);
        assert!(ended, "{name}");
    }
}

#[test]
fn an_episode_stopped_before_its_end_has_no_end_grid() {
    // 23 steps of a 300-step episode: grids at 0, 10, 20 only.
    let (steps, ended) = check("stopped", 10, 300, 23, 5);
    assert_eq!((steps, ended), (23, false));
}
