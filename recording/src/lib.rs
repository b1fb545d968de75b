//! MCAP recordings of episodes with Foxglove's schemas, for Foxglove Studio.
//!
//! [`EpisodeRecorder`] writes one episode of one [`sim::env::Env`] into one zstd-compressed MCAP
//! file: JSON messages under Foxglove's schemas (`foxglove.LaserScan` on `/scan`,
//! `foxglove.FrameTransform` map -> base_link on `/tf`, `foxglove.Grid` of the occupancy map on
//! `/map` and of the ground truth on `/map/truth`, `foxglove.PosesInFrame` of the path on
//! `/path`) and `explore.Step` (reward, E, coverage, action, end reason) on `/step`. Files are
//! bounded by `max_bytes` (later steps are left out and the file is marked truncated) and appear
//! under their final name only once finished. [`read_info`] and [`read_messages`] read them
//! back.
//!
//! ```
//! use recording::{EpisodeMeta, EpisodeRecorder, RecorderConfig};
//! use sim::{config::SimConfig, env::{Env, Start}, maps};
//! let config = SimConfig::default();
//! let mut env = Env::with_map(&config, maps::builtin("simple", 0.1).unwrap().unwrap());
//! env.reset(7, &Start::Random).unwrap();
//! let path = std::env::temp_dir().join(format!("recording-doc-{}.mcap", std::process::id()));
//! let meta = EpisodeMeta {
//!     actor_id: 0, env_id: 0, episode_id: 0, seed: 7, map_name: "simple".into(), policy_version: 0,
//!     start_time_ns: recording::unix_time_ns(),
//! };
//! let mut recorder = EpisodeRecorder::create(&path, &env, &RecorderConfig::default(), &meta).unwrap();
//! for _ in 0..5 {
//!     let outcome = env.step([0.3, 0.1]).unwrap();
//!     recorder.record_step(&env, [0.3, 0.1], &outcome).unwrap();
//! }
//! let summary = recorder.finish().unwrap();
//! let info = recording::read_info(&summary.path).unwrap();
//! assert_eq!(info.channel("/scan").unwrap().message_count, 6);
//! # std::fs::remove_file(&path).unwrap();
//! ```

pub mod messages;
pub mod reader;
pub mod schemas;
pub mod writer;

pub use reader::{read_info, read_messages, ChannelInfo, ReadError, RecordedMessage, RecordingInfo, SchemaInfo};
pub use writer::{
    topics, unix_time_ns, EpisodeMeta, EpisodeRecorder, RecordError, RecorderConfig, RecordingSummary, MAP_FRAME,
    ROBOT_FRAME,
};
