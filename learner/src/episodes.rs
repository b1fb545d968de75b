//! Episode summaries as the learner counts them: the CSV log of every episode and the stop
//! rule's moving window.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use proto::v1::EpisodeSummary;

/// The CSV header of `episodes.csv`.
pub const CSV_HEADER: &str = "actor_id,env_id,episode_id,return,coverage,steps,end_reason,policy_version,distance_m";

/// Appends episode summaries to `<run-dir>/episodes.csv` (header written once, when the file is
/// new or empty; a resumed run appends).
#[derive(Debug)]
pub struct EpisodeLog {
    path: PathBuf,
    writer: BufWriter<File>,
}

impl EpisodeLog {
    /// Opens (or creates) the log for appending.
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        let empty = file.metadata()?.len() == 0;
        let mut writer = BufWriter::new(file);
        if empty {
            writeln!(writer, "{CSV_HEADER}")?;
            writer.flush()?;
        }
        Ok(Self { path: path.to_path_buf(), writer })
    }

    /// Opens the log of a resumed run for appending, keeping the header and the first `rows`
    /// episode rows (those the resumed counters count): later rows, and a last line cut by a
    /// crash, are dropped (rewritten atomically), so the file stays one row per counted
    /// episode. A log with fewer rows is kept as it is (a warning).
    pub fn open_at(path: &Path, rows: u64) -> std::io::Result<Self> {
        let text = match std::fs::read_to_string(path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(e),
        };
        let mut keep = 0usize; // bytes kept: the header and `rows` whole lines
        let mut kept_rows = 0u64;
        let mut lines = text.split_inclusive('\n');
        match lines.next() {
            Some(header) if header.ends_with('\n') => keep = header.len(),
            _ => {}
        }
        if keep > 0 {
            for line in lines {
                if kept_rows == rows || !line.ends_with('\n') {
                    break;
                }
                keep += line.len();
                kept_rows += 1;
            }
        }
        if keep < text.len() {
            let dropped = text[keep..].lines().count();
            let tmp = path.with_extension("csv.tmp");
            std::fs::write(&tmp, &text.as_bytes()[..keep])?;
            std::fs::rename(&tmp, path)?;
            tracing::info!(path = %path.display(), rows = kept_rows, dropped, "episodes.csv cut back to the checkpoint's episodes");
        }
        if kept_rows < rows {
            tracing::warn!(path = %path.display(), rows = kept_rows, counted = rows, "episodes.csv has fewer rows than the checkpoint counts");
        }
        Self::open(path)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one row (buffered: call [`EpisodeLog::flush`] after a batch).
    pub fn append(&mut self, episode: &EpisodeSummary) -> std::io::Result<()> {
        // end_reason comes from another process: keep the CSV well-formed whatever it holds.
        let end_reason: String = episode
            .end_reason
            .chars()
            .take(32)
            .map(|c| if c.is_ascii_alphanumeric() || c == '_' || c == '-' { c } else { '_' })
            .collect();
        writeln!(
            self.writer,
            "{},{},{},{},{},{},{},{},{}",
            episode.actor_id,
            episode.env_id,
            episode.episode_id,
            episode.episode_return,
            episode.coverage,
            episode.steps,
            end_reason,
            episode.policy_version,
            episode.distance_m
        )
    }

    /// Writes the buffered rows to the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.writer.flush()
    }
}

/// The last `capacity` episodes' (return, coverage), oldest first: the paper's stop rule reads
/// the mean return of a full window.
#[derive(Debug, Clone, PartialEq)]
pub struct StopWindow {
    capacity: usize,
    entries: VecDeque<(f64, f64)>,
}

impl StopWindow {
    /// An empty window of `capacity` episodes (at least 1).
    pub fn new(capacity: usize) -> Self {
        assert!(capacity >= 1, "the stop window holds at least one episode");
        Self { capacity, entries: VecDeque::with_capacity(capacity) }
    }

    /// A window restored from a checkpoint: the newest `capacity` of `entries` (oldest first).
    pub fn restored(capacity: usize, entries: &[(f64, f64)]) -> Self {
        let mut window = Self::new(capacity);
        for &(episode_return, coverage) in entries {
            window.push(episode_return, coverage);
        }
        window
    }

    /// Adds an episode, dropping the oldest once full.
    pub fn push(&mut self, episode_return: f64, coverage: f64) {
        if self.entries.len() == self.capacity {
            self.entries.pop_front();
        }
        self.entries.push_back((episode_return, coverage));
    }

    /// Episodes held.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no episode is held.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Whether the window holds `capacity` episodes.
    pub fn is_full(&self) -> bool {
        self.entries.len() == self.capacity
    }

    /// Mean return of the episodes held (`None` when empty).
    pub fn mean_return(&self) -> Option<f64> {
        self.mean(|(episode_return, _)| episode_return)
    }

    /// Mean coverage of the episodes held (`None` when empty).
    pub fn mean_coverage(&self) -> Option<f64> {
        self.mean(|(_, coverage)| coverage)
    }

    fn mean(&self, field: impl Fn((f64, f64)) -> f64) -> Option<f64> {
        if self.entries.is_empty() {
            return None;
        }
        Some(self.entries.iter().copied().map(field).sum::<f64>() / self.entries.len() as f64)
    }

    /// The entries, oldest first (for checkpoints).
    pub fn entries(&self) -> Vec<(f64, f64)> {
        self.entries.iter().copied().collect()
    }
}
