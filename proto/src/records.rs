//! The shared-memory record types: fixed size, `#[repr(C)]`, plain numbers only, with a layout
//! version so that a process built against another layout is refused record by record.
//!
//! A record is checked where it is written ([`Transition::validate`] before publishing) and again
//! where it is read (replay validates every record it receives).

use iceoryx2::prelude::ZeroCopySend;

/// Bumped whenever a record's fields change.
pub const LAYOUT_VERSION: u32 = 1;

/// Largest observation vector a record carries; `obs_dim` says how much of it is used.
pub const OBS_CAPACITY: usize = 64;

/// Action dimension (v, w).
pub const ACTION_DIM: usize = 2;

/// `Transition::flags`: the episode ended for good (bumped or explored): do not bootstrap.
pub const FLAG_TERMINAL: u32 = 1;
/// `Transition::flags`: the episode was cut by the step limit: bootstrap.
pub const FLAG_TRUNCATED: u32 = 2;

/// One environment step, as an actor publishes it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("explore.v1.Transition")]
#[repr(C)]
pub struct Transition {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout_version: u32,
    /// The actor process that produced it.
    pub actor_id: u32,
    /// The env within the actor.
    pub env_id: u32,
    /// Step within the episode, from 1.
    pub step_index: u32,
    /// Episode counter of this env (unique per actor and env).
    pub episode_id: u64,
    /// Per-actor sequence number, from 0 (publishers have no mutual ordering).
    pub sequence: u64,
    /// The policy version that chose the action (0 = the actor's initial policy).
    pub policy_version: u64,
    /// Used length of `obs` and `next_obs`.
    pub obs_dim: u32,
    /// [`FLAG_TERMINAL`] and / or [`FLAG_TRUNCATED`] (never both).
    pub flags: u32,
    /// r_t.
    pub reward: f32,
    /// Zero (keeps the record free of padding).
    pub reserved: u32,
    /// The action applied, (v m/s, w rad/s), noise included.
    pub action: [f32; ACTION_DIM],
    /// s_t.
    pub obs: [f32; OBS_CAPACITY],
    /// s_{t+1}.
    pub next_obs: [f32; OBS_CAPACITY],
}

/// What is wrong with a record.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RecordError {
    /// Written by a process with another record layout.
    #[error("record layout version {got}, expected {expected}")]
    LayoutVersion { got: u32, expected: u32 },
    /// `obs_dim` is zero or exceeds the capacity.
    #[error("obs_dim {0} outside 1..={OBS_CAPACITY}")]
    ObsDim(u32),
    /// Terminal and truncated at once, or unknown flag bits.
    #[error("invalid flags {0:#x}")]
    Flags(u32),
    /// A NaN or infinite value in the named field.
    #[error("non-finite value in `{0}`")]
    NonFinite(&'static str),
}

impl RecordError {
    /// Whether the record was refused for its layout (as opposed to its values).
    pub fn is_layout(&self) -> bool {
        matches!(self, RecordError::LayoutVersion { .. })
    }
}

impl Transition {
    /// An all-zero record of the current layout.
    pub fn zeroed() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            env_id: 0,
            step_index: 0,
            episode_id: 0,
            sequence: 0,
            policy_version: 0,
            obs_dim: 0,
            flags: 0,
            reward: 0.0,
            reserved: 0,
            action: [0.0; ACTION_DIM],
            obs: [0.0; OBS_CAPACITY],
            next_obs: [0.0; OBS_CAPACITY],
        }
    }

    /// Whether the transition ends its episode for good.
    pub fn is_terminal(&self) -> bool {
        self.flags & FLAG_TERMINAL != 0
    }

    /// Checks layout, sizes, flags and that every used value is finite.
    pub fn validate(&self) -> Result<(), RecordError> {
        if self.layout_version != LAYOUT_VERSION {
            return Err(RecordError::LayoutVersion { got: self.layout_version, expected: LAYOUT_VERSION });
        }
        let dim = self.obs_dim as usize;
        if dim == 0 || dim > OBS_CAPACITY {
            return Err(RecordError::ObsDim(self.obs_dim));
        }
        if self.flags & !(FLAG_TERMINAL | FLAG_TRUNCATED) != 0 || self.flags == FLAG_TERMINAL | FLAG_TRUNCATED {
            return Err(RecordError::Flags(self.flags));
        }
        if !self.reward.is_finite() {
            return Err(RecordError::NonFinite("reward"));
        }
        if !self.action.iter().all(|v| v.is_finite()) {
            return Err(RecordError::NonFinite("action"));
        }
        if !self.obs[..dim].iter().all(|v| v.is_finite()) {
            return Err(RecordError::NonFinite("obs"));
        }
        if !self.next_obs[..dim].iter().all(|v| v.is_finite()) {
            return Err(RecordError::NonFinite("next_obs"));
        }
        Ok(())
    }

    /// The record as its in-memory bytes (for the gRPC insert path).
    pub fn as_bytes(&self) -> &[u8] {
        // SAFETY: `Transition` is `repr(C)`, `Copy`, made only of u32/u64/f32 fields whose
        // sizes leave no padding (checked by `RECORD_SIZE_BYTES` below).
        unsafe { std::slice::from_raw_parts(self as *const Self as *const u8, std::mem::size_of::<Self>()) }
    }

    /// Reads a record from exactly [`RECORD_SIZE_BYTES`] bytes (any alignment).
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != RECORD_SIZE_BYTES {
            return None;
        }
        let mut record = Self::zeroed();
        // SAFETY: every bit pattern is a valid `Transition` (plain integers and floats), and the
        // lengths match.
        unsafe {
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), &mut record as *mut Self as *mut u8, RECORD_SIZE_BYTES)
        };
        Some(record)
    }
}

