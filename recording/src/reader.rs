//! Reading a recording back: schemas, channels with their message counts and first/last times,
//! metadata, and the messages themselves. Used by the tests and by `inspect`-style tools.

use mcap::records::Record;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

/// Largest file the reader loads, bytes (the writer's largest `max_bytes`).
pub const READ_BYTES_MAX: u64 = crate::writer::MAX_BYTES_MAX;
/// Largest uncompressed chunk the reader decompresses, bytes (the writer's chunks stay near
/// `CHUNK_BYTES`): a corrupt size field is refused instead of allocated.
pub const CHUNK_UNCOMPRESSED_MAX: u64 = 256 << 20;

/// A schema of the file.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemaInfo {
    /// Schema id in the file.
    pub id: u16,
    /// Name, e.g. `foxglove.LaserScan`.
    pub name: String,
    /// Encoding, e.g. `jsonschema`.
    pub encoding: String,
    /// The schema's bytes (JSON text for `jsonschema`).
    pub data: Vec<u8>,
}

/// A channel of the file and what was counted on it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic, e.g. `/scan`.
    pub topic: String,
    /// Name of its schema (`None`: schemaless).
    pub schema_name: Option<String>,
    /// Message encoding, e.g. `json`.
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
    /// Log time of its first and last message, ns (`None` without messages).
    pub first_log_time_ns: Option<u64>,
    /// See `first_log_time_ns`.
    pub last_log_time_ns: Option<u64>,
}

/// What a recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingInfo {
    /// The file read.
    pub path: PathBuf,
    /// Its size, bytes.
    pub bytes: u64,
    /// Schemas, by id.
    pub schemas: Vec<SchemaInfo>,
    /// Channels, by id.
    pub channels: Vec<ChannelInfo>,
    /// Metadata records: name -> key -> value.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Messages, all channels.
    pub message_count: u64,
    /// Earliest and latest log time, ns (`None` without messages).
    pub first_log_time_ns: Option<u64>,
    /// See `first_log_time_ns`.
    pub last_log_time_ns: Option<u64>,
}

impl RecordingInfo {
    /// The channel on `topic`.
    pub fn channel(&self, topic: &str) -> Option<&ChannelInfo> {
        self.channels.iter().find(|c| c.topic == topic)
    }
    /// Value `key` of metadata record `name`.
    pub fn metadata_value(&self, name: &str, key: &str) -> Option<&str> {
        self.metadata.get(name)?.get(key).map(String::as_str)
    }
}

impl fmt::Display for RecordingInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let time = |t: Option<u64>| t.map_or("-".into(), |t| format!("{}.{:09}", t / 1_000_000_000, t % 1_000_000_000));
        writeln!(f, "{}: {} bytes, {} messages", self.path.display(), self.bytes, self.message_count)?;
        writeln!(f, "time: {} .. {}", time(self.first_log_time_ns), time(self.last_log_time_ns))?;
        for s in &self.schemas {
            writeln!(f, "schema {}: {} ({}, {} bytes)", s.id, s.name, s.encoding, s.data.len())?;
        }
        for c in &self.channels {
            writeln!(
                f,
                "channel {}: {} [{}] {}: {} messages, {} .. {}",
                c.id,
                c.topic,
                c.schema_name.as_deref().unwrap_or("no schema"),
                c.message_encoding,
                c.message_count,
                time(c.first_log_time_ns),
                time(c.last_log_time_ns)
            )?;
        }
        for (name, entries) in &self.metadata {
            writeln!(f, "metadata {name}:")?;
            for (key, value) in entries {
                writeln!(f, "  {key} = {value}")?;
            }
        }
        Ok(())
    }
}

/// One message as read back.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Its channel's topic.
    pub topic: String,
    /// Sequence number on its channel.
    pub sequence: u32,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Publish time, ns.
    pub publish_time_ns: u64,
    /// The body (JSON text for `json` channels).
    pub data: Vec<u8>,
}

/// Errors reading a recording.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file cannot be read.
    #[error("reading recording `{path}`: {source}")]
    Open { path: PathBuf, source: std::io::Error },
    /// The file is larger than the reader loads.
    #[error("recording `{path}` has {bytes} bytes, more than the {max} the reader loads")]
    TooLarge { path: PathBuf, bytes: u64, max: u64 },
    /// The file is not valid MCAP (bad magic, bad record, checksum mismatch, cut short).
    #[error("recording `{path}` is not a valid MCAP file: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    /// A message names a channel not defined before it.
    #[error("recording `{path}`: a message on channel {channel_id}, which no channel record defines before it")]
    UnknownChannel { path: PathBuf, channel_id: u16 },
    /// The file has no summary section (it was never finished).
    #[error("recording `{path}` has no summary section: it was not finished")]
    NotFinished { path: PathBuf },
    /// The summary's message count of a channel differs from the messages in the file.
    #[error("recording `{path}`: the summary counts {summary} messages on `{topic}`, the file holds {counted}")]
    CountMismatch { path: PathBuf, topic: String, summary: u64, counted: u64 },
}

