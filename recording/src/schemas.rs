//! The JSON schemas of the recorded channels: Foxglove's `foxglove.LaserScan`, `foxglove.Grid`,
//! `foxglove.FrameTransform` and `foxglove.PosesInFrame` (field for field as Foxglove's own
//! `jsonschema` definitions, github.com/foxglove/schemas `schemas/jsonschema/`), and this
//! project's `explore.Step`. Foxglove matches schemas by name, so the names must stay exact.

use serde_json::{json, Value};

/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";

/// Foxglove's laser scan.
pub const LASER_SCAN: &str = "foxglove.LaserScan";
/// Foxglove's 2-D grid.
pub const GRID: &str = "foxglove.Grid";
/// Foxglove's transform between two frames.
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
/// Foxglove's list of poses in one frame.
pub const POSES_IN_FRAME: &str = "foxglove.PosesInFrame";
/// This project's per-step record (reward, E, coverage, action, end reason).
pub const STEP: &str = "explore.Step";

/// `foxglove.NumericType` UINT8.
pub const NUMERIC_TYPE_UINT8: u32 = 1;

fn time(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "properties": {
            "sec": { "type": "integer", "minimum": 0 },
            "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
        },
        "description": description
    })
}

fn vector3(description: &str) -> Value {
    json!({
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            "x": { "type": "number", "description": "x coordinate length" },
            "y": { "type": "number", "description": "y coordinate length" },
            "z": { "type": "number", "description": "z coordinate length" }
        }
    })
}

fn quaternion(description: &str) -> Value {
    json!({
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {
            "x": { "type": "number", "description": "x value" },
            "y": { "type": "number", "description": "y value" },
            "z": { "type": "number", "description": "z value" },
            "w": { "type": "number", "description": "w value" }
        }
    })
}

fn pose(description: &str) -> Value {
    json!({
        "title": "foxglove.Pose",
        "description": description,
        "type": "object",
        "properties": {
            "position": vector3("Point denoting position in 3D space"),
            "orientation": quaternion("Quaternion denoting orientation in 3D space")
        }
    })
}

fn object(title: &str, description: &str, properties: Value) -> Value {
    json!({ "title": title, "description": description, "type": "object", "properties": properties })
}

/// `foxglove.LaserScan`.
pub fn laser_scan() -> Value {
    object(
        LASER_SCAN,
        "A single scan from a planar laser range-finder",
        json!({
            "timestamp": time("Timestamp of scan"),
            "frame_id": { "type": "string", "description": "Frame of reference" },
            "pose": pose("Origin of scan relative to frame of reference; points are positioned in the x-y plane relative to this origin; angles are interpreted as counterclockwise rotations around the z axis with 0 rad being in the +x direction"),
            "start_angle": { "type": "number", "description": "Bearing of first point, in radians" },
            "end_angle": { "type": "number", "description": "Bearing of last point, in radians" },
            "ranges": {
                "type": "array",
                "items": { "type": "number" },
                "description": "Distance of detections from origin; assumed to be at equally-spaced angles between `start_angle` and `end_angle`"
            },
            "intensities": { "type": "array", "items": { "type": "number" }, "description": "Intensity of detections" }
        }),
    )
}

fn numeric_type() -> Value {
    let names = ["UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "FLOAT32", "FLOAT64"];
    let one_of: Vec<Value> =
        names.iter().enumerate().map(|(value, name)| json!({ "title": name, "const": value })).collect();
    json!({
        "title": "foxglove.NumericType",
        "description": "Type of data in the field. Integers are stored using little-endian byte order.",
        "oneOf": one_of
    })
}

/// `foxglove.Grid`.
pub fn grid() -> Value {
    object(
        GRID,
        "A 2D grid of data",
        json!({
            "timestamp": time("Timestamp of grid"),
            "frame_id": { "type": "string", "description": "Frame of reference" },
            "pose": pose("Origin of grid's corner relative to frame of reference; grid is positioned in the x-y plane relative to this origin"),
            "column_count": { "type": "integer", "minimum": 0, "description": "Number of grid columns" },
            "cell_size": {
                "title": "foxglove.Vector2",
                "description": "Size of single grid cell along x and y axes, relative to `pose`",
                "type": "object",
                "properties": {
                    "x": { "type": "number", "description": "x coordinate length" },
                    "y": { "type": "number", "description": "y coordinate length" }
                }
            },
            "row_stride": { "type": "integer", "minimum": 0, "description": "Number of bytes between rows in `data`" },
            "cell_stride": { "type": "integer", "minimum": 0, "description": "Number of bytes between cells within a row in `data`" },
            "fields": {
                "type": "array",
                "items": object(
                    "foxglove.PackedElementField",
                    "A field present within each element in a byte array of packed elements.",
                    json!({
                        "name": { "type": "string", "description": "Name of the field" },
                        "offset": { "type": "integer", "minimum": 0, "description": "Byte offset from start of data buffer" },
                        "type": numeric_type()
                    }),
                ),
                "description": "Fields in `data`. `red`, `green`, `blue`, and `alpha` are optional for customizing the grid's color."
            },
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Grid cell data, interpreted using `fields`, in row-major (y-major) order"
            }
        }),
    )
}