/// Size of one [`Transition`], bytes.
pub const RECORD_SIZE_BYTES: usize = std::mem::size_of::<Transition>();
// No padding: 4 x u32 + 3 x u64 + 2 x u32 + f32 + u32 + the arrays.
const _: () = assert!(RECORD_SIZE_BYTES == 4 * 4 + 3 * 8 + 2 * 4 + 4 + 4 + 4 * (ACTION_DIM + 2 * OBS_CAPACITY));

/// `EpisodeSummary::end_reason` codes.
pub const END_EXPLORED: u32 = 1;
/// Bumped: three identical poses.
pub const END_BUMPED: u32 = 2;
/// The step budget ran out.
pub const END_STEP_LIMIT: u32 = 3;

/// Name of an end-reason code.
pub fn end_reason_name(code: u32) -> &'static str {
    match code {
        END_EXPLORED => "explored",
        END_BUMPED => "bumped",
        END_STEP_LIMIT => "step_limit",
        _ => "unknown",
    }
}

/// The end of one episode, as an actor publishes it.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("explore.v1.EpisodeSummary")]
#[repr(C)]
pub struct EpisodeSummary {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout_version: u32,
    /// The actor process.
    pub actor_id: u32,
    /// The env within the actor.
    pub env_id: u32,
    /// `END_*` code.
    pub end_reason: u32,
    /// Episode counter of this env.
    pub episode_id: u64,
    /// The policy version at the episode's last step.
    pub policy_version: u64,
    /// Return G.
    pub episode_return: f64,
    /// Coverage at the end, 0..1.
    pub coverage: f64,
    /// Metres driven.
    pub distance_m: f64,
    /// Steps taken.
    pub steps: u32,
    /// Zero (keeps the size a multiple of 8).
    pub reserved: u32,
}

impl EpisodeSummary {
    /// Checks layout, code and values.
    pub fn validate(&self) -> Result<(), RecordError> {
        if self.layout_version != LAYOUT_VERSION {
            return Err(RecordError::LayoutVersion { got: self.layout_version, expected: LAYOUT_VERSION });
        }
        if !(END_EXPLORED..=END_STEP_LIMIT).contains(&self.end_reason) {
            return Err(RecordError::Flags(self.end_reason));
        }
        if !(self.episode_return.is_finite() && self.coverage.is_finite() && self.distance_m.is_finite()) {
            return Err(RecordError::NonFinite("episode summary"));
        }
        Ok(())
    }
}

/// The insert side of the replay ratio, as a replay server publishes it to the actors on its
/// host: an actor holds its envs while `inserts_total >= inserts_allowed` (the learner has not
/// sampled the rows already inserted `replay.samples_per_insert` times yet), so a host's actors
/// never outrun its learner and the ratio stays `samples_per_insert` whatever the actor count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("explore.v1.InsertGate")]
#[repr(C)]
pub struct InsertGate {
    /// [`LAYOUT_VERSION`] of the writer.
    pub layout_version: u32,
    /// Zero (keeps the size a multiple of 8).
    pub reserved: u32,
    /// Rows the replay server has inserted so far.
    pub inserts_total: u64,
    /// Rows it takes before the learner's sampling must catch up (`u64::MAX`: no limit).
    pub inserts_allowed: u64,
}

/// An actor that has heard no gate for this long (its replay server gone or stopped) goes on
/// stepping: a gate of a dead server never holds the actors (the replay server republishes at
/// least every 50 ms).
pub const GATE_STALE: std::time::Duration = std::time::Duration::from_secs(1);

impl InsertGate {
    /// Whether an actor must hold its envs.
    pub fn holds(&self) -> bool {
        self.layout_version == LAYOUT_VERSION && self.inserts_total >= self.inserts_allowed
    }
}
