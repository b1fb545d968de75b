//! [`EpisodeRecorder`]: one episode of one env into one MCAP file.
//!
//! The file is written under `<name>.partial` and renamed to its final name by
//! [`EpisodeRecorder::finish`], so a crash never leaves a half file under the final name (a
//! recorder dropped without `finish` removes its partial file). Chunks are zstd-compressed and
//! cut by the recorder itself (every [`CHUNK_BYTES`] of JSON), which keeps an exact account of
//! the bytes on disk: a step whose messages would take the file past `max_bytes` (with room kept
//! for the summary section) is not written, nor is any later step, and the file is finished
//! normally with `truncated = true` in its `recording` metadata. The messages of one step are
//! written all or none. The bound is strict: the open chunk and the step being added are
//! counted uncompressed (their compressed size is not known before they are written) until a
//! step does not fit that way; then the chunk is compressed and written out and the exact size
//! decides. So a truncated file stops up to one step's JSON short of the bound, and its last
//! steps, each in a chunk of its own, compress less well.
//!
//! Time: the state after step `k` is stamped `start_time_ns + round(k * robot.step_s * 1e9)`
//! (log and publish time, ns, and the messages' `timestamp`), `start_time_ns` being the caller's
//! choice, by default the wall clock at the episode's reset ([`unix_time_ns`]): recordings of
//! one run then sit in wall-clock order, each episode running on simulated time from its start.

use crate::messages::{
    FoxglovePose, FrameTransform, Grid, LaserScan, PackedElementField, PathPoses, PosesInFrame, Quaternion, StepAction,
    StepMessage, Time, Vector2, Vector3,
};
use crate::schemas;
use base64::Engine;
use mcap::records::{MessageHeader, Metadata};
use sim::env::{EndReason, Env, StepOutcome};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// Smallest allowed `max_bytes`: room for the header, the schemas (twice), the summary and the
/// start state of a paper-sized room (two grids of ~31k cells, ~90 KB of JSON).
pub const MAX_BYTES_MIN: u64 = 256 * 1024;
/// Largest allowed `max_bytes` (1 GiB); the reader refuses larger files.
pub const MAX_BYTES_MAX: u64 = 1 << 30;
/// Largest allowed `grid_every_steps`.
pub const GRID_EVERY_STEPS_MAX: u32 = 1_000_000;
/// Uncompressed message bytes after which the open chunk is compressed and written out.
pub const CHUNK_BYTES: u64 = 256 * 1024;

/// zstd level of the chunks.
const ZSTD_LEVEL: u32 = 1;

/// The fixed world frame (the ground truth's coordinates).
pub const MAP_FRAME: &str = "map";
/// The robot's frame (the laser sits at its centre).
pub const ROBOT_FRAME: &str = "base_link";
/// Name of the metadata record written at the start (who, which episode, the time origin).
pub const EPISODE_METADATA: &str = "episode";
/// Name of the metadata record written by `finish` (truncated, counts, how the episode ended).
pub const RECORDING_METADATA: &str = "recording";
/// Suffix of the file while it is being written.
pub const PARTIAL_SUFFIX: &str = ".partial";

/// The channels' topics.
pub mod topics {
    /// `foxglove.LaserScan` in the robot frame, every state.
    pub const SCAN: &str = "/scan";
    /// `foxglove.FrameTransform` map -> base_link, every state.
    pub const TF: &str = "/tf";
    /// `explore.Step`, every step (not the start state).
    pub const STEP: &str = "/step";
    /// `foxglove.Grid` of the robot's occupancy map (percent occupied), at the grid rate.
    pub const MAP: &str = "/map";
    /// `foxglove.PosesInFrame`, the path so far in the map frame, at the grid rate.
    pub const PATH: &str = "/path";
    /// `foxglove.Grid` of the ground truth (100 = occupied, 0 = free), once at the start.
    pub const TRUTH: &str = "/map/truth";
}

/// Channel slots, in the order of [`CHANNELS`].
const SCAN: usize = 0;
const TF: usize = 1;
const STEP: usize = 2;
const MAP: usize = 3;
const PATH: usize = 4;
const TRUTH: usize = 5;
/// (topic, schema name) of every channel; also the write order within a step.
const CHANNELS: [(&str, &str); 6] = [
    (topics::SCAN, schemas::LASER_SCAN),
    (topics::TF, schemas::FRAME_TRANSFORM),
    (topics::STEP, schemas::STEP),
    (topics::MAP, schemas::GRID),
    (topics::PATH, schemas::POSES_IN_FRAME),
    (topics::TRUTH, schemas::GRID),
];
/// Write order within a step: the transform first, so the robot frame exists for the scan.
const WRITE_ORDER: [usize; 6] = [TF, SCAN, MAP, TRUTH, PATH, STEP];