/// `foxglove.FrameTransform`.
pub fn frame_transform() -> Value {
    object(
        FRAME_TRANSFORM,
        "A transform between two reference frames in 3D space",
        json!({
            "timestamp": time("Timestamp of transform"),
            "parent_frame_id": { "type": "string", "description": "Name of the parent frame" },
            "child_frame_id": { "type": "string", "description": "Name of the child frame" },
            "translation": vector3("Translation component of the transform"),
            "rotation": quaternion("Rotation component of the transform")
        }),
    )
}

/// `foxglove.PosesInFrame`.
pub fn poses_in_frame() -> Value {
    object(
        POSES_IN_FRAME,
        "An array of timestamped poses for an object or reference frame in 3D space",
        json!({
            "timestamp": time("Timestamp of pose"),
            "frame_id": { "type": "string", "description": "Frame of reference for pose position and orientation" },
            "poses": {
                "type": "array",
                "items": pose("A position and orientation for an object or reference frame in 3D space"),
                "description": "Poses in 3D space"
            }
        }),
    )
}

/// `explore.Step`: one env step of the episode.
pub fn step() -> Value {
    let number = |description: &str| json!({ "type": "number", "description": description });
    object(
        STEP,
        "One env step of an exploration episode",
        json!({
            "timestamp": time("Simulated time of the step"),
            "step_index": { "type": "integer", "minimum": 1, "description": "Steps taken in the episode, including this one" },
            "reward": number("r_t of paper Eq. 9, or the collision penalty"),
            "explored": number("E_t, the fall of total map probability mass this step, cells"),
            "coverage": number("Share of the reachable free cells observed so far, 0..1"),
            "return_sum": number("Sum of rewards so far"),
            "action": object(
                "explore.Action",
                "The action asked for (before clamping to the robot's bounds)",
                json!({
                    "v_mps": number("Linear velocity, m/s"),
                    "w_radps": number("Angular velocity, rad/s")
                }),
            ),
            "shortest_range_m": number("Shortest beam range this step, metres"),
            "distance_m": number("Distance driven this step, metres"),
            "blocked": { "type": "boolean", "description": "A sub-step was refused by a collision" },
            "terminal": { "type": "boolean", "description": "The episode ended for good (bumped or explored)" },
            "truncated": { "type": "boolean", "description": "The episode was cut by the step limit" },
            "end": {
                "type": ["string", "null"],
                "enum": ["explored", "bumped", "step_limit", null],
                "description": "Why the episode ended at this step, null while it goes on"
            }
        }),
    )
}

/// Every schema as (name, JSON text), built once per process.
pub fn all() -> &'static [(&'static str, Vec<u8>)] {
    static ALL: std::sync::OnceLock<Vec<(&'static str, Vec<u8>)>> = std::sync::OnceLock::new();
    ALL.get_or_init(build_all)
}

fn build_all() -> Vec<(&'static str, Vec<u8>)> {
    [
        (LASER_SCAN, laser_scan()),
        (GRID, grid()),
        (FRAME_TRANSFORM, frame_transform()),
        (POSES_IN_FRAME, poses_in_frame()),
        (STEP, step()),
    ]
    .into_iter()
    .map(|(name, schema)| (name, serde_json::to_vec(&schema).expect("a JSON value serialises")))
    .collect()
}
