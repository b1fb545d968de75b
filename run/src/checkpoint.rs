//! The run directory's checkpoint files, which the learner writes and `eval` reads: the agent's
//! own checkpoint bytes ([`ddpg::Agent::checkpoint_bytes`]) wrapped with the learner's counters,
//! in one framed, checksummed file per checkpoint, written atomically.
//!
//! File layout, all integers little-endian:
//!
//! | size | field |
//! | --- | --- |
//! | 8 | magic `LEARNCK\0` |
//! | 4 | format version (2; version 1, without the training seconds, is still read) |
//! | 8 | updates (equals the agent's update count) |
//! | 8 | episodes counted |
//! | 8 | training seconds used so far (f64; version 2 only): a resume's budget and learning-rate schedule go on from it |
//! | 4 | n: episodes in the stop window |
//! | 16 n | the stop window, oldest first: (return f64, coverage f64) |
//! | 8 | m: agent checkpoint length in bytes |
//! | m | the agent checkpoint (ddpg's own framed, checksummed format) |
//! | 8 | FNV-1a 64 checksum of every byte before it |
//!
//! Files are `<run-dir>/checkpoints/ckpt-<updates, 12 digits>.bin`; the zero padding makes name
//! order the update order.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use ddpg::hash::fnv1a_64;

/// First 8 bytes of a learner checkpoint file.
pub const MAGIC: [u8; 8] = *b"LEARNCK\0";
/// The layout this build writes and reads.
pub const FORMAT_VERSION: u32 = 2;
/// The older layout still read: no training seconds (they read as 0).
pub const FORMAT_VERSION_1: u32 = 1;
/// Bytes before the stop window (version 2).
const FIXED_HEADER_LEN: usize = 8 + 4 + 8 + 8 + 8 + 4;

/// The learner's state in one checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerCheckpoint {
    /// Updates done (the agent's update count; the policy version of its actor).
    pub updates: u64,
    /// Episodes counted toward the episode budget.
    pub episodes: u64,
    /// Training seconds used so far (the wall-time budget's clock), over every resume.
    pub train_seconds: f64,
    /// The stop rule's window, oldest first: (return, coverage) per episode.
    pub window: Vec<(f64, f64)>,
    /// [`ddpg::Agent::checkpoint_bytes`].
    pub agent: Vec<u8>,
}

/// Why checkpoint bytes were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointFormatError {
    /// Fewer bytes than the layout needs.
    #[error("truncated: {len} bytes, need at least {needed}")]
    Truncated {
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        needed: usize,
    },
    /// More bytes than the layout declares.
    #[error("{extra} bytes after the declared end")]
    TrailingBytes {
        /// Extra bytes.
        extra: usize,
    },
    /// Not a learner checkpoint.
    #[error("not a learner checkpoint: magic {found:02x?}")]
    BadMagic {
        /// The first bytes found.
        found: [u8; 8],
    },
    /// A layout this build does not read.
    #[error("format version {found} is not supported (this build reads {FORMAT_VERSION_1} and {FORMAT_VERSION})")]
    UnsupportedFormatVersion {
        /// Version in the file.
        found: u32,
    },
    /// The training seconds are negative or not finite.
    #[error("training seconds {found} are not a finite number >= 0")]
    BadTrainSeconds {
        /// The value found.
        found: f64,
    },
    /// The bytes were corrupted.
    #[error("checksum mismatch: file says {stored:#018x}, bytes give {computed:#018x}")]
    ChecksumMismatch {
        /// Checksum stored.
        stored: u64,
        /// Checksum computed.
        computed: u64,
    },
}

/// A checkpoint file that could not be written, found or read; names the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointFileError {
    /// File system error.
    #[error("checkpoint {path}: {message}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        message: String,
    },
    /// The file's bytes are not a valid learner checkpoint.
    #[error("checkpoint {path}: {error}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        error: CheckpointFormatError,
    },
    /// The agent checkpoint inside does not load with this config.
    #[error("checkpoint {path}: agent state: {error}")]
    Agent {
        /// The file.
        path: PathBuf,
        /// ddpg's reason.
        error: ddpg::CheckpointError,
    },
    /// `--resume` with no checkpoint in the folder.
    #[error("no checkpoint to resume from in {path} (expected files named ckpt-<updates>.bin)")]
    NoneFound {
        /// The folder.
        path: PathBuf,
    },
}

impl LearnerCheckpoint {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(FIXED_HEADER_LEN + 16 * self.window.len() + 16 + self.agent.len());
        bytes.extend_from_slice(&MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&self.updates.to_le_bytes());
        bytes.extend_from_slice(&self.episodes.to_le_bytes());
        bytes.extend_from_slice(&self.train_seconds.to_le_bytes());
        bytes.extend_from_slice(&(self.window.len() as u32).to_le_bytes());
        for (episode_return, coverage) in &self.window {
            bytes.extend_from_slice(&episode_return.to_le_bytes());
            bytes.extend_from_slice(&coverage.to_le_bytes());
        }
        bytes.extend_from_slice(&(self.agent.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&self.agent);
        let checksum = fnv1a_64(&bytes);
        bytes.extend_from_slice(&checksum.to_le_bytes());
        bytes
    }