/// Upper bound of what one message adds besides its body: record header (31 bytes) and its
/// message-index entry (16 bytes).
const MESSAGE_OVERHEAD_BYTES: u64 = 64;
/// Upper bound of what one chunk adds besides its messages: chunk header, message-index
/// headers, its chunk index in the summary.
const CHUNK_OVERHEAD_BYTES: u64 = 512;
/// Room kept for the summary besides the repeated schemas and channels: statistics, indexes,
/// offsets, footer, and the `recording` metadata record.
const SUMMARY_SLACK_BYTES: u64 = 4096;

/// How an episode is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderConfig {
    /// The occupancy grid and the path are written at the start, every this many steps, and at
    /// the step that ends the episode (0 = at the start and the end only), steps.
    pub grid_every_steps: u32,
    /// Largest file, bytes, in [`MAX_BYTES_MIN`, `MAX_BYTES_MAX`]: steps that would go past it
    /// are left out and the file is marked truncated.
    pub max_bytes: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self { grid_every_steps: 10, max_bytes: 16 << 20 }
    }
}

impl RecorderConfig {
    /// Checks every bound.
    pub fn validate(&self) -> Result<(), RecordError> {
        if !(MAX_BYTES_MIN..=MAX_BYTES_MAX).contains(&self.max_bytes) {
            return Err(RecordError::Config {
                field: "max_bytes",
                message: format!("must be in [{MAX_BYTES_MIN}, {MAX_BYTES_MAX}], got {}", self.max_bytes),
            });
        }
        if self.grid_every_steps > GRID_EVERY_STEPS_MAX {
            return Err(RecordError::Config {
                field: "grid_every_steps",
                message: format!("must be in [0, {GRID_EVERY_STEPS_MAX}], got {}", self.grid_every_steps),
            });
        }
        Ok(())
    }

    /// Whether the grid and path are written at step `step_index` (the end step aside).
    pub fn grid_due(&self, step_index: u32) -> bool {
        step_index == 0 || step_index.checked_rem(self.grid_every_steps) == Some(0)
    }
}

/// Who recorded which episode; written as the `episode` metadata record.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// The actor's id in the run.
    pub actor_id: u32,
    /// The env's index within the actor.
    pub env_id: u32,
    /// The episode's index within its env (as in the episode summaries).
    pub episode_id: u64,
    /// The reset seed.
    pub seed: u64,
    /// The configured map (`[world] map`: built-in name, `procedural`, or a YAML path).
    pub map_name: String,
    /// Version of the policy acting at the episode's start (0 = before the first weights).
    pub policy_version: u64,
    /// Time of the start state, ns since the UNIX epoch (see the module docs).
    pub start_time_ns: u64,
}

/// What a finished recording holds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingSummary {
    /// The final path.
    pub path: PathBuf,
    /// File size, bytes.
    pub bytes: u64,
    /// Messages written, all channels.
    pub messages: u64,
    /// Whether steps were left out to respect `max_bytes`.
    pub truncated: bool,
    /// The last step whose messages are all in the file (0 = the start state only; `None`:
    /// not even the start state fitted).
    pub last_recorded_step: Option<u32>,
    /// The last step given to `record_step` (0 if none).
    pub steps_seen: u32,
    /// How the episode ended, if it did before `finish`.
    pub episode_end: Option<EndReason>,
}

/// Errors of the recorder.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A recorder setting is out of range.
    #[error("recorder config: {field}: {message}")]
    Config { field: &'static str, message: String },
    /// The path cannot name a recording file.
    #[error("recording path `{path}`: {reason}")]
    BadPath { path: PathBuf, reason: &'static str },
    /// `create` was not called right after a reset.
    #[error("recording `{path}`: create must be called right after env.reset, but the env has taken {steps} steps")]
    NotAtEpisodeStart { path: PathBuf, steps: u32 },
    /// The file could not be created.
    #[error("creating recording file `{path}`: {source}")]
    Create { path: PathBuf, source: io::Error },
    /// Writing MCAP records failed.
    #[error("writing recording file `{path}`: {source}")]
    Write { path: PathBuf, source: mcap::McapError },
    /// Closing, syncing or renaming the file failed.
    #[error("finishing recording file `{path}`: {source}")]
    Finish { path: PathBuf, source: io::Error },
    /// `max_bytes` leaves no room for the header, schemas and summary.
    #[error(
        "recording `{path}`: max_bytes = {max_bytes} is below the {needed} bytes the header, schemas and summary need"
    )]
    TooSmall { path: PathBuf, max_bytes: u64, needed: u64 },
    /// A step was skipped or repeated.
    #[error("recording `{path}`: got step {got} after step {last}; record every step once, in order")]
    StepOutOfOrder { path: PathBuf, last: u32, got: u32 },
}

