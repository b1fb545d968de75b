//! Snapshots of the store in `<run-dir>/replay/`: written every `replay.snapshot_every_s` by a
//! thread of their own (and once more at shutdown), read back at start, so that a replay killed
//! with SIGKILL loses at most one interval of experience.
//!
//! **Written while inserts and sampling go on.** The store's lock is never held for the whole
//! copy: ring slots are copied [`CHUNK_SLOTS`] at a time under one lock hold each, and every
//! chunk is encoded, hashed and written to a `BufWriter` outside the lock. The slot of insert
//! key `k` is `k % capacity`, so slots are stable, and a row is always copied whole (under the
//! lock) together with its priority leaf.
//!
//! **Consistency rule.** Let `L` be the ring's length when the copy starts (read under the
//! lock); slots `0..L` are copied in chunks.
//! - The ring was not full (`L < capacity`): the snapshot records `len = next = inserts_total =
//!   L`. Rows inserted during the copy (slots `L..`) are left out; this is the ring as it stood
//!   at the start.
//! - The ring was full: `next` and `inserts_total` (and every other counter) are read together
//!   under the lock after the last chunk. A slot overwritten during the copy holds either its
//!   older or its newer transition, whole either way: the snapshot is fuzzy by at most the
//!   inserts made while it was written, never torn.
//!
//! `samples_total`, `batches_total` and `episodes_total` are read at the end too, so the rate
//! limiter goes on where it was. Per-actor tracks are rebuilt from the rows at restore (each
//! actor's sequence goes on from its newest row, so the rows it published while no replay held
//! them count as lost); reject counters and queued episode summaries are not kept.
//!
//! **Format** (every number little-endian):
//! - header, 40 bytes: magic [`MAGIC`], format version [`FORMAT_VERSION`] (u32), record layout
//!   version [`proto::records::LAYOUT_VERSION`] (u32), obs_dim (u32), flags (u32, bit 0:
//!   priorities kept), capacity (u64), len (u64);
//! - `len` rows in slot order, [`row_bytes`] each: the record's fixed fields as in
//!   [`Transition`] (layout version through `reserved`), the action, then only the used
//!   `obs_dim` floats of `obs` and of `next_obs` (the unused tail is restored as 0; the store
//!   never reads it);
//! - with priorities, `len` sum-tree leaves (f64), one per row;
//! - trailer, 48 bytes: next, inserts_total, samples_total, batches_total, episodes_total (u64),
//!   max_leaf (f64);
//! - checksum (u64): [`Fnv64`] of every byte before it.
//!
//! No size cap: the file is streamed, lengths are u64, and its exact size follows from the header
//! (a shorter file is reported as truncated).
//!
//! **Atomic.** A snapshot is written to `snapshot-<inserts_total:016>.bin.partial`, fsynced,
//! renamed to `snapshot-<inserts_total:016>.bin` and the directory fsynced; then all but the
//! newest `replay.snapshots_kept` files are deleted. A `.partial` left by a crash is removed at
//! start.
//!
//! **Restore** (before the receive thread starts): the newest snapshot is read and checked
//! (magic, versions, exact length, obs_dim against the run's observation size, ring counters,
//! every row's record check, the checksum); any fault is an error naming the file and what is
//! wrong, and replay does not start (`--fresh` moves the snapshots aside and starts empty).
//! With another `replay.capacity` than the snapshot's, the newest `min(len, capacity)` rows are
//! restored in their slots (`key % capacity`); only a larger capacity than a full snapshot ring
//! is refused (a ring that is not full cannot hold rows whose insert keys do not start at 0).
//! A snapshot without priorities restored into a prioritised store gives every row the leaf 1.0;
//! one with priorities restored into a uniform store drops them.

