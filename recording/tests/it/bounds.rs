//! Limits and errors: the size bound truncates into a valid file, bad paths and misuse give
//! errors that name the fault, an unfinished recording leaves no file, bad files are refused.

use super::{action, env_for, meta, record_episode, sim_config, temp_dir};
use recording::writer::{MAX_BYTES_MAX, MAX_BYTES_MIN};
use recording::{read_info, topics, EpisodeRecorder, ReadError, RecordError, RecorderConfig};

/// Records with a `max_bytes` bound too small for the episode and checks the truncated file.
fn check_truncated(name: &str, max_bytes: u64) {
    let dir = temp_dir(name);
    let path = dir.join("small.mcap");
    let config = RecorderConfig { grid_every_steps: 1, max_bytes };
    let (states, summary, _env) = record_episode(&path, &sim_config(300), &config, 9, 300).expect("records");
    let steps = states.len() as u32 - 1;
    assert!(summary.truncated, "{name}: {} bytes were not enough to truncate", summary.bytes);
    assert_eq!(summary.steps_seen, steps);
    let last = summary.last_recorded_step.expect("the start state fits");
    assert!(last < steps);
    let size = std::fs::metadata(&path).unwrap().len();
    assert_eq!(size, summary.bytes);
    assert!(size <= max_bytes, "{name}: {size} bytes > max_bytes {max_bytes}");
    // Not far below the bound either: the account of the bytes is not wildly pessimistic.
    assert!(size > max_bytes / 2, "{name}: only {size} of {max_bytes} bytes used");

    let info = read_info(&path).expect("a truncated file is still valid");
    assert_eq!(info.metadata_value("recording", "truncated"), Some("true"));
    assert_eq!(info.metadata_value("recording", "last_recorded_step"), Some(last.to_string().as_str()));
    assert_eq!(info.metadata_value("recording", "steps_seen"), Some(steps.to_string().as_str()));
    // Whole steps only: every channel stops at the same state.
    let last = last as u64;
    for (topic, count) in [
        (topics::SCAN, last + 1),
        (topics::TF, last + 1),
        (topics::MAP, last + 1),
        (topics::PATH, last + 1),
        (topics::STEP, last),
        (topics::TRUTH, 1),
    ] {
        assert_eq!(info.channel(topic).unwrap().message_count, count, "{name}: {topic}");
    }
    let start_ns = meta(9).start_time_ns;
    assert_eq!(info.last_log_time_ns, Some(start_ns + (last as f64 * 0.25 * 1e9).round() as u64));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn max_bytes_truncates_at_a_whole_step_into_a_valid_file() {
    // The episode takes about 1.1 MB with a grid every step.
    check_truncated("min", MAX_BYTES_MIN);
    check_truncated("half-mib", 512 << 10);
}

#[test]
fn a_bound_that_fits_the_episode_does_not_truncate() {
    let dir = temp_dir("fits");
    let path = dir.join("fits.mcap");
    let config = RecorderConfig { grid_every_steps: 1, max_bytes: MAX_BYTES_MAX };
    let (_, summary, _) = record_episode(&path, &sim_config(150), &config, 9, 150).expect("records");
    assert!(!summary.truncated);
    assert!(summary.bytes > MAX_BYTES_MIN, "{} bytes: too small an episode for this test", summary.bytes);
    // The recorder counts the open chunk (up to CHUNK_BYTES) and the step being added
    // uncompressed until it must look closer: with that much room (and its allowance for the
    // summary) above the episode's size, the bound changes nothing (but the digits of
    // `max_bytes` in the metadata).
    let room = recording::writer::CHUNK_BYTES + (128 << 10);
    let tight = RecorderConfig { grid_every_steps: 1, max_bytes: summary.bytes + room };
    let (_, again, _) = record_episode(&dir.join("tight.mcap"), &sim_config(150), &tight, 9, 150).expect("records");
    assert!(!again.truncated, "{} bytes under a bound of {}", again.bytes, tight.max_bytes);
    assert_eq!((again.messages, again.last_recorded_step), (summary.messages, summary.last_recorded_step));
    assert!(again.bytes.abs_diff(summary.bytes) <= 32, "{} vs {} bytes", again.bytes, summary.bytes);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_folder_is_an_error_naming_the_file() {
    let dir = temp_dir("missing");
    let path = dir.join("no-such-folder").join("episode.mcap");
    let env = env_for(&sim_config(50), 1);
    let error = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta(1)).unwrap_err();
    assert!(matches!(error, RecordError::Create { .. }), "{error:?}");
    let text = error.to_string();
    assert!(text.contains("no-such-folder/episode.mcap.partial"), "{text}");
    assert!(text.to_lowercase().contains("no such file"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_path_without_a_file_name_is_refused() {
    let env = env_for(&sim_config(50), 1);
    for path in ["/", "..", "/tmp/.."] {
        let error = EpisodeRecorder::create(path.as_ref(), &env, &RecorderConfig::default(), &meta(1)).unwrap_err();
        assert!(matches!(error, RecordError::BadPath { .. }), "{path}: {error:?}");
        assert!(error.to_string().contains("file name"), "{error}");
    }
}

#[test]
fn settings_out_of_range_name_the_field() {
    let dir = temp_dir("settings");
    let env = env_for(&sim_config(50), 1);
    for (config, field) in [
        (RecorderConfig { max_bytes: MAX_BYTES_MIN - 1, ..RecorderConfig::default() }, "max_bytes"),
        (RecorderConfig { max_bytes: MAX_BYTES_MAX + 1, ..RecorderConfig::default() }, "max_bytes"),
        (RecorderConfig { grid_every_steps: 1_000_001, ..RecorderConfig::default() }, "grid_every_steps"),
    ] {
        let error = EpisodeRecorder::create(&dir.join("x.mcap"), &env, &config, &meta(1)).unwrap_err();
        assert!(error.to_string().contains(field), "{error}");
        assert!(!dir.join("x.mcap.partial").exists());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn create_after_steps_and_steps_out_of_order_are_refused() {
    let dir = temp_dir("order");
    let mut env = env_for(&sim_config(50), 1);
    env.step(action(1)).unwrap();
    let path = dir.join("late.mcap");
    let error = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta(1)).unwrap_err();
    assert!(matches!(error, RecordError::NotAtEpisodeStart { steps: 1, .. }), "{error:?}");

    // A step left out.
    let mut env = env_for(&sim_config(50), 1);
    let mut recorder = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta(1)).unwrap();
    env.step(action(1)).unwrap();
    let second = env.step(action(2)).unwrap();
    let error = recorder.record_step(&env, action(2), &second).unwrap_err();
    assert!(matches!(error, RecordError::StepOutOfOrder { last: 0, got: 2, .. }), "{error:?}");
    // A step recorded twice.
    let mut env = env_for(&sim_config(50), 1);
    let mut recorder = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta(1)).unwrap();
    let first = env.step(action(1)).unwrap();
    recorder.record_step(&env, action(1), &first).unwrap();
    let error = recorder.record_step(&env, action(1), &first).unwrap_err();
    assert!(error.to_string().contains("got step 1 after step 1"), "{error}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unfinished_recording_leaves_no_file() {
    let dir = temp_dir("unfinished");
    let path = dir.join("episode.mcap");
    let partial = dir.join("episode.mcap.partial");
    let mut env = env_for(&sim_config(50), 1);
    let mut recorder = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta(1)).unwrap();
    for k in 1..=5 {
        let outcome = env.step(action(k)).unwrap();
        recorder.record_step(&env, action(k), &outcome).unwrap();
    }
    assert!(partial.exists() && !path.exists(), "written under the partial name only");
    drop(recorder);
    assert!(!partial.exists() && !path.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_reader_refuses_what_is_not_a_finished_recording() {
    let dir = temp_dir("reader");
    let path = dir.join("episode.mcap");
    let config = RecorderConfig::default();
    record_episode(&path, &sim_config(40), &config, 2, 40).expect("records");
    let bytes = std::fs::read(&path).unwrap();

    let missing = read_info(&dir.join("absent.mcap")).unwrap_err();
    assert!(matches!(missing, ReadError::Open { .. }) && missing.to_string().contains("absent.mcap"), "{missing}");

    let text = dir.join("text.mcap");
    std::fs::write(&text, b"not an mcap file at all").unwrap();
    let error = read_info(&text).unwrap_err();
    assert!(matches!(error, ReadError::Mcap { .. } | ReadError::NotFinished { .. }), "{error:?}");

    // Cut short (as a crash mid-write would leave it): no summary, or a broken record.
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let error = read_info(&cut).unwrap_err();
    assert!(matches!(error, ReadError::Mcap { .. } | ReadError::NotFinished { .. }), "{error:?}");

    // One flipped byte anywhere (header, chunks, indexes, summary, footer): a checksum, length
    // or structure error, never a panic or a huge allocation.
    let bad = dir.join("flipped.mcap");
    for i in 0..64 {
        let at = i * (bytes.len() - 1) / 63;
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x5a;
        std::fs::write(&bad, &flipped).unwrap();
        assert!(read_info(&bad).is_err(), "a byte flipped at {at} of {} read as valid", bytes.len());
    }
    let _ = std::fs::remove_dir_all(&dir);
}
