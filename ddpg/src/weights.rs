//! Actor weights for broadcast: a small frame around burn's record bytes.
//!
//! Layout, all integers little-endian:
//!
//! | offset | size | field |
//! | --- | --- | --- |
//! | 0 | 8 | magic `DDPGWTS\0` |
//! | 8 | 4 | format version (1) |
//! | 12 | 8 | policy version |
//! | 20 | 8 | network-config hash ([`AgentConfig::network_config_hash`]) |
//! | 28 | 8 | payload length in bytes |
//! | 36 | 8 | FNV-1a 64 checksum of bytes 0..36 and the payload |
//! | 44 | n | payload: the actor's burn record (burnpack bytes) |
//!
//! A reader checks length, magic, format version, hash and checksum before it decodes anything,
//! and burn then checks every tensor's name and shape; every failure is a [`WeightsError`].

use burn::module::Module;
use burn::store::{ModuleRecord, RecordError};
use burn::tensor::{Bytes, Device};

use crate::config::AgentConfig;
use crate::hash::{ByteReader, Fnv1a64};
use crate::networks::Actor;

/// First 8 bytes of a weights frame.
pub const WEIGHTS_MAGIC: [u8; 8] = *b"DDPGWTS\0";
/// The frame layout this crate writes and reads.
pub const WEIGHTS_FORMAT_VERSION: u32 = 1;
/// Bytes before the payload.
pub const WEIGHTS_HEADER_LEN: usize = 44;

/// Why a weights frame was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WeightsError {
    /// Fewer bytes than the header, or than the header says the payload has.
    #[error("weights truncated: {len} bytes, need {needed}")]
    Truncated {
        /// Bytes given.
        len: usize,
        /// Bytes the frame needs.
        needed: usize,
    },
    /// More bytes than the header says the frame has.
    #[error("weights have {extra} bytes after the declared payload")]
    TrailingBytes {
        /// Bytes beyond the frame.
        extra: usize,
    },
    /// The frame does not start with the weights magic.
    #[error("not a weights frame: magic {found:02x?}")]
    BadMagic {
        /// The first bytes found.
        found: [u8; 8],
    },
    /// A frame layout this build does not read.
    #[error("weights format version {found} is not supported (this build reads {supported})")]
    UnsupportedFormatVersion {
        /// Version in the frame.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The weights were made for other network sizes, dimensions or bounds.
    #[error("weights are for network config hash {found:#018x}, this policy's is {expected:#018x}")]
    NetworkConfigMismatch {
        /// This side's hash.
        expected: u64,
        /// The frame's hash.
        found: u64,
    },
    /// The checksum does not match: the bytes were corrupted.
    #[error("weights checksum mismatch: frame says {stored:#018x}, bytes give {computed:#018x}")]
    ChecksumMismatch {
        /// Checksum in the frame.
        stored: u64,
        /// Checksum of the bytes.
        computed: u64,
    },
    /// A parameter is NaN or infinite: the weights of a diverged update, never acted on.
    #[error("weights hold a non-finite value in {tensor} (a diverged update)")]
    NonFinite {
        /// The layer, e.g. `hidden_1.weight`.
        tensor: &'static str,
    },
    /// burn could not decode the payload.
    #[error("weights payload does not decode: {0}")]
    RecordDecode(String),
    /// The payload's tensors do not fit the actor (names or shapes).
    #[error("weights payload does not fit the actor: {0}")]
    RecordMismatch(String),
    /// burn could not encode the actor.
    #[error("actor could not be encoded: {0}")]
    Encode(String),
}

/// The parsed header of a weights frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsHeader {
    /// Frame layout version.
    pub format_version: u32,
    /// Policy version the learner stamped.
    pub policy_version: u64,
    /// Network-config hash of the actor.
    pub network_config_hash: u64,
    /// Payload length in bytes.
    pub payload_len: u64,
    /// FNV-1a 64 checksum of the header's first 36 bytes and the payload.
    pub checksum: u64,
}

fn record_error(error: RecordError) -> WeightsError {
    match error {
        RecordError::Io(message) => WeightsError::RecordDecode(message),
        RecordError::Validation(message) => WeightsError::RecordMismatch(message),
    }
}

/// Frame a payload: header with checksum, then the payload.
pub(crate) fn frame(policy_version: u64, network_config_hash: u64, payload: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(WEIGHTS_HEADER_LEN + payload.len());
    bytes.extend_from_slice(&WEIGHTS_MAGIC);
    bytes.extend_from_slice(&WEIGHTS_FORMAT_VERSION.to_le_bytes());
    bytes.extend_from_slice(&policy_version.to_le_bytes());
    bytes.extend_from_slice(&network_config_hash.to_le_bytes());
    bytes.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    let mut hasher = Fnv1a64::new();
    hasher.write_bytes(&bytes);
    hasher.write_bytes(payload);
    bytes.extend_from_slice(&hasher.finish().to_le_bytes());
    bytes.extend_from_slice(payload);
    debug_assert_eq!(bytes.len(), WEIGHTS_HEADER_LEN + payload.len());
    bytes
}