use crate::store::{ReplayStore, RestoredState, Ring, SnapshotCounters};
use proto::records::{Transition, ACTION_DIM, LAYOUT_VERSION, OBS_CAPACITY};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The snapshot directory inside the run directory.
pub const DIR: &str = "replay";
/// First bytes of every snapshot file.
pub const MAGIC: [u8; 8] = *b"REPLSNP\0";
/// Bumped whenever the file layout changes.
pub const FORMAT_VERSION: u32 = 1;
/// Ring slots copied per lock hold.
pub const CHUNK_SLOTS: usize = 4096;
/// Header size, bytes.
pub const HEADER_BYTES: u64 = 8 + 4 * 4 + 8 * 2;
/// Trailer size, bytes.
pub const TRAILER_BYTES: u64 = 6 * 8;
/// Header flag: sum-tree leaves follow the rows.
const FLAG_PRIORITIES: u32 = 1;
/// A row's fixed part: the record's fields through `reserved` (56 bytes) and the action.
const ROW_FIXED_BYTES: usize = 4 * 4 + 3 * 8 + 4 * 4 + 4 * ACTION_DIM;
/// Largest capacity a snapshot may claim (`replay.capacity`'s upper bound).
const CAPACITY_MAX: u64 = 100_000_000;
/// Buffer of the file writer and reader, bytes.
const IO_BUFFER_BYTES: usize = 1 << 20;
/// Longest single sleep of the snapshot thread, so that it sees shutdown promptly.
const WAIT_STEP: Duration = Duration::from_millis(100);
const PREFIX: &str = "snapshot-";
const SUFFIX: &str = ".bin";
const PARTIAL_SUFFIX: &str = ".bin.partial";

/// Bytes of one row of a snapshot of `obs_dim`.
pub fn row_bytes(obs_dim: u32) -> usize {
    ROW_FIXED_BYTES + 2 * 4 * obs_dim as usize
}

/// Size of a whole snapshot file, bytes.
pub fn file_bytes(obs_dim: u32, len: u64, prioritized: bool) -> u64 {
    let leaf = if prioritized { 8 } else { 0 };
    HEADER_BYTES + len * (row_bytes(obs_dim) as u64 + leaf) + TRAILER_BYTES + 8
}

/// A snapshot fault: the file and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("replay snapshot {}: {message}", path.display())]
pub struct SnapshotError {
    /// The file (or directory) concerned.
    pub path: PathBuf,
    /// What is wrong.
    pub message: String,
}

fn fault(path: &Path, message: impl Into<String>) -> SnapshotError {
    SnapshotError { path: path.to_path_buf(), message: message.into() }
}

/// FNV-1a 64 over little-endian 64-bit words (a trailing partial word byte by byte), streaming:
/// the same hash however the input is split. Eight times fewer multiplications than byte-wise
/// FNV-1a; it detects corruption, not tampering.
#[derive(Debug, Clone)]
pub struct Fnv64 {
    hash: u64,
    pending: [u8; 8],
    pending_len: usize,
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

impl Default for Fnv64 {
    fn default() -> Self {
        Self { hash: FNV_OFFSET, pending: [0; 8], pending_len: 0 }
    }
}

impl Fnv64 {
    fn word(&mut self, bytes: &[u8]) {
        let mut w = [0u8; 8];
        w.copy_from_slice(bytes);
        self.hash = (self.hash ^ u64::from_le_bytes(w)).wrapping_mul(FNV_PRIME);
    }

    /// Adds `bytes`.
    pub fn update(&mut self, mut bytes: &[u8]) {
        if self.pending_len > 0 {
            let take = (8 - self.pending_len).min(bytes.len());
            self.pending[self.pending_len..self.pending_len + take].copy_from_slice(&bytes[..take]);
            self.pending_len += take;
            bytes = &bytes[take..];
            if self.pending_len < 8 {
                return;
            }
            let pending = self.pending;
            self.word(&pending);
            self.pending_len = 0;
        }
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            self.word(w);
        }
        let rest = words.remainder();
        self.pending[..rest.len()].copy_from_slice(rest);
        self.pending_len = rest.len();
    }

    /// The hash of everything added.
    pub fn finish(&self) -> u64 {
        self.pending[..self.pending_len].iter().fold(self.hash, |h, &b| (h ^ b as u64).wrapping_mul(FNV_PRIME))
    }
}

/// What one snapshot write produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Written {
    /// The snapshot file.
    pub path: PathBuf,
    /// Rows written.
    pub rows: u64,
    /// File size, bytes.
    pub bytes: u64,
    /// The `inserts_total` recorded.
    pub inserts_total: u64,
    /// Wall time of the write (copy, fsync, rename, pruning), seconds.
    pub seconds: f64,
}

/// What a restore read.
#[derive(Debug, Clone, PartialEq)]
pub struct Restored {
    /// The snapshot file.
    pub path: PathBuf,
    /// Rows restored (`min(len, capacity)`).
    pub rows: u64,
    /// Rows the snapshot held.
    pub snapshot_rows: u64,
    /// The `inserts_total` restored.
    pub inserts_total: u64,
    /// Wall time of reading, checking and installing, seconds.
    pub seconds: f64,
}