    /// Parses and checks the file's bytes (lengths, magic, version, checksum).
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointFormatError> {
        let truncated = |needed: usize| CheckpointFormatError::Truncated { len: bytes.len(), needed };
        // Version 1 has no training seconds: its header is 8 bytes shorter.
        if bytes.len() < FIXED_HEADER_LEN - 8 {
            return Err(truncated(FIXED_HEADER_LEN + 16));
        }
        let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
        let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
        let found: [u8; 8] = bytes[..8].try_into().expect("8 bytes");
        if found != MAGIC {
            return Err(CheckpointFormatError::BadMagic { found });
        }
        let version = u32_at(8);
        let header_len = match version {
            FORMAT_VERSION => FIXED_HEADER_LEN,
            FORMAT_VERSION_1 => FIXED_HEADER_LEN - 8,
            found => return Err(CheckpointFormatError::UnsupportedFormatVersion { found }),
        };
        if bytes.len() < header_len {
            return Err(truncated(header_len + 16));
        }
        let updates = u64_at(12);
        let episodes = u64_at(20);
        let train_seconds = if version == FORMAT_VERSION { f64::from_bits(u64_at(28)) } else { 0.0 };
        let window_len = u32_at(header_len - 4) as usize;
        let agent_len_at = header_len + 16 * window_len;
        if bytes.len() < agent_len_at + 8 + 8 {
            return Err(truncated(agent_len_at + 16));
        }
        let agent_len = u64_at(agent_len_at);
        let agent_at = agent_len_at + 8;
        let available = (bytes.len() - agent_at - 8) as u64;
        if agent_len > available {
            return Err(truncated(agent_at.saturating_add(agent_len.min(usize::MAX as u64 / 2) as usize) + 8));
        }
        if agent_len < available {
            return Err(CheckpointFormatError::TrailingBytes { extra: (available - agent_len) as usize });
        }
        let checksum_at = bytes.len() - 8;
        let stored = u64_at(checksum_at);
        let computed = fnv1a_64(&bytes[..checksum_at]);
        if stored != computed {
            return Err(CheckpointFormatError::ChecksumMismatch { stored, computed });
        }
        if !(train_seconds.is_finite() && train_seconds >= 0.0) {
            return Err(CheckpointFormatError::BadTrainSeconds { found: train_seconds });
        }
        let f64_at = |at: usize| f64::from_bits(u64_at(at));
        let window = (0..window_len).map(|i| (f64_at(header_len + 16 * i), f64_at(header_len + 16 * i + 8))).collect();
        Ok(Self { updates, episodes, train_seconds, window, agent: bytes[agent_at..checksum_at].to_vec() })
    }
}

/// The file name of the checkpoint after `updates` updates.
pub fn checkpoint_file_name(updates: u64) -> String {
    format!("ckpt-{updates:012}.bin")
}

fn parse_file_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("ckpt-")?.strip_suffix(".bin")?;
    if digits.len() != 12 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointFileError + '_ {
    move |e| CheckpointFileError::Io { path: path.to_path_buf(), message: e.to_string() }
}

/// The checkpoints in `dir`, oldest first, as (updates, path). A missing folder has none.
pub fn list_checkpoints(dir: &Path) -> Result<Vec<(u64, PathBuf)>, CheckpointFileError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_error(dir)(e)),
    };
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(io_error(dir))?;
        if let Some(updates) = entry.file_name().to_str().and_then(parse_file_name) {
            found.push((updates, entry.path()));
        }
    }
    found.sort();
    Ok(found)
}

/// Writes `checkpoint` to `dir` atomically (a `.tmp` file, fsync, rename, fsync of the folder),
/// then deletes all but the newest `keep` checkpoints. Returns the new file's path.
pub fn write_checkpoint(
    dir: &Path,
    checkpoint: &LearnerCheckpoint,
    keep: usize,
) -> Result<PathBuf, CheckpointFileError> {
    assert!(keep >= 1, "at least one checkpoint is kept");
    fs::create_dir_all(dir).map_err(io_error(dir))?;
    let path = dir.join(checkpoint_file_name(checkpoint.updates));
    let tmp = path.with_extension("bin.tmp");
    {
        let mut file = fs::File::create(&tmp).map_err(io_error(&tmp))?;
        file.write_all(&checkpoint.to_bytes()).map_err(io_error(&tmp))?;
        file.sync_all().map_err(io_error(&tmp))?;
    }
    fs::rename(&tmp, &path).map_err(io_error(&path))?;
    // Make the rename itself durable (best effort: not every file system syncs folders).
    if let Ok(folder) = fs::File::open(dir) {
        let _ = folder.sync_all();
    }
    let all = list_checkpoints(dir)?;
    for (_, old) in all.iter().take(all.len().saturating_sub(keep)) {
        fs::remove_file(old).map_err(io_error(old))?;
    }
    Ok(path)
}

/// Reads and checks one checkpoint file.
pub fn read_checkpoint(path: &Path) -> Result<LearnerCheckpoint, CheckpointFileError> {
    let bytes = fs::read(path).map_err(io_error(path))?;
    LearnerCheckpoint::from_bytes(&bytes)
        .map_err(|error| CheckpointFileError::Format { path: path.to_path_buf(), error })
}

/// The newest checkpoint in `dir`, read and checked: the one `--resume` continues from. A corrupt
/// newest file is an error (naming it), not a silent fall-back to an older one.
pub fn read_newest_checkpoint(dir: &Path) -> Result<(PathBuf, LearnerCheckpoint), CheckpointFileError> {
    let (_, path) =
        list_checkpoints(dir)?.pop().ok_or_else(|| CheckpointFileError::NoneFound { path: dir.to_path_buf() })?;
    let checkpoint = read_checkpoint(&path)?;
    Ok((path, checkpoint))
}