fn load(path: &Path) -> Result<Vec<u8>, ReadError> {
    let open = |source| ReadError::Open { path: path.into(), source };
    let bytes = std::fs::metadata(path).map_err(open)?.len();
    if bytes > READ_BYTES_MAX {
        return Err(ReadError::TooLarge { path: path.into(), bytes, max: READ_BYTES_MAX });
    }
    std::fs::read(path).map_err(open)
}

/// Walks every record of `buf` from start to end with every check on: chunk CRCs before a
/// chunk's records are parsed (a corrupt length inside a chunk is never trusted), the data and
/// summary section CRCs, record and chunk sizes at most [`CHUNK_UNCOMPRESSED_MAX`]; calls
/// `on_message(topic, header, body)` for each message.
fn walk(
    path: &Path,
    buf: &[u8],
    mut on_message: impl FnMut(&str, &mcap::records::MessageHeader, &[u8]),
) -> Result<(), ReadError> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mcap_error = |source| ReadError::Mcap { path: path.into(), source };
    let options = LinearReaderOptions::default()
        .with_record_length_limit(CHUNK_UNCOMPRESSED_MAX as usize)
        .with_validate_chunk_crcs(true)
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true);
    let mut reader = LinearReader::new_with_options(options);
    let mut topics: HashMap<u16, String> = HashMap::new();
    let mut rest = buf;
    while let Some(event) = reader.next_event() {
        match event.map_err(mcap_error)? {
            LinearReadEvent::ReadRequest(need) => {
                let len = need.min(rest.len());
                reader.insert(len).copy_from_slice(&rest[..len]);
                reader.notify_read(len);
                rest = &rest[len..];
            }
            LinearReadEvent::Record { opcode, data } => match mcap::parse_record(opcode, data).map_err(mcap_error)? {
                Record::Channel(channel) => {
                    topics.insert(channel.id, channel.topic);
                }
                Record::Message { header, data } => {
                    let topic = topics.get(&header.channel_id).ok_or_else(|| ReadError::UnknownChannel {
                        path: path.into(),
                        channel_id: header.channel_id,
                    })?;
                    on_message(topic, &header, &data);
                }
                _ => {}
            },
        }
    }
    Ok(())
}

/// Reads every record of the recording at `path` (all checksums checked), then its summary and
/// metadata.
pub fn read_info(path: &Path) -> Result<RecordingInfo, ReadError> {
    let buf = load(path)?;
    // Every record first, all checks on, so nothing below parses a damaged file.
    let mut counted: HashMap<u16, (u64, u64, u64)> = HashMap::new();
    walk(path, &buf, |_, header, _| {
        let t = header.log_time;
        let entry = counted.entry(header.channel_id).or_insert((0, t, t));
        *entry = (entry.0 + 1, entry.1.min(t), entry.2.max(t));
    })?;
    let mcap_error = |source| ReadError::Mcap { path: path.into(), source };
    let summary = mcap::Summary::read(&buf).map_err(mcap_error)?.ok_or(ReadError::NotFinished { path: path.into() })?;
    let mut schemas: Vec<SchemaInfo> = summary
        .schemas
        .values()
        .map(|s| SchemaInfo { id: s.id, name: s.name.clone(), encoding: s.encoding.clone(), data: s.data.to_vec() })
        .collect();
    schemas.sort_by_key(|s| s.id);
    let mut channels: Vec<ChannelInfo> = summary
        .channels
        .values()
        .map(|c| {
            let counts = counted.get(&c.id);
            ChannelInfo {
                id: c.id,
                topic: c.topic.clone(),
                schema_name: c.schema.as_ref().map(|s| s.name.clone()),
                message_encoding: c.message_encoding.clone(),
                message_count: counts.map_or(0, |c| c.0),
                first_log_time_ns: counts.map(|c| c.1),
                last_log_time_ns: counts.map(|c| c.2),
            }
        })
        .collect();
    channels.sort_by_key(|c| c.id);
    let mut metadata = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let record = mcap::read::metadata(&buf, index).map_err(mcap_error)?;
        metadata.insert(record.name, record.metadata);
    }
    let info = RecordingInfo {
        path: path.into(),
        bytes: buf.len() as u64,
        schemas,
        channels,
        metadata,
        message_count: counted.values().map(|c| c.0).sum(),
        first_log_time_ns: counted.values().map(|c| c.1).min(),
        last_log_time_ns: counted.values().map(|c| c.2).max(),
    };
    if let Some(stats) = &summary.stats {
        for channel in &info.channels {
            let in_summary = stats.channel_message_counts.get(&channel.id).copied().unwrap_or(0);
            if in_summary != channel.message_count {
                return Err(ReadError::CountMismatch {
                    path: path.into(),
                    topic: channel.topic.clone(),
                    summary: in_summary,
                    counted: channel.message_count,
                });
            }
        }
    }
    Ok(info)
}

/// Every message of the recording at `path`, in file order.
pub fn read_messages(path: &Path) -> Result<Vec<RecordedMessage>, ReadError> {
    let buf = load(path)?;
    let mut messages = Vec::new();
    walk(path, &buf, |topic, header, data| {
        messages.push(RecordedMessage {
            topic: topic.into(),
            sequence: header.sequence,
            log_time_ns: header.log_time,
            publish_time_ns: header.publish_time,
            data: data.to_vec(),
        })
    })?;
    Ok(messages)
}