/// A writer that hashes and counts every byte it passes on.
struct HashWriter<W: Write> {
    inner: W,
    hash: Fnv64,
    bytes: u64,
}

impl<W: Write> HashWriter<W> {
    fn put(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.hash.update(bytes);
        self.bytes += bytes.len() as u64;
        self.inner.write_all(bytes)
    }
}

fn push_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn push_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn push_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn encode_row(out: &mut Vec<u8>, r: &Transition, dim: usize) {
    for v in [r.layout_version, r.actor_id, r.env_id, r.step_index] {
        push_u32(out, v);
    }
    for v in [r.episode_id, r.sequence, r.policy_version] {
        push_u64(out, v);
    }
    push_u32(out, r.obs_dim);
    push_u32(out, r.flags);
    push_f32s(out, &[r.reward]);
    push_u32(out, r.reserved);
    push_f32s(out, &r.action);
    push_f32s(out, &r.obs[..dim]);
    push_f32s(out, &r.next_obs[..dim]);
}

/// Little-endian field reader over one encoded block (bounds known by construction).
struct Fields<'a> {
    bytes: &'a [u8],
}

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.bytes[..N]);
        self.bytes = &self.bytes[N..];
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f32s(&mut self, out: &mut [f32]) {
        for v in out {
            *v = self.f32();
        }
    }
}

fn decode_row(bytes: &[u8], dim: usize) -> Transition {
    let mut f = Fields { bytes };
    let mut r = Transition::zeroed();
    r.layout_version = f.u32();
    r.actor_id = f.u32();
    r.env_id = f.u32();
    r.step_index = f.u32();
    r.episode_id = f.u64();
    r.sequence = f.u64();
    r.policy_version = f.u64();
    r.obs_dim = f.u32();
    r.flags = f.u32();
    r.reward = f.f32();
    r.reserved = f.u32();
    f.f32s(&mut r.action);
    f.f32s(&mut r.obs[..dim]);
    f.f32s(&mut r.next_obs[..dim]);
    r
}

/// The snapshot file name for `inserts_total`.
pub fn file_name(inserts_total: u64) -> String {
    format!("{PREFIX}{inserts_total:016}{SUFFIX}")
}

/// The `inserts_total` a snapshot file's name carries (`None`: not a snapshot name).
fn parse_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix(PREFIX)?.strip_suffix(SUFFIX)?;
    (digits.len() == 16 && digits.bytes().all(|b| b.is_ascii_digit())).then(|| digits.parse().ok()).flatten()
}

/// The snapshot files in `dir`, oldest first (by the `inserts_total` in their names); a missing
/// directory has none.
pub fn list(dir: &Path) -> Result<Vec<PathBuf>, SnapshotError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(fault(dir, format!("list: {e}"))),
    };
    let mut found = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| fault(dir, format!("list: {e}")))?;
        if let Some(n) = entry.file_name().to_str().and_then(parse_name) {
            found.push((n, entry.path()));
        }
    }
    found.sort();
    Ok(found.into_iter().map(|(_, p)| p).collect())
}

/// Removes every `.partial` snapshot in `dir` (left by a crash mid-write); returns them.
pub fn remove_partials(dir: &Path) -> Result<Vec<PathBuf>, SnapshotError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(fault(dir, format!("list: {e}"))),
    };
    let mut removed = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| fault(dir, format!("list: {e}")))?;
        let name = entry.file_name();
        if name.to_str().is_some_and(|n| n.starts_with(PREFIX) && n.ends_with(PARTIAL_SUFFIX)) {
            let path = entry.path();
            std::fs::remove_file(&path).map_err(|e| fault(&path, format!("remove: {e}")))?;
            removed.push(path);
        }
    }
    Ok(removed)
}

/// Deletes all but the newest `kept` (at least 1) snapshots in `dir`.
pub fn prune(dir: &Path, kept: usize) -> Result<(), SnapshotError> {
    let files = list(dir)?;
    let drop = files.len().saturating_sub(kept.max(1));
    for path in &files[..drop] {
        std::fs::remove_file(path).map_err(|e| fault(path, format!("remove: {e}")))?;
    }
    Ok(())
}

