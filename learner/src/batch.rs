//! Decoding a replay [`SampleBatch`] (columnar little-endian f32 bytes) into a ddpg
//! [`Minibatch`], checking every length and value on the way (the replay server checked them
//! when it wrote them; the learner checks again where it reads them).

use ddpg::Minibatch;
use proto::v1::SampleBatch;

/// Why a sample batch was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BatchError {
    /// The batch's dimensions are not the agent's.
    #[error("batch {field} is {found}, the agent's is {expected}")]
    Dimension {
        /// `obs_dim` or `action_dim`.
        field: &'static str,
        /// The agent's.
        expected: usize,
        /// The batch's.
        found: usize,
    },
    /// More rows than the learner asked for.
    #[error("batch has {count} rows, more than the {max} requested")]
    TooManyRows {
        /// Rows in the batch.
        count: usize,
        /// Rows requested.
        max: usize,
    },
    /// A column has the wrong number of bytes for `count` rows.
    #[error("batch column {column} has {found} bytes, {count} rows need {expected}")]
    Length {
        /// The column.
        column: &'static str,
        /// Rows in the batch.
        count: usize,
        /// Bytes expected.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
    /// A value is NaN or infinite.
    #[error("batch column {column} row {row} is not finite")]
    NonFinite {
        /// The column.
        column: &'static str,
        /// The row.
        row: usize,
    },
    /// An importance weight outside (0, 1].
    #[error("batch weight of row {row} is not in (0, 1]")]
    Weight {
        /// The row.
        row: usize,
    },
    /// A terminal flag other than 0 or 1.
    #[error("batch terminal flag of row {row} is {value}, must be 0 or 1")]
    TerminalFlag {
        /// The row.
        row: usize,
        /// The byte found.
        value: u8,
    },
}

fn f32_column<'a>(
    column: &'static str,
    bytes: &'a [u8],
    count: usize,
    width: usize,
) -> Result<impl Iterator<Item = f32> + 'a, BatchError> {
    let expected = count * width * 4;
    if bytes.len() != expected {
        return Err(BatchError::Length { column, count, expected, found: bytes.len() });
    }
    let mut values = bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]));
    if let Some(index) = values.clone().position(|v| !v.is_finite()) {
        return Err(BatchError::NonFinite { column, row: index / width.max(1) });
    }
    Ok(std::iter::from_fn(move || values.next()))
}

/// Decodes `batch` into `out` (cleared first; its allocation is reused). A batch with `count` 0
/// only carries episode summaries and leaves `out` empty. On error `out` is left empty.
pub fn decode_batch(
    batch: &SampleBatch,
    obs_dim: usize,
    action_dim: usize,
    rows_max: usize,
    out: &mut Minibatch,
) -> Result<(), BatchError> {
    out.clear();
    let count = batch.count as usize;
    if count == 0 {
        return Ok(());
    }
    if count > rows_max {
        return Err(BatchError::TooManyRows { count, max: rows_max });
    }
    if batch.obs_dim as usize != obs_dim {
        return Err(BatchError::Dimension { field: "obs_dim", expected: obs_dim, found: batch.obs_dim as usize });
    }
    if batch.action_dim as usize != action_dim {
        return Err(BatchError::Dimension {
            field: "action_dim",
            expected: action_dim,
            found: batch.action_dim as usize,
        });
    }
    if batch.terminal.len() != count {
        return Err(BatchError::Length { column: "terminal", count, expected: count, found: batch.terminal.len() });
    }
    if let Some(row) = batch.terminal.iter().position(|&flag| flag > 1) {
        return Err(BatchError::TerminalFlag { row, value: batch.terminal[row] });
    }
    // policy_version is per row, or absent (it feeds a metric only).
    if !batch.policy_version.is_empty() && batch.policy_version.len() != count {
        return Err(BatchError::Length {
            column: "policy_version",
            count,
            expected: count * 8,
            found: batch.policy_version.len() * 8,
        });
    }
    // Prioritised replay's keys and weights come together, per row, or not at all.
    let prioritized = !(batch.key.is_empty() && batch.weight.is_empty());
    if prioritized && batch.key.len() != count {
        return Err(BatchError::Length { column: "key", count, expected: count * 8, found: batch.key.len() * 8 });
    }
    // Check every column before writing any, so that a bad batch leaves `out` empty.
    let weight = if prioritized { Some(f32_column("weight", &batch.weight, count, 1)?) } else { None };
    let obs = f32_column("obs", &batch.obs, count, obs_dim)?;
    let action = f32_column("action", &batch.action, count, action_dim)?;
    let reward = f32_column("reward", &batch.reward, count, 1)?;
    let next_obs = f32_column("next_obs", &batch.next_obs, count, obs_dim)?;
    out.obs.extend(obs);
    out.action.extend(action);
    out.reward.extend(reward);
    out.next_obs.extend(next_obs);
    out.terminal.extend(batch.terminal.iter().map(|&flag| flag == 1));
    if let Some(weight) = weight {
        out.weight.extend(weight);
        if let Some(row) = out.weight.iter().position(|&w| !(w > 0.0 && w <= 1.0)) {
            out.clear();
            return Err(BatchError::Weight { row });
        }
    }
    debug_assert_eq!(out.len(), count);
    Ok(())
}

/// Encodes a minibatch as a [`SampleBatch`] (the replay server's layout): for tests and fakes.
/// Importance weights, when the minibatch has them, go with keys `0..len`.
pub fn encode_batch(batch: &Minibatch, obs_dim: usize, action_dim: usize) -> SampleBatch {
    let bytes = |values: &[f32]| values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    let key = if batch.weight.is_empty() { Vec::new() } else { (0..batch.len() as u64).collect() };
    SampleBatch {
        count: batch.len() as u32,
        obs_dim: obs_dim as u32,
        action_dim: action_dim as u32,
        obs: bytes(&batch.obs).into(),
        action: bytes(&batch.action).into(),
        reward: bytes(&batch.reward).into(),
        next_obs: bytes(&batch.next_obs).into(),
        terminal: batch.terminal.iter().map(|&t| t as u8).collect::<Vec<u8>>().into(),
        policy_version: vec![0; batch.len()],
        episodes: Vec::new(),
        inserts_total: 0,
        size: batch.len() as u64,
        key,
        weight: bytes(&batch.weight).into(),
    }
}
