//! The JSON bodies of the recorded messages, serialised straight from borrowed env state into
//! reused buffers (no per-step allocation beyond buffer growth).

use serde::ser::{Serialize, Serializer};
use sim::robot::Pose;
use std::borrow::Cow;

/// A Foxglove time: whole seconds and nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Time {
    /// Seconds since the UNIX epoch.
    pub sec: u64,
    /// Nanoseconds, 0..1e9.
    pub nsec: u32,
}

impl Time {
    /// Splits nanoseconds since the UNIX epoch.
    pub fn from_ns(ns: u64) -> Self {
        Self { sec: ns / 1_000_000_000, nsec: (ns % 1_000_000_000) as u32 }
    }
    /// Back to nanoseconds since the UNIX epoch.
    pub fn to_ns(self) -> u64 {
        self.sec * 1_000_000_000 + self.nsec as u64
    }
}

#[derive(serde::Serialize)]
pub(crate) struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(serde::Serialize)]
pub(crate) struct Vector2 {
    pub x: f64,
    pub y: f64,
}

#[derive(serde::Serialize)]
pub(crate) struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quaternion {
    pub const IDENTITY: Self = Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };

    /// A rotation by `yaw_rad` about +z.
    pub fn from_yaw(yaw_rad: f64) -> Self {
        let (s, c) = (0.5 * yaw_rad).sin_cos();
        Self { x: 0.0, y: 0.0, z: s, w: c }
    }
}

#[derive(serde::Serialize)]
pub(crate) struct FoxglovePose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl FoxglovePose {
    pub fn of(pose: &Pose) -> Self {
        let t = pose.translation.vector;
        Self { position: Vector3 { x: t.x, y: t.y, z: 0.0 }, orientation: Quaternion::from_yaw(pose.rotation.angle()) }
    }
    pub fn at(x: f64, y: f64) -> Self {
        Self { position: Vector3 { x, y, z: 0.0 }, orientation: Quaternion::IDENTITY }
    }
}

/// `foxglove.LaserScan`.
#[derive(serde::Serialize)]
pub(crate) struct LaserScan<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub pose: FoxglovePose,
    pub start_angle: f64,
    pub end_angle: f64,
    pub ranges: &'a [f64],
    pub intensities: &'a [f64],
}

#[derive(serde::Serialize)]
pub(crate) struct PackedElementField<'a> {
    pub name: &'a str,
    pub offset: u32,
    #[serde(rename = "type")]
    pub numeric_type: u32,
}

/// `foxglove.Grid` without its `data`, which the recorder appends as base64.
#[derive(serde::Serialize)]
pub(crate) struct Grid<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub pose: FoxglovePose,
    pub column_count: u32,
    pub cell_size: Vector2,
    pub row_stride: u32,
    pub cell_stride: u32,
    pub fields: [PackedElementField<'a>; 1],
}

/// `foxglove.FrameTransform`.
#[derive(serde::Serialize)]
pub(crate) struct FrameTransform<'a> {
    pub timestamp: Time,
    pub parent_frame_id: &'a str,
    pub child_frame_id: &'a str,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// A path as Foxglove poses, serialised lazily from the env's poses.
pub(crate) struct PathPoses<'a>(pub &'a [Pose]);

impl Serialize for PathPoses<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_seq(self.0.iter().map(FoxglovePose::of))
    }
}

/// `foxglove.PosesInFrame`.
#[derive(serde::Serialize)]
pub(crate) struct PosesInFrame<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub poses: PathPoses<'a>,
}

/// The action of an `explore.Step`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepAction {
    /// Linear velocity asked for, m/s.
    pub v_mps: f64,
    /// Angular velocity asked for, rad/s.
    pub w_radps: f64,
}

/// `explore.Step`, as written and as read back.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepMessage {
    /// Simulated time of the step.
    pub timestamp: Time,
    /// Steps taken in the episode, including this one.
    pub step_index: u32,
    /// r_t.
    pub reward: f64,
    /// E_t, cells.
    pub explored: f64,
    /// Coverage so far, 0..1.
    pub coverage: f64,
    /// Sum of rewards so far.
    pub return_sum: f64,
    /// The action asked for.
    pub action: StepAction,
    /// Shortest beam range, metres.
    pub shortest_range_m: f64,
    /// Distance driven this step, metres.
    pub distance_m: f64,
    /// A sub-step was refused by a collision.
    pub blocked: bool,
    /// The episode ended for good.
    pub terminal: bool,
    /// The episode was cut by the step limit.
    pub truncated: bool,
    /// `EndReason::as_str` of the end, `None` while the episode goes on.
    pub end: Option<Cow<'static, str>>,
}