/// `--fresh`: moves every snapshot (and `.partial`) in `dir` into a new `dir/fresh-<unix ms>/`,
/// so that none is restored or pruned; returns that folder, or `None` when there was nothing.
pub fn set_aside(dir: &Path) -> Result<Option<(PathBuf, usize)>, SnapshotError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(fault(dir, format!("list: {e}"))),
    };
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| fault(dir, format!("list: {e}")))?;
        if entry.file_name().to_str().is_some_and(|n| n.starts_with(PREFIX) && entry.path().is_file()) {
            files.push(entry.path());
        }
    }
    if files.is_empty() {
        return Ok(None);
    }
    let ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis());
    let aside = dir.join(format!("fresh-{ms}"));
    std::fs::create_dir_all(&aside).map_err(|e| fault(&aside, format!("create: {e}")))?;
    for path in &files {
        let to = aside.join(path.file_name().unwrap_or_default());
        std::fs::rename(path, &to).map_err(|e| fault(path, format!("move to {}: {e}", to.display())))?;
    }
    Ok(Some((aside, files.len())))
}

fn sync_dir(dir: &Path) -> Result<(), SnapshotError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(|e| fault(dir, format!("fsync the directory: {e}")))
}

/// Writes one snapshot of `store` into `dir` (created if missing) and keeps the newest `kept`.
/// `cancel` is asked between chunks: when it says true the `.partial` is removed and `Ok(None)`
/// returned (the periodic thread at shutdown; the final snapshot follows).
pub fn write(
    store: &ReplayStore,
    dir: &Path,
    kept: usize,
    cancel: &dyn Fn() -> bool,
) -> Result<Option<Written>, SnapshotError> {
    let started = Instant::now();
    std::fs::create_dir_all(dir).map_err(|e| fault(dir, format!("create: {e}")))?;
    let start = store.snapshot_start();
    let partial = dir.join(format!("{PREFIX}{:016}{PARTIAL_SUFFIX}", store.inserts_total()));
    let result = write_partial(store, &partial, start, cancel);
    let counters = match result {
        Ok(Some(counters)) => counters,
        Ok(None) => {
            let _ = std::fs::remove_file(&partial);
            return Ok(None);
        }
        Err(e) => {
            let _ = std::fs::remove_file(&partial);
            return Err(e);
        }
    };
    let path = dir.join(file_name(counters.inserts_total));
    std::fs::rename(&partial, &path).map_err(|e| fault(&partial, format!("rename to {}: {e}", path.display())))?;
    sync_dir(dir)?;
    prune(dir, kept)?;
    Ok(Some(Written {
        path,
        rows: start.len as u64,
        bytes: file_bytes(start.obs_dim, start.len as u64, start.prioritized),
        inserts_total: counters.inserts_total,
        seconds: started.elapsed().as_secs_f64(),
    }))
}

