//! Checkpoints: the whole learner state as bytes, so that N steps, a checkpoint and M more steps
//! give bit for bit the weights of N + M uninterrupted steps.
//!
//! The state: online and target networks, both Adam states (moments and step counts), the
//! exploration noise (process value, sigma, generator position) and the update counter. The
//! crate writes no files: [`Agent::checkpoint_bytes`] gives bytes for the caller to write
//! atomically, [`Agent::from_checkpoint_bytes`] reads them back.
//!
//! Layout, all integers little-endian:
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | magic `DDPGCKP\0` |
//! | 8 | 4 | format version (1) |
//! | 12 | 8 | network-config hash |
//! | 20 | 8 | training-config hash |
//! | 28 | 8 | noise-config hash |
//! | 36 | 8 | body length in bytes |
//! | 44 | 8 | FNV-1a 64 checksum of bytes 0..44 and the body |
//! | 52 | n | body: sections in [`Section`] order, each tag u32, length u64, bytes |
//!
//! Length, magic, version, hashes and checksum are checked before any section is decoded.

use burn::optim::OptimizerRecord;
use burn::tensor::Bytes;

use crate::agent::Agent;
use crate::config::{AgentConfig, ConfigError, NoiseConfig};
use crate::hash::{ByteReader, Fnv1a64};
use crate::networks::Actor;
use crate::noise::NoiseStateError;
use crate::weights::{load_module_record, module_record_bytes};

/// First 8 bytes of a checkpoint.
pub const CHECKPOINT_MAGIC: [u8; 8] = *b"DDPGCKP\0";
/// The layout this crate writes and reads.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;
/// Bytes before the body.
pub const CHECKPOINT_HEADER_LEN: usize = 52;

/// The body's sections, in the order they are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// Online actor record.
    Actor = 1,
    /// Online critic record.
    Critic = 2,
    /// Target actor record.
    TargetActor = 3,
    /// Target critic record.
    TargetCritic = 4,
    /// Actor Adam state.
    ActorOptimizer = 5,
    /// Critic Adam state.
    CriticOptimizer = 6,
    /// Exploration noise state.
    Noise = 7,
    /// Counters (update count).
    Counters = 8,
}

/// All sections in body order.
pub const SECTIONS: [Section; 8] = [
    Section::Actor,
    Section::Critic,
    Section::TargetActor,
    Section::TargetCritic,
    Section::ActorOptimizer,
    Section::CriticOptimizer,
    Section::Noise,
    Section::Counters,
];