/// Nanoseconds since the UNIX epoch now (0 if the clock is before 1970).
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// A file that counts the bytes written to it (its length, shared with the recorder, which
/// cannot reach into the MCAP writer).
struct CountingFile {
    file: BufWriter<File>,
    position: u64,
    len: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file.write(buf)?;
        self.position += n as u64;
        self.len.fetch_max(self.position, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.position = self.file.seek(pos)?;
        self.len.fetch_max(self.position, Ordering::Relaxed);
        Ok(self.position)
    }
}

/// Records one episode: the start state at `create`, each step at `record_step`.
pub struct EpisodeRecorder {
    writer: Option<mcap::Writer<CountingFile>>,
    path: PathBuf,
    partial_path: PathBuf,
    config: RecorderConfig,
    file_len: Arc<AtomicU64>,
    /// Bytes kept free for the summary section.
    reserve_bytes: u64,
    /// Message bytes (with overhead) in the open chunk, uncompressed.
    pending_bytes: u64,
    chunks: u64,
    channel_ids: [u16; 6],
    sequences: [u32; 6],
    messages: u64,
    start_time_ns: u64,
    step_s: f64,
    steps_seen: u32,
    last_recorded_step: Option<u32>,
    truncated: bool,
    episode_end: Option<EndReason>,
    /// One reused JSON buffer per channel; empty = nothing for that channel this step.
    bodies: [Vec<u8>; 6],
    cells: Vec<u8>,
    finished: bool,
}

impl std::fmt::Debug for EpisodeRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeRecorder")
            .field("path", &self.path)
            .field("steps_seen", &self.steps_seen)
            .field("last_recorded_step", &self.last_recorded_step)
            .field("truncated", &self.truncated)
            .finish_non_exhaustive()
    }
}

/// What a state of the episode adds to the file.
struct StepFields<'a> {
    action: [f32; 2],
    outcome: &'a StepOutcome,
}

