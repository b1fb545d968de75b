//! Checkpoint files: round trip, atomic write and pruning, newest-first resume, and clear errors
//! for truncated or corrupt files.

use ddpg::Agent;
use run::checkpoint::{
    checkpoint_file_name, list_checkpoints, read_checkpoint, read_newest_checkpoint, write_checkpoint,
    CheckpointFormatError, LearnerCheckpoint,
};
use run::RunConfig;

fn tiny_agent() -> (RunConfig, Agent) {
    let config = RunConfig::parse(&crate::tiny_config_text("127.0.0.1:1"), "run.toml", &[]).unwrap();
    let agent = Agent::new(&config.agent, &config.noise).unwrap();
    (config, agent)
}

fn checkpoint(updates: u64, agent: &Agent) -> LearnerCheckpoint {
    LearnerCheckpoint {
        updates,
        episodes: 7 + updates,
        train_seconds: 12.5 + updates as f64,
        window: vec![(1.5, 0.25), (-2.0, 0.5), (f64::MIN_POSITIVE, 1.0)],
        agent: agent.checkpoint_bytes().unwrap(),
    }
}

#[test]
fn a_checkpoint_round_trips_and_its_agent_loads() {
    let (config, agent) = tiny_agent();
    let saved = checkpoint(0, &agent);
    let decoded = LearnerCheckpoint::from_bytes(&saved.to_bytes()).unwrap();
    assert_eq!(decoded, saved);
    let restored = Agent::from_checkpoint_bytes(&config.agent, &config.noise, &decoded.agent).unwrap();
    assert_eq!(restored.update_count(), 0);
    assert_eq!(restored.checkpoint_bytes().unwrap(), saved.agent);
}

#[test]
fn a_version_1_checkpoint_reads_with_no_training_seconds() {
    let (_, agent) = tiny_agent();
    let saved = checkpoint(5, &agent);
    let v2 = saved.to_bytes();
    // Version 1: the same layout without the 8 bytes of training seconds at offset 28.
    let mut v1 = [&v2[..28], &v2[36..v2.len() - 8]].concat();
    v1[8..12].copy_from_slice(&1u32.to_le_bytes());
    let checksum = ddpg::hash::fnv1a_64(&v1);
    v1.extend_from_slice(&checksum.to_le_bytes());
    let read = LearnerCheckpoint::from_bytes(&v1).unwrap();
    assert_eq!(read, LearnerCheckpoint { train_seconds: 0.0, ..saved });
}

#[test]
fn truncated_and_corrupt_bytes_are_refused() {
    let (_, agent) = tiny_agent();
    let bytes = checkpoint(3, &agent).to_bytes();
    for len in [0, 10, 40, 100, bytes.len() - 1] {
        let error = LearnerCheckpoint::from_bytes(&bytes[..len]).unwrap_err();
        assert!(
            matches!(error, CheckpointFormatError::Truncated { .. } | CheckpointFormatError::TrailingBytes { .. }),
            "{len} bytes: {error}"
        );
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(LearnerCheckpoint::from_bytes(&longer), Err(CheckpointFormatError::TrailingBytes { extra: 1 })));
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x10;
    assert!(matches!(LearnerCheckpoint::from_bytes(&flipped), Err(CheckpointFormatError::ChecksumMismatch { .. })));
    let mut magic = bytes.clone();
    magic[0] = b'X';
    assert!(matches!(LearnerCheckpoint::from_bytes(&magic), Err(CheckpointFormatError::BadMagic { .. })));
    let mut version = bytes;
    version[8] = 9;
    assert!(matches!(
        LearnerCheckpoint::from_bytes(&version),
        Err(CheckpointFormatError::UnsupportedFormatVersion { found: 9 })
    ));
}

#[test]
fn writes_keep_the_newest_and_resume_picks_the_newest() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("checkpoints");
    let error = read_newest_checkpoint(&folder).unwrap_err().to_string();
    assert!(error.contains("no checkpoint to resume from") && error.contains("checkpoints"), "{error}");

    let (_, agent) = tiny_agent();
    // Written out of order: name order is update order, not write order.
    for updates in [20, 5, 1_000_000, 300] {
        let path = write_checkpoint(&folder, &checkpoint(updates, &agent), 2).unwrap();
        assert_eq!(path.file_name().unwrap().to_str().unwrap(), checkpoint_file_name(updates));
    }
    assert_eq!(checkpoint_file_name(300), "ckpt-000000000300.bin");
    let kept: Vec<u64> = list_checkpoints(&folder).unwrap().into_iter().map(|(updates, _)| updates).collect();
    assert_eq!(kept, vec![300, 1_000_000]);
    // No temporary file is left behind.
    let names: Vec<String> =
        std::fs::read_dir(&folder).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // Unrelated files are ignored.
    std::fs::write(folder.join("notes.txt"), "x").unwrap();
    std::fs::write(folder.join("ckpt-9.bin"), "x").unwrap();
    let (path, newest) = read_newest_checkpoint(&folder).unwrap();
    assert_eq!(newest.updates, 1_000_000);
    assert_eq!(newest.episodes, 1_000_007);
    assert!(path.ends_with("ckpt-000001000000.bin"));
}

#[test]
fn a_bad_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (_, agent) = tiny_agent();
    let path = write_checkpoint(dir.path(), &checkpoint(12, &agent), 3).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let error = read_checkpoint(&path).unwrap_err().to_string();
    assert!(error.contains(&path.display().to_string()) && error.contains("truncated"), "{error}");
    // The newest file is corrupt: resume refuses rather than falling back silently.
    let mut corrupt = bytes.clone();
    let middle = corrupt.len() / 2;
    corrupt[middle] ^= 1;
    std::fs::write(&path, &corrupt).unwrap();
    let error = read_newest_checkpoint(dir.path()).unwrap_err().to_string();
    assert!(error.contains("ckpt-000000000012.bin") && error.contains("checksum"), "{error}");
}