/// Why a checkpoint could not be written or read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointError {
    /// The configs given for the resume are invalid.
    #[error("invalid config for resume: {0}")]
    Config(#[from] ConfigError),
    /// Fewer bytes than the header, or than the header says the body has.
    #[error("checkpoint truncated: {len} bytes, need {needed}")]
    Truncated {
        /// Bytes given.
        len: usize,
        /// Bytes the checkpoint needs.
        needed: u64,
    },
    /// More bytes than the header says the checkpoint has.
    #[error("checkpoint has {extra} bytes after the declared body")]
    TrailingBytes {
        /// Bytes beyond the checkpoint.
        extra: u64,
    },
    /// The bytes do not start with the checkpoint magic.
    #[error("not a checkpoint: magic {found:02x?}")]
    BadMagic {
        /// The first bytes found.
        found: [u8; 8],
    },
    /// A layout this build does not read.
    #[error("checkpoint format version {found} is not supported (this build reads {supported})")]
    UnsupportedFormatVersion {
        /// Version in the checkpoint.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The checkpoint's networks have other sizes, dimensions or bounds than the config's.
    #[error("checkpoint is for network config hash {found:#018x}, the config gives {expected:#018x}")]
    NetworkConfigMismatch {
        /// The config's hash.
        expected: u64,
        /// The checkpoint's hash.
        found: u64,
    },
    /// The checkpoint was trained with other agent settings (learning rates, gamma, tau, ...).
    #[error("checkpoint is for training config hash {found:#018x}, the config gives {expected:#018x}")]
    TrainingConfigMismatch {
        /// The config's hash.
        expected: u64,
        /// The checkpoint's hash.
        found: u64,
    },
    /// The checkpoint was written with other noise settings.
    #[error("checkpoint is for noise config hash {found:#018x}, the config gives {expected:#018x}")]
    NoiseConfigMismatch {
        /// The config's hash.
        expected: u64,
        /// The checkpoint's hash.
        found: u64,
    },
    /// The checksum does not match: the bytes were corrupted.
    #[error("checkpoint checksum mismatch: header says {stored:#018x}, bytes give {computed:#018x}")]
    ChecksumMismatch {
        /// Checksum in the header.
        stored: u64,
        /// Checksum of the bytes.
        computed: u64,
    },
    /// The body's sections are not the expected ones in the expected order.
    #[error("checkpoint section {index}: expected {expected:?} (tag {}), found tag {found}", *expected as u32)]
    UnexpectedSection {
        /// Position in the body.
        index: usize,
        /// The section expected there.
        expected: Section,
        /// The tag found.
        found: u32,
    },
    /// A section's header or bytes run past the body.
    #[error("checkpoint section {section:?} runs past the body end")]
    SectionTruncated {
        /// The section.
        section: Section,
    },
    /// The body has bytes after the last section.
    #[error("checkpoint body has {extra} bytes after the last section")]
    TrailingSectionBytes {
        /// Extra bytes.
        extra: usize,
    },
    /// A network record does not decode or does not fit its network.
    #[error("checkpoint section {section:?} does not load: {message}")]
    Record {
        /// The section.
        section: Section,
        /// burn's message.
        message: String,
    },
    /// The noise state does not load.
    #[error("checkpoint noise state does not load: {0}")]
    Noise(#[from] NoiseStateError),
    /// The counters section has the wrong length.
    #[error("checkpoint counters section has {len} bytes, expected 8")]
    BadCounters {
        /// Bytes found.
        len: usize,
    },
    /// burn could not encode a part of the state.
    #[error("checkpoint section {section:?} could not be encoded: {message}")]
    Encode {
        /// The section.
        section: Section,
        /// burn's message.
        message: String,
    },
}

/// The parsed header of a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckpointHeader {
    /// Layout version.
    pub format_version: u32,
    /// [`AgentConfig::network_config_hash`] of the writer.
    pub network_config_hash: u64,
    /// [`AgentConfig::training_config_hash`] of the writer.
    pub training_config_hash: u64,
    /// [`NoiseConfig::config_hash`] of the writer.
    pub noise_config_hash: u64,
    /// Body length in bytes.
    pub body_len: u64,
    /// FNV-1a 64 of the header's first 44 bytes and the body.
    pub checksum: u64,
}

/// Build a checkpoint from a header (without checksum) and its sections, in order.
pub(crate) fn frame(header: &CheckpointHeader, sections: &[(u32, Vec<u8>)]) -> Vec<u8> {
    let mut body = Vec::new();
    for (tag, bytes) in sections {
        body.extend_from_slice(&tag.to_le_bytes());
        body.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
        body.extend_from_slice(bytes);
    }
    let mut bytes = Vec::with_capacity(CHECKPOINT_HEADER_LEN + body.len());
    bytes.extend_from_slice(&CHECKPOINT_MAGIC);
    bytes.extend_from_slice(&header.format_version.to_le_bytes());
    bytes.extend_from_slice(&header.network_config_hash.to_le_bytes());
    bytes.extend_from_slice(&header.training_config_hash.to_le_bytes());
    bytes.extend_from_slice(&header.noise_config_hash.to_le_bytes());
    bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
    let mut hasher = Fnv1a64::new();
    hasher.write_bytes(&bytes);
    hasher.write_bytes(&body);
    bytes.extend_from_slice(&hasher.finish().to_le_bytes());
    bytes.extend_from_slice(&body);
    bytes
}

/// Check a checkpoint's length, magic, version and checksum; return its header and body.
pub fn parse_header(bytes: &[u8]) -> Result<(CheckpointHeader, &[u8]), CheckpointError> {
    let truncated = CheckpointError::Truncated { len: bytes.len(), needed: CHECKPOINT_HEADER_LEN as u64 };
    if bytes.len() < CHECKPOINT_HEADER_LEN {
        return Err(truncated);
    }
    let mut reader = ByteReader::new(bytes);
    let short = |_| truncated.clone();
    let magic: [u8; 8] = reader.array().map_err(short)?;
    if magic != CHECKPOINT_MAGIC {
        return Err(CheckpointError::BadMagic { found: magic });
    }
    let format_version = reader.u32().map_err(short)?;
    if format_version != CHECKPOINT_FORMAT_VERSION {
        return Err(CheckpointError::UnsupportedFormatVersion {
            found: format_version,
            supported: CHECKPOINT_FORMAT_VERSION,
        });
    }
    let header = CheckpointHeader {
        format_version,
        network_config_hash: reader.u64().map_err(short)?,
        training_config_hash: reader.u64().map_err(short)?,
        noise_config_hash: reader.u64().map_err(short)?,
        body_len: reader.u64().map_err(short)?,
        checksum: reader.u64().map_err(short)?,
    };
    let available = (bytes.len() - CHECKPOINT_HEADER_LEN) as u64;
    if header.body_len > available {
        return Err(CheckpointError::Truncated {
            len: bytes.len(),
            needed: (CHECKPOINT_HEADER_LEN as u64).saturating_add(header.body_len),
        });
    }
    if header.body_len < available {
        return Err(CheckpointError::TrailingBytes { extra: available - header.body_len });
    }
    let body = &bytes[CHECKPOINT_HEADER_LEN..];
    let mut hasher = Fnv1a64::new();
    hasher.write_bytes(&bytes[..44]);
    hasher.write_bytes(body);
    let computed = hasher.finish();
    if computed != header.checksum {
        return Err(CheckpointError::ChecksumMismatch { stored: header.checksum, computed });
    }
    Ok((header, body))
}

/// Split a body into its sections, checking tags, order and lengths.
fn split_sections(body: &[u8]) -> Result<Vec<&[u8]>, CheckpointError> {
    let mut reader = ByteReader::new(body);
    let mut sections = Vec::with_capacity(SECTIONS.len());
    for (index, section) in SECTIONS.iter().enumerate() {
        let short = |_| CheckpointError::SectionTruncated { section: *section };
        let tag = reader.u32().map_err(short)?;
        if tag != *section as u32 {
            return Err(CheckpointError::UnexpectedSection { index, expected: *section, found: tag });
        }
        let len = reader.u64().map_err(short)?;
        if len > reader.remaining() as u64 {
            return Err(CheckpointError::SectionTruncated { section: *section });
        }
        sections.push(reader.take(len as usize).map_err(short)?);
    }
    if reader.remaining() != 0 {
        return Err(CheckpointError::TrailingSectionBytes { extra: reader.remaining() });
    }
    debug_assert_eq!(reader.position(), body.len());
    Ok(sections)
}

impl Agent {
    /// The whole learner state as checkpoint bytes.
    pub fn checkpoint_bytes(&self) -> Result<Vec<u8>, CheckpointError> {
        self.checkpoint_bytes_with_actor(&self.actor)
    }

    /// Checkpoint bytes with `actor`'s weights (a module of the same network: an average of the
    /// actor's, say) in the actor section; everything else is this agent's.
    pub fn checkpoint_bytes_with_actor(&self, actor: &Actor) -> Result<Vec<u8>, CheckpointError> {
        let encode = |section: Section| {
            move |error: burn::store::RecordError| CheckpointError::Encode { section, message: error.to_string() }
        };
        let sections = vec![
            (Section::Actor as u32, module_record_bytes(actor).map_err(encode(Section::Actor))?),
            (Section::Critic as u32, module_record_bytes(&self.critic).map_err(encode(Section::Critic))?),
            (
                Section::TargetActor as u32,
                module_record_bytes(&self.target_actor).map_err(encode(Section::TargetActor))?,
            ),
            (
                Section::TargetCritic as u32,
                module_record_bytes(&self.target_critic).map_err(encode(Section::TargetCritic))?,
            ),
            (
                Section::ActorOptimizer as u32,
                self.actor_optimizer.into_bytes().map_err(encode(Section::ActorOptimizer))?.to_vec(),
            ),
            (
                Section::CriticOptimizer as u32,
                self.critic_optimizer.into_bytes().map_err(encode(Section::CriticOptimizer))?.to_vec(),
            ),
            (Section::Noise as u32, self.noise.to_bytes()),
            (Section::Counters as u32, self.update_count.to_le_bytes().to_vec()),
        ];
        let header = CheckpointHeader {
            format_version: CHECKPOINT_FORMAT_VERSION,
            network_config_hash: self.config.network_config_hash(),
            training_config_hash: self.config.training_config_hash(),
            noise_config_hash: self.noise_config.config_hash(),
            body_len: 0,
            checksum: 0,
        };
        Ok(frame(&header, &sections))
    }

    /// Rebuild an agent from checkpoint bytes written with the same configs.
    pub fn from_checkpoint_bytes(
        config: &AgentConfig,
        noise_config: &NoiseConfig,
        bytes: &[u8],
    ) -> Result<Self, CheckpointError> {
        let mut agent = Agent::new(config, noise_config)?;
        let (header, body) = parse_header(bytes)?;
        let expect = |expected: u64, found: u64, error: fn(u64, u64) -> CheckpointError| {
            if expected == found {
                Ok(())
            } else {
                Err(error(expected, found))
            }
        };
        expect(config.network_config_hash(), header.network_config_hash, |expected, found| {
            CheckpointError::NetworkConfigMismatch { expected, found }
        })?;
        expect(config.training_config_hash(), header.training_config_hash, |expected, found| {
            CheckpointError::TrainingConfigMismatch { expected, found }
        })?;
        expect(noise_config.config_hash(), header.noise_config_hash, |expected, found| {
            CheckpointError::NoiseConfigMismatch { expected, found }
        })?;
        let sections = split_sections(body)?;
        let record = |section: Section| {
            move |error: burn::store::RecordError| CheckpointError::Record { section, message: error.to_string() }
        };
        agent.actor = load_module_record(&agent.actor, sections[0]).map_err(record(Section::Actor))?;
        agent.critic = load_module_record(&agent.critic, sections[1]).map_err(record(Section::Critic))?;
        agent.target_actor =
            load_module_record(&agent.target_actor, sections[2]).map_err(record(Section::TargetActor))?;
        agent.target_critic =
            load_module_record(&agent.target_critic, sections[3]).map_err(record(Section::TargetCritic))?;
        let actor_optimizer = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(sections[4].to_vec()))
            .map_err(record(Section::ActorOptimizer))?;
        let critic_optimizer = OptimizerRecord::from_bytes(Bytes::from_bytes_vec(sections[5].to_vec()))
            .map_err(record(Section::CriticOptimizer))?;
        agent.actor_optimizer = agent.actor_optimizer.load_record(actor_optimizer);
        agent.critic_optimizer = agent.critic_optimizer.load_record(critic_optimizer);
        agent.noise.load_bytes(sections[6])?;
        let counters: [u8; 8] =
            sections[7].try_into().map_err(|_| CheckpointError::BadCounters { len: sections[7].len() })?;
        agent.update_count = u64::from_le_bytes(counters);
        Ok(agent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agent() -> Agent {
        let config = AgentConfig {
            obs_dim: 3,
            actor_hidden_sizes: [4, 4],
            critic_hidden_sizes: [4, 3],
            ..AgentConfig::default()
        };
        Agent::new(&config, &NoiseConfig::default()).unwrap()
    }

    /// Re-frame the sections of a valid checkpoint after `edit`, with a valid checksum, so that
    /// only the section checks can catch what `edit` broke.
    fn reframed(edit: impl FnOnce(&mut Vec<(u32, Vec<u8>)>)) -> Result<Agent, CheckpointError> {
        let agent = agent();
        let bytes = agent.checkpoint_bytes().unwrap();
        let (header, body) = parse_header(&bytes).unwrap();
        let mut sections: Vec<(u32, Vec<u8>)> = split_sections(body)
            .unwrap()
            .into_iter()
            .zip(SECTIONS)
            .map(|(bytes, section)| (section as u32, bytes.to_vec()))
            .collect();
        edit(&mut sections);
        let bytes = frame(&header, &sections);
        Agent::from_checkpoint_bytes(agent.config(), agent.noise_config(), &bytes)
    }

    #[test]
    fn section_level_corruption_gets_its_own_error() {
        let unexpected = reframed(|sections| sections.swap(0, 1)).unwrap_err();
        assert!(matches!(unexpected, CheckpointError::UnexpectedSection { index: 0, found: 2, .. }), "{unexpected}");

        let missing = reframed(|sections| {
            sections.pop();
        })
        .unwrap_err();
        assert!(matches!(missing, CheckpointError::SectionTruncated { section: Section::Counters }), "{missing}");

        let extra = reframed(|sections| sections.push((9, vec![1, 2, 3]))).unwrap_err();
        assert!(matches!(extra, CheckpointError::TrailingSectionBytes { extra: 15 }), "{extra}");

        let bad_record = reframed(|sections| sections[1].1 = b"garbage".to_vec()).unwrap_err();
        assert!(matches!(bad_record, CheckpointError::Record { section: Section::Critic, .. }), "{bad_record}");

        let swapped_record = reframed(|sections| {
            let critic = sections[1].1.clone();
            sections[0].1 = critic;
        })
        .unwrap_err();
        assert!(matches!(swapped_record, CheckpointError::Record { section: Section::Actor, .. }), "{swapped_record}");

        let bad_optimizer = reframed(|sections| sections[4].1 = b"garbage".to_vec()).unwrap_err();
        assert!(
            matches!(bad_optimizer, CheckpointError::Record { section: Section::ActorOptimizer, .. }),
            "{bad_optimizer}"
        );

        let bad_noise = reframed(|sections| sections[6].1.truncate(3)).unwrap_err();
        assert!(matches!(bad_noise, CheckpointError::Noise(NoiseStateError::Truncated { .. })), "{bad_noise}");

        let bad_counters = reframed(|sections| sections[7].1.push(0)).unwrap_err();
        assert!(matches!(bad_counters, CheckpointError::BadCounters { len: 9 }), "{bad_counters}");
    }
}