impl EpisodeRecorder {
    /// Starts a recording at `path` (written as `<path>.partial` until [`Self::finish`]); call
    /// right after `env.reset`: records the start state (scan, pose, map, ground truth, path).
    pub fn create(path: &Path, env: &Env, config: &RecorderConfig, meta: &EpisodeMeta) -> Result<Self, RecordError> {
        config.validate()?;
        let Some(file_name) = path.file_name().and_then(|n| n.to_str()) else {
            return Err(RecordError::BadPath { path: path.into(), reason: "needs a UTF-8 file name" });
        };
        if env.episode().steps != 0 {
            return Err(RecordError::NotAtEpisodeStart { path: path.into(), steps: env.episode().steps });
        }
        let partial_path = path.with_file_name(format!("{file_name}{PARTIAL_SUFFIX}"));
        let file =
            File::create(&partial_path).map_err(|source| RecordError::Create { path: partial_path.clone(), source })?;
        let file_len = Arc::new(AtomicU64::new(0));
        let counting = CountingFile { file: BufWriter::new(file), position: 0, len: file_len.clone() };
        let step_s = env.config().robot.step_s;
        let mut recorder = Self {
            writer: None,
            path: path.into(),
            partial_path,
            config: config.clone(),
            file_len,
            reserve_bytes: SUMMARY_SLACK_BYTES,
            pending_bytes: 0,
            chunks: 0,
            channel_ids: [0; 6],
            sequences: [0; 6],
            messages: 0,
            start_time_ns: meta.start_time_ns,
            step_s,
            steps_seen: 0,
            last_recorded_step: None,
            truncated: false,
            episode_end: None,
            bodies: Default::default(),
            cells: Vec::with_capacity(env.occupancy().width() * env.occupancy().height()),
            finished: false,
        };
        // From here on, an error drops `recorder`, which removes the partial file.
        let err = |source| RecordError::Write { path: recorder.partial_path.clone(), source };
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            // Compress on the caller's thread: no zstd worker pool per recording.
            .compression_threads(0)
            // Level 1: ~15 % faster than the default 3 for ~5 % larger files (benches/record_step.rs).
            .compression_level(ZSTD_LEVEL)
            // The recorder cuts chunks itself, to know the file's size.
            .chunk_size(None)
            .create(counting)
            .map_err(err)?;
        let mut schema_ids = BTreeMap::new();
        let mut reserve_bytes = SUMMARY_SLACK_BYTES;
        for &(name, ref data) in schemas::all() {
            schema_ids.insert(name, writer.add_schema(name, schemas::SCHEMA_ENCODING, data).map_err(err)?);
            reserve_bytes += data.len() as u64 + name.len() as u64 + 64;
        }
        let no_metadata = BTreeMap::new();
        let mut channel_ids = [0; 6];
        for (slot, (topic, schema)) in CHANNELS.iter().enumerate() {
            channel_ids[slot] =
                writer.add_channel(schema_ids[schema], topic, schemas::MESSAGE_ENCODING, &no_metadata).map_err(err)?;
            reserve_bytes += topic.len() as u64 + 64;
        }
        writer.write_metadata(&episode_metadata(env, config, meta)).map_err(err)?;
        writer.flush().map_err(err)?;
        recorder.writer = Some(writer);
        recorder.channel_ids = channel_ids;
        recorder.reserve_bytes = reserve_bytes;
        let needed = recorder.file_len.load(Ordering::Relaxed) + reserve_bytes + CHUNK_OVERHEAD_BYTES;
        if needed > config.max_bytes {
            return Err(RecordError::TooSmall { path: path.into(), max_bytes: config.max_bytes, needed });
        }
        recorder.record_state(env, 0, None)?;
        Ok(recorder)
    }

    /// Records the state after one `env.step(action)` that returned `outcome`: scan and
    /// transform every step, grid and path at the grid rate and at the episode's end.
    pub fn record_step(&mut self, env: &Env, action: [f32; 2], outcome: &StepOutcome) -> Result<(), RecordError> {
        let got = outcome.info.step_index;
        if got != self.steps_seen + 1 {
            return Err(RecordError::StepOutOfOrder { path: self.path.clone(), last: self.steps_seen, got });
        }
        debug_assert_eq!(env.episode().steps, got, "outcome of another env or step");
        self.steps_seen = got;
        self.episode_end = outcome.info.end;
        if self.truncated {
            return Ok(());
        }
        self.record_state(env, got, Some(StepFields { action, outcome }))
    }