/// Streams the snapshot into `partial` and fsyncs it; returns the counters recorded.
fn write_partial(
    store: &ReplayStore,
    partial: &Path,
    start: crate::store::SnapshotStart,
    cancel: &dyn Fn() -> bool,
) -> Result<Option<SnapshotCounters>, SnapshotError> {
    let io = |e: std::io::Error| fault(partial, format!("write: {e}"));
    let file = File::create(partial).map_err(|e| fault(partial, format!("create: {e}")))?;
    let mut out =
        HashWriter { inner: BufWriter::with_capacity(IO_BUFFER_BYTES, file), hash: Fnv64::default(), bytes: 0 };
    let dim = start.obs_dim as usize;
    let mut header = Vec::with_capacity(HEADER_BYTES as usize);
    header.extend_from_slice(&MAGIC);
    push_u32(&mut header, FORMAT_VERSION);
    push_u32(&mut header, LAYOUT_VERSION);
    push_u32(&mut header, start.obs_dim);
    push_u32(&mut header, if start.prioritized { FLAG_PRIORITIES } else { 0 });
    push_u64(&mut header, start.capacity as u64);
    push_u64(&mut header, start.len as u64);
    out.put(&header).map_err(io)?;

    // Bounds: one chunk of rows and its encoding; the leaves of every copied slot (8 bytes per
    // slot, written after the rows).
    let mut rows = Vec::with_capacity(CHUNK_SLOTS);
    let mut chunk_leaves = Vec::with_capacity(if start.prioritized { CHUNK_SLOTS } else { 0 });
    let mut leaves: Vec<f64> = Vec::with_capacity(if start.prioritized { start.len } else { 0 });
    let mut encoded = Vec::with_capacity(CHUNK_SLOTS * row_bytes(start.obs_dim));
    for first in (0..start.len).step_by(CHUNK_SLOTS) {
        if cancel() {
            return Ok(None);
        }
        let end = (first + CHUNK_SLOTS).min(start.len);
        store.snapshot_chunk(first, end, &mut rows, &mut chunk_leaves);
        encoded.clear();
        for r in &rows {
            encode_row(&mut encoded, r, dim);
        }
        out.put(&encoded).map_err(io)?;
        leaves.extend_from_slice(&chunk_leaves);
    }
    let mut counters = store.snapshot_counters();
    if start.len < start.capacity {
        // Not full at the start: the ring as it stood then (later rows left out).
        counters.next = start.len as u64;
        counters.inserts_total = start.len as u64;
    }
    for chunk in leaves.chunks(CHUNK_SLOTS) {
        encoded.clear();
        for v in chunk {
            encoded.extend_from_slice(&v.to_le_bytes());
        }
        out.put(&encoded).map_err(io)?;
    }
    let mut trailer = Vec::with_capacity(TRAILER_BYTES as usize);
    for v in
        [counters.next, counters.inserts_total, counters.samples_total, counters.batches_total, counters.episodes_total]
    {
        push_u64(&mut trailer, v);
    }
    trailer.extend_from_slice(&counters.max_leaf.to_le_bytes());
    out.put(&trailer).map_err(io)?;
    let checksum = out.hash.finish();
    out.inner.write_all(&checksum.to_le_bytes()).map_err(io)?;
    let file = out.inner.into_inner().map_err(|e| fault(partial, format!("write: {}", e.error())))?;
    file.sync_all().map_err(|e| fault(partial, format!("fsync: {e}")))?;
    Ok(Some(counters))
}

/// The header's fields.
#[derive(Debug, Clone, Copy)]
struct Header {
    obs_dim: u32,
    prioritized: bool,
    capacity: u64,
    len: u64,
}

fn read_header(
    path: &Path,
    bytes: &[u8; HEADER_BYTES as usize],
    expected_obs_dim: u32,
) -> Result<Header, SnapshotError> {
    let mut f = Fields { bytes };
    let magic: [u8; 8] = f.take();
    if magic != MAGIC {
        return Err(fault(
            path,
            format!("not a replay snapshot: magic {magic:02x?}, expected {MAGIC:02x?} (\"REPLSNP\\0\")"),
        ));
    }
    let format = f.u32();
    if format != FORMAT_VERSION {
        return Err(fault(path, format!("format version {format}, this replay reads version {FORMAT_VERSION}")));
    }
    let layout = f.u32();
    if layout != LAYOUT_VERSION {
        return Err(fault(path, format!("record layout version {layout}, this replay's is {LAYOUT_VERSION}")));
    }
    let obs_dim = f.u32();
    if obs_dim != expected_obs_dim {
        return Err(fault(
            path,
            format!(
                "obs_dim {obs_dim}, but the run's observation size is {expected_obs_dim} ([laser] and [observation] \
                 of the run file): the snapshot is of another configuration"
            ),
        ));
    }
    if obs_dim == 0 || obs_dim as usize > OBS_CAPACITY {
        return Err(fault(path, format!("obs_dim {obs_dim} outside 1..={OBS_CAPACITY}")));
    }
    let flags = f.u32();
    if flags & !FLAG_PRIORITIES != 0 {
        return Err(fault(path, format!("unknown header flags {flags:#x}")));
    }
    let capacity = f.u64();
    let len = f.u64();
    if capacity == 0 || capacity > CAPACITY_MAX || len > capacity {
        return Err(fault(
            path,
            format!("header capacity {capacity} and len {len}: need 0 < len <= capacity <= {CAPACITY_MAX}"),
        ));
    }
    Ok(Header { obs_dim, prioritized: flags & FLAG_PRIORITIES != 0, capacity, len })
}

fn read_trailer(bytes: &[u8; TRAILER_BYTES as usize]) -> SnapshotCounters {
    let mut f = Fields { bytes };
    SnapshotCounters {
        next: f.u64(),
        inserts_total: f.u64(),
        samples_total: f.u64(),
        batches_total: f.u64(),
        episodes_total: f.u64(),
        max_leaf: f.f64(),
    }
}