/// Check a frame's length, magic, version and checksum; return its header and payload.
pub fn parse_frame(bytes: &[u8]) -> Result<(WeightsHeader, &[u8]), WeightsError> {
    if bytes.len() < WEIGHTS_HEADER_LEN {
        return Err(WeightsError::Truncated { len: bytes.len(), needed: WEIGHTS_HEADER_LEN });
    }
    let mut reader = ByteReader::new(bytes);
    let short = |_| WeightsError::Truncated { len: bytes.len(), needed: WEIGHTS_HEADER_LEN };
    let magic: [u8; 8] = reader.array().map_err(short)?;
    if magic != WEIGHTS_MAGIC {
        return Err(WeightsError::BadMagic { found: magic });
    }
    let format_version = reader.u32().map_err(short)?;
    if format_version != WEIGHTS_FORMAT_VERSION {
        return Err(WeightsError::UnsupportedFormatVersion {
            found: format_version,
            supported: WEIGHTS_FORMAT_VERSION,
        });
    }
    let header = WeightsHeader {
        format_version,
        policy_version: reader.u64().map_err(short)?,
        network_config_hash: reader.u64().map_err(short)?,
        payload_len: reader.u64().map_err(short)?,
        checksum: reader.u64().map_err(short)?,
    };
    let available = (bytes.len() - WEIGHTS_HEADER_LEN) as u64;
    if header.payload_len > available {
        return Err(WeightsError::Truncated {
            len: bytes.len(),
            needed: WEIGHTS_HEADER_LEN.saturating_add(header.payload_len.min(usize::MAX as u64) as usize),
        });
    }
    if header.payload_len < available {
        return Err(WeightsError::TrailingBytes { extra: (available - header.payload_len) as usize });
    }
    let payload = &bytes[WEIGHTS_HEADER_LEN..];
    let mut hasher = Fnv1a64::new();
    hasher.write_bytes(&bytes[..36]);
    hasher.write_bytes(payload);
    let computed = hasher.finish();
    if computed != header.checksum {
        return Err(WeightsError::ChecksumMismatch { stored: header.checksum, computed });
    }
    Ok((header, payload))
}

/// The burn record bytes of a module (any device).
pub(crate) fn module_record_bytes<M: Module>(module: &M) -> Result<Vec<u8>, RecordError> {
    let bytes = module.valid().into_record().into_bytes()?;
    Ok(bytes.to_vec())
}

/// Load burn record bytes into a copy of `template`, leaving `template` as it is.
pub(crate) fn load_module_record<M: Module>(template: &M, payload: &[u8]) -> Result<M, RecordError> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(payload.to_vec()))?;
    template.clone().try_load_record(record)
}

/// Serialise `actor` (any device) for broadcast as a weights frame stamped `policy_version`.
pub fn encode_actor(config: &AgentConfig, actor: &Actor, policy_version: u64) -> Result<Vec<u8>, WeightsError> {
    let payload = module_record_bytes(actor).map_err(|error| WeightsError::Encode(error.to_string()))?;
    Ok(frame(policy_version, config.network_config_hash(), &payload))
}

/// Decode a weights frame into a plain actor for `config`; returns the policy version too.
pub fn decode_actor(config: &AgentConfig, bytes: &[u8]) -> Result<(u64, Actor), WeightsError> {
    let (header, payload) = parse_frame(bytes)?;
    let expected = config.network_config_hash();
    if header.network_config_hash != expected {
        return Err(WeightsError::NetworkConfigMismatch { expected, found: header.network_config_hash });
    }
    let template = Actor::new(config, &Device::flex());
    let actor = load_module_record(&template, payload).map_err(record_error)?;
    Ok((header.policy_version, actor))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_payload_with_a_forged_hash_but_other_shapes_is_a_record_mismatch() {
        let config = AgentConfig::default();
        let other = AgentConfig::default().with_hidden_400_300();
        let other_actor = Actor::new(&other, &Device::flex());
        let payload = module_record_bytes(&other_actor).unwrap();
        // The frame claims the right hash, so only burn's shape check can catch it.
        let bytes = frame(3, config.network_config_hash(), &payload);
        match decode_actor(&config, &bytes) {
            Err(WeightsError::RecordMismatch(message)) => assert!(message.contains("shape"), "{message}"),
            other => panic!("expected a record mismatch, got {other:?}"),
        }
    }

    #[test]
    fn a_payload_that_is_not_a_record_is_a_decode_error() {
        let config = AgentConfig::default();
        let bytes = frame(3, config.network_config_hash(), b"definitely not burnpack bytes");
        assert!(matches!(decode_actor(&config, &bytes), Err(WeightsError::RecordDecode(_))));
    }
}