    /// Whether steps have been left out to respect `max_bytes`.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// The final path of the recording.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the `recording` metadata and the summary, and renames the file to its final name.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        let mut writer = self.writer.take().expect("the writer lives until finish");
        let metadata = self.recording_metadata();
        writer.write_metadata(&metadata).map_err(|source| self.write_error(source))?;
        writer.finish().map_err(|source| self.write_error(source))?;
        let counting = writer.into_inner();
        let finish_error = |source| RecordError::Finish { path: self.partial_path.clone(), source };
        // No fsync: it costs milliseconds on the actor's thread. The rename keeps a crashed
        // process from leaving a half file under the final name; a power cut may lose the newest
        // recordings.
        let file = counting.file.into_inner().map_err(|e| finish_error(e.into_error()))?;
        drop(file);
        std::fs::rename(&self.partial_path, &self.path)
            .map_err(|source| RecordError::Finish { path: self.path.clone(), source })?;
        self.finished = true;
        Ok(RecordingSummary {
            path: self.path.clone(),
            bytes: self.file_len.load(Ordering::Relaxed),
            messages: self.messages,
            truncated: self.truncated,
            last_recorded_step: self.last_recorded_step,
            steps_seen: self.steps_seen,
            episode_end: self.episode_end,
        })
    }

    fn write_error(&self, source: mcap::McapError) -> RecordError {
        RecordError::Write { path: self.partial_path.clone(), source }
    }

    fn time_ns(&self, step_index: u32) -> u64 {
        self.start_time_ns + (step_index as f64 * self.step_s * 1e9).round() as u64
    }

    /// Serialises the state after step `step_index` into the per-channel buffers, then writes
    /// them all if they fit, or marks the recording truncated.
    fn record_state(&mut self, env: &Env, step_index: u32, step: Option<StepFields>) -> Result<(), RecordError> {
        let time = Time::from_ns(self.time_ns(step_index));
        for body in &mut self.bodies {
            body.clear();
        }
        let pose = env.pose();
        let t = pose.translation.vector;
        to_json(
            &mut self.bodies[TF],
            &FrameTransform {
                timestamp: time,
                parent_frame_id: MAP_FRAME,
                child_frame_id: ROBOT_FRAME,
                translation: Vector3 { x: t.x, y: t.y, z: 0.0 },
                rotation: Quaternion::from_yaw(pose.rotation.angle()),
            },
        );
        let beams = env.beams();
        let start_angle = beams.offset_rad(0);
        let mut end_angle = beams.offset_rad(beams.beams() - 1);
        if end_angle < start_angle {
            end_angle += std::f64::consts::TAU; // a full circle wraps at pi
        }
        to_json(
            &mut self.bodies[SCAN],
            &LaserScan {
                timestamp: time,
                frame_id: ROBOT_FRAME,
                pose: FoxglovePose::at(0.0, 0.0),
                start_angle,
                end_angle,
                ranges: env.ranges_m(),
                intensities: &[],
            },
        );
        let ended = step.as_ref().is_some_and(|s| s.outcome.info.end.is_some());
        if self.config.grid_due(step_index) || ended {
            let map = env.occupancy();
            self.cells.clear();
            self.cells.extend((0..map.width() * map.height()).map(|i| (map.probability(i) * 100.0 + 0.5) as u8));
            self.grid(env, time, MAP, "occupancy_percent");
            to_json(
                &mut self.bodies[PATH],
                &PosesInFrame { timestamp: time, frame_id: MAP_FRAME, poses: PathPoses(env.path()) },
            );
        }
        if step_index == 0 {
            let truth = &env.world().truth;
            self.cells.clear();
            self.cells.extend((0..truth.cell_count()).map(|i| if truth.is_occupied(i) { 100 } else { 0 }));
            self.grid(env, time, TRUTH, "occupied_percent");
        }
        if let Some(StepFields { action, outcome }) = step {
            let info = &outcome.info;
            to_json(
                &mut self.bodies[STEP],
                &StepMessage {
                    timestamp: time,
                    step_index,
                    reward: outcome.reward,
                    explored: info.explored,
                    coverage: info.coverage,
                    return_sum: env.episode().return_sum,
                    action: StepAction { v_mps: action[0] as f64, w_radps: action[1] as f64 },
                    shortest_range_m: info.shortest_range_m,
                    distance_m: info.distance_m,
                    blocked: info.blocked,
                    terminal: outcome.terminal,
                    truncated: outcome.truncated,
                    end: info.end.map(|e| Cow::Borrowed(e.as_str())),
                },
            );
        }

        let bytes: u64 =
            self.bodies.iter().filter(|b| !b.is_empty()).map(|b| b.len() as u64 + MESSAGE_OVERHEAD_BYTES).sum();
        if !self.fits(bytes) {
            // The open chunk is counted uncompressed; compress it and look again.
            self.flush_chunk()?;
            if !self.fits(bytes) {
                self.truncated = true;
                return Ok(());
            }
        }
        let log_time = time.to_ns();
        let writer = self.writer.as_mut().expect("the writer lives until finish");
        for slot in WRITE_ORDER {
            let body = &self.bodies[slot];
            if body.is_empty() {
                continue;
            }
            let header = MessageHeader {
                channel_id: self.channel_ids[slot],
                sequence: self.sequences[slot],
                log_time,
                publish_time: log_time,
            };
            writer
                .write_to_known_channel(&header, body)
                .map_err(|source| RecordError::Write { path: self.partial_path.clone(), source })?;
            self.sequences[slot] += 1;
            self.messages += 1;
        }
        self.pending_bytes += bytes;
        self.last_recorded_step = Some(step_index);
        if self.pending_bytes >= CHUNK_BYTES {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// A `foxglove.Grid` of `self.cells` (one uint8 per cell, row 0 at the bottom) in the map
    /// frame, into the buffer of `slot`.
    fn grid(&mut self, env: &Env, time: Time, slot: usize, field: &str) {
        let truth = &env.world().truth;
        let width = truth.width() as u32;
        let resolution_m = truth.resolution_m();
        let origin = truth.origin_m();
        let body = &mut self.bodies[slot];
        to_json(
            body,
            &Grid {
                timestamp: time,
                frame_id: MAP_FRAME,
                pose: FoxglovePose::at(origin.x, origin.y),
                column_count: width,
                cell_size: Vector2 { x: resolution_m, y: resolution_m },
                row_stride: width,
                cell_stride: 1,
                fields: [PackedElementField { name: field, offset: 0, numeric_type: schemas::NUMERIC_TYPE_UINT8 }],
            },
        );
        // `data` last, base64 straight into the body: no escaping pass over ~40 KB of text that
        // needs none, no extra copy.
        debug_assert_eq!(body.last(), Some(&b'}'));
        body.pop();
        body.extend_from_slice(br#","data":""#);
        let start = body.len();
        let encoded_len = base64::encoded_len(self.cells.len(), true).expect("a grid's base64 fits in memory");
        body.resize(start + encoded_len, 0);
        let written = base64::engine::general_purpose::STANDARD
            .encode_slice(&self.cells, &mut body[start..])
            .expect("sized by encoded_len");
        debug_assert_eq!(written, encoded_len);
        body.extend_from_slice(br#""}"#);
    }

    /// Whether `bytes` more of messages keep the file within `max_bytes`, summary included.
    fn fits(&self, bytes: u64) -> bool {
        let used = self.file_len.load(Ordering::Relaxed)
            + self.pending_bytes
            + bytes
            + self.reserve_bytes
            + (self.chunks + 1) * CHUNK_OVERHEAD_BYTES;
        used <= self.config.max_bytes
    }

    /// Compresses and writes out the open chunk; afterwards the file length is exact.
    fn flush_chunk(&mut self) -> Result<(), RecordError> {
        if self.pending_bytes == 0 {
            return Ok(());
        }
        let writer = self.writer.as_mut().expect("the writer lives until finish");
        writer.flush().map_err(|source| RecordError::Write { path: self.partial_path.clone(), source })?;
        self.pending_bytes = 0;
        self.chunks += 1;
        Ok(())
    }

    fn recording_metadata(&self) -> Metadata {
        let mut m = BTreeMap::new();
        m.insert("truncated".into(), self.truncated.to_string());
        m.insert("messages".into(), self.messages.to_string());
        m.insert("steps_seen".into(), self.steps_seen.to_string());
        m.insert("last_recorded_step".into(), self.last_recorded_step.map_or("none".into(), |s| s.to_string()));
        m.insert("episode_end".into(), self.episode_end.map_or("none", |e| e.as_str()).into());
        m.insert("max_bytes".into(), self.config.max_bytes.to_string());
        Metadata { name: RECORDING_METADATA.into(), metadata: m }
    }
}

impl Drop for EpisodeRecorder {
    fn drop(&mut self) {
        if !self.finished {
            // Not finished: no half file stays behind, not even under the partial name.
            drop(self.writer.take());
            let _ = std::fs::remove_file(&self.partial_path);
        }
    }
}

fn to_json<T: serde::Serialize>(buffer: &mut Vec<u8>, value: &T) {
    serde_json::to_writer(buffer, value).expect("these messages always serialise");
}

fn episode_metadata(env: &Env, config: &RecorderConfig, meta: &EpisodeMeta) -> Metadata {
    let sim = env.config();
    let truth = &env.world().truth;
    let entries: [(&str, String); 17] = [
        ("actor_id", meta.actor_id.to_string()),
        ("env_id", meta.env_id.to_string()),
        ("episode_id", meta.episode_id.to_string()),
        ("seed", meta.seed.to_string()),
        ("map_name", meta.map_name.clone()),
        ("map_grid", truth.name().into()),
        ("policy_version", meta.policy_version.to_string()),
        ("start_time_ns", meta.start_time_ns.to_string()),
        ("time", "start_time_ns + round(step_index * step_s * 1e9), ns since the UNIX epoch".into()),
        ("step_s", sim.robot.step_s.to_string()),
        ("max_steps", sim.episode.max_steps.to_string()),
        ("beams", sim.laser.beams.to_string()),
        ("fov_deg", sim.laser.fov_deg.to_string()),
        ("max_range_m", sim.laser.max_range_m.to_string()),
        ("resolution_m", truth.resolution_m().to_string()),
        ("grid_every_steps", config.grid_every_steps.to_string()),
        ("max_bytes", config.max_bytes.to_string()),
    ];
    Metadata { name: EPISODE_METADATA.into(), metadata: entries.into_iter().map(|(k, v)| (k.to_string(), v)).collect() }
}