fn check_trailer(path: &Path, h: &Header, c: &SnapshotCounters) -> Result<(), SnapshotError> {
    let ring_ok = if h.len < h.capacity {
        c.next == h.len && c.inserts_total == h.len
    } else {
        c.inserts_total >= h.capacity && c.next == c.inserts_total % h.capacity
    };
    if !ring_ok {
        return Err(fault(
            path,
            format!(
                "inconsistent ring: len {} of capacity {}, next {}, inserts_total {}",
                h.len, h.capacity, c.next, c.inserts_total
            ),
        ));
    }
    if !(c.max_leaf.is_finite() && c.max_leaf > 0.0) {
        return Err(fault(path, format!("max_leaf {} is not a positive finite priority", c.max_leaf)));
    }
    Ok(())
}

/// Whether the checksum at the end of `path` matches the bytes before it (one pass).
fn checksum_matches(path: &Path) -> std::io::Result<bool> {
    let file = File::open(path)?;
    let size = file.metadata()?.len();
    if size < 8 {
        return Ok(false);
    }
    let mut input = BufReader::with_capacity(IO_BUFFER_BYTES, file);
    let mut hash = Fnv64::default();
    let mut buf = vec![0u8; IO_BUFFER_BYTES];
    let mut left = size - 8;
    while left > 0 {
        let n = left.min(buf.len() as u64) as usize;
        input.read_exact(&mut buf[..n])?;
        hash.update(&buf[..n]);
        left -= n as u64;
    }
    let mut stored = [0u8; 8];
    input.read_exact(&mut stored)?;
    Ok(u64::from_le_bytes(stored) == hash.finish())
}

/// `error`, or a checksum fault naming it when the file's checksum does not match either.
fn corrupt_or(path: &Path, error: SnapshotError) -> SnapshotError {
    match checksum_matches(path) {
        Ok(false) => fault(path, format!("checksum mismatch: the file is corrupt ({})", error.message)),
        _ => error,
    }
}

/// A reader that hashes every byte it hands out.
struct HashReader<R: Read> {
    inner: R,
    hash: Fnv64,
}

impl<R: Read> HashReader<R> {
    fn get(&mut self, out: &mut [u8]) -> std::io::Result<()> {
        self.inner.read_exact(out)?;
        self.hash.update(out);
        Ok(())
    }
}

/// Reads and checks the snapshot `path` for a store of `capacity` holding records of
/// `expected_obs_dim` (see the module doc for the rules); nothing is installed.
pub fn read(path: &Path, expected_obs_dim: u32, capacity: usize) -> Result<RestoredState, SnapshotError> {
    let io = |e: std::io::Error| fault(path, format!("read: {e}"));
    let mut file = File::open(path).map_err(|e| fault(path, format!("open: {e}")))?;
    let size = file.metadata().map_err(io)?.len();
    if size < HEADER_BYTES + TRAILER_BYTES + 8 {
        return Err(fault(path, format!("truncated: {size} bytes, shorter than an empty snapshot")));
    }
    let mut header_bytes = [0u8; HEADER_BYTES as usize];
    file.read_exact(&mut header_bytes).map_err(io)?;
    // A fault of the header or trailer is reported as corruption when the checksum fails too.
    let header = read_header(path, &header_bytes, expected_obs_dim).map_err(|e| corrupt_or(path, e))?;
    let expected = file_bytes(header.obs_dim, header.len, header.prioritized);
    if size < expected {
        return Err(fault(path, format!("truncated: {size} bytes, the header's {} rows need {expected}", header.len)));
    }
    if size > expected {
        let e = fault(path, format!("{size} bytes, more than the {expected} the header's {} rows need", header.len));
        return Err(corrupt_or(path, e));
    }
    // The trailer first (checked, and trusted only once the checksum over it matches below).
    let mut trailer_bytes = [0u8; TRAILER_BYTES as usize];
    file.seek(SeekFrom::Start(expected - 8 - TRAILER_BYTES)).map_err(io)?;
    file.read_exact(&mut trailer_bytes).map_err(io)?;
    let counters = read_trailer(&trailer_bytes);
    check_trailer(path, &header, &counters).map_err(|e| corrupt_or(path, e))?;
    file.seek(SeekFrom::Start(HEADER_BYTES)).map_err(io)?;

    let mut input = HashReader { inner: BufReader::with_capacity(IO_BUFFER_BYTES, file), hash: Fnv64::default() };
    input.hash.update(&header_bytes);
    let (old_capacity, len, inserts) = (header.capacity, header.len, counters.inserts_total);
    let kept = len.min(capacity as u64);
    if kept < capacity as u64 && inserts != kept {
        return Err(fault(
            path,
            format!(
                "holds a full ring of {old_capacity} rows ({inserts} inserted) but replay.capacity is {capacity}: a \
                 ring that is not full cannot keep these rows' insert keys; set replay.capacity to at most \
                 {old_capacity}"
            ),
        ));
    }
    let first_kept = inserts - kept;
    // The key of old slot s: itself while the old ring was not full, else the newest k with
    // k % old_capacity == s.
    let key_of = |s: u64| if len < old_capacity { s } else { s + (inserts - 1 - s) / old_capacity * old_capacity };
    let dim = header.obs_dim as usize;
    let row = row_bytes(header.obs_dim);
    let mut items: Vec<Transition> = Vec::with_capacity(capacity);
    items.resize(kept as usize, Transition::zeroed());
    let mut buf = vec![0u8; CHUNK_SLOTS * row];
    // A bad row or leaf is reported only once the checksum matched (a corrupt file says so).
    let mut first_bad: Option<String> = None;
    let mut slot = 0u64;
    while slot < len {
        let n = (len - slot).min(CHUNK_SLOTS as u64) as usize;
        input.get(&mut buf[..n * row]).map_err(io)?;
        for (i, bytes) in buf[..n * row].chunks_exact(row).enumerate() {
            let s = slot + i as u64;
            let key = key_of(s);
            if key < first_kept {
                continue;
            }
            let record = decode_row(bytes, dim);
            if first_bad.is_none() {
                if let Err(e) = record.validate() {
                    first_bad = Some(format!("row in slot {s}: {e}"));
                } else if record.obs_dim != header.obs_dim {
                    first_bad = Some(format!("row in slot {s}: obs_dim {}, the header's is {dim}", record.obs_dim));
                }
            }
            items[(key % capacity as u64) as usize] = record;
        }
        slot += n as u64;
    }
    let leaves = if header.prioritized {
        let mut leaves = vec![0.0f64; kept as usize];
        let mut slot = 0u64;
        while slot < len {
            let n = (len - slot).min(CHUNK_SLOTS as u64) as usize;
            input.get(&mut buf[..n * 8]).map_err(io)?;
            for (i, bytes) in buf[..n * 8].chunks_exact(8).enumerate() {
                let s = slot + i as u64;
                let value = Fields { bytes }.f64();
                let valid = value.is_finite() && value >= 0.0;
                if !valid && first_bad.is_none() {
                    first_bad = Some(format!("priority of slot {s} is {value}, not finite and >= 0"));
                }
                let key = key_of(s);
                if key >= first_kept && valid {
                    leaves[(key % capacity as u64) as usize] = value;
                }
            }
            slot += n as u64;
        }
        Some(leaves)
    } else {
        None
    };
    let mut trailer_again = [0u8; TRAILER_BYTES as usize];
    input.get(&mut trailer_again).map_err(io)?;
    let computed = input.hash.finish();
    let mut stored = [0u8; 8];
    input.inner.read_exact(&mut stored).map_err(io)?;
    let stored = u64::from_le_bytes(stored);
    if stored != computed || trailer_again != trailer_bytes {
        return Err(fault(
            path,
            format!("checksum mismatch (stored {stored:016x}, computed {computed:016x}): the file is corrupt"),
        ));
    }
    if let Some(message) = first_bad {
        return Err(fault(path, message));
    }
    let next = if kept == capacity as u64 { inserts % capacity as u64 } else { kept };
    let ring = Ring::from_parts(items, capacity, next as usize)
        .ok_or_else(|| fault(path, format!("rows {kept} and next {next} do not make a ring of {capacity}")))?;
    Ok(RestoredState { ring, leaves, counters: SnapshotCounters { next, ..counters } })
}

/// Restores the newest snapshot in `dir` into `store` (before serving). `Ok(None)`: there is
/// none (a fresh start). `.partial` files are removed first.
pub fn restore_newest(store: &ReplayStore, dir: &Path) -> Result<Option<Restored>, SnapshotError> {
    let started = Instant::now();
    for path in remove_partials(dir)? {
        tracing::warn!(path = %path.display(), "removed a partial replay snapshot (left by a crash mid-write)");
    }
    let Some(path) = list(dir)?.pop() else { return Ok(None) };
    let start = store.snapshot_start();
    let state = read(&path, start.obs_dim, start.capacity)?;
    let (rows, inserts_total) = (state.ring.len() as u64, state.counters.inserts_total);
    let snapshot_rows = {
        // Rows the file held: from its size (already checked against the header).
        let size = std::fs::metadata(&path).map_err(|e| fault(&path, format!("read: {e}")))?.len();
        let per_row = row_bytes(start.obs_dim) as u64 + if state.leaves.is_some() { 8 } else { 0 };
        (size - HEADER_BYTES - TRAILER_BYTES - 8) / per_row
    };
    store.install(state);
    Ok(Some(Restored { path, rows, snapshot_rows, inserts_total, seconds: started.elapsed().as_secs_f64() }))
}

/// One periodic or final write, logged and counted; a failure is a warning (retried at the next
/// interval), never fatal.
pub fn write_logged(store: &ReplayStore, dir: &Path, kept: usize, cancel: &dyn Fn() -> bool) {
    let stats = store.snapshot_stats();
    match write(store, dir, kept, cancel) {
        Ok(Some(w)) => {
            stats.snapshots_total.fetch_add(1, Ordering::Relaxed);
            stats.last_seconds_bits.store(w.seconds.to_bits(), Ordering::Relaxed);
            stats.last_bytes.store(w.bytes, Ordering::Relaxed);
            tracing::info!(
                path = %w.path.display(),
                rows = w.rows,
                bytes = w.bytes,
                inserts_total = w.inserts_total,
                seconds = format!("{:.3}", w.seconds),
                "replay snapshot written"
            );
        }
        Ok(None) => tracing::info!("replay snapshot cancelled by shutdown (the final one follows)"),
        Err(e) => {
            stats.failures_total.fetch_add(1, Ordering::Relaxed);
            tracing::warn!("{e}; retried at the next interval");
        }
    }
}

/// Starts the snapshot thread: a snapshot every `every`, sleeping in waits of at most 100 ms so
/// that it stops promptly once the store shuts down (a write in progress is cancelled between
/// chunks; `serve` writes the final one).
pub fn spawn(
    store: Arc<ReplayStore>,
    dir: PathBuf,
    every: Duration,
    kept: usize,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("replay-snapshot".into()).spawn(move || loop {
        let due = Instant::now() + every;
        loop {
            let now = Instant::now();
            if store.is_shutdown() || now >= due {
                break;
            }
            std::thread::sleep(WAIT_STEP.min(due - now));
        }
        if store.is_shutdown() {
            break;
        }
        write_logged(&store, &dir, kept, &|| store.is_shutdown());
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv_is_the_same_however_the_input_is_split() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 + 3) as u8).collect();
        let mut whole = Fnv64::default();
        whole.update(&data);
        for split in [1, 3, 7, 8, 9, 100, 999] {
            let mut parts = Fnv64::default();
            for chunk in data.chunks(split) {
                parts.update(chunk);
            }
            assert_eq!(parts.finish(), whole.finish(), "split {split}");
        }
        let mut flipped = data.clone();
        flipped[500] ^= 1;
        let mut other = Fnv64::default();
        other.update(&flipped);
        assert_ne!(other.finish(), whole.finish());
        assert_ne!(Fnv64::default().finish(), whole.finish());
    }

    #[test]
    fn rows_round_trip_through_their_encoding() {
        let mut r = Transition::zeroed();
        r.actor_id = 3;
        r.env_id = 2;
        r.step_index = 9;
        r.episode_id = u64::MAX - 1;
        r.sequence = 1 << 40;
        r.policy_version = 77;
        r.obs_dim = 5;
        r.flags = 2;
        r.reward = -1.5;
        r.action = [0.25, -0.75];
        for j in 0..5 {
            r.obs[j] = j as f32;
            r.next_obs[j] = -(j as f32);
        }
        let mut out = Vec::new();
        encode_row(&mut out, &r, 5);
        assert_eq!(out.len(), row_bytes(5));
        assert_eq!(decode_row(&out, 5), r);
        assert_eq!(parse_name(&file_name(123)), Some(123));
        assert_eq!(parse_name("snapshot-12.bin"), None);
        assert_eq!(parse_name("snapshot-0000000000000123.bin.partial"), None);
    }
}
