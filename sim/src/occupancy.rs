//! The occupancy map the robot builds: log-odds cells updated as MATLAB's `insertRay`, quantised
//! to 16-bit integers as MATLAB's `occupancyMap` stores them, with probabilities read from a
//! table (no `exp` per cell).
//!
//! One scan is one update: every cell a beam passed is a "miss", the end cell of a beam that hit
//! is a "hit" (a hit wins over a miss within the same scan), and each cell is updated at most once
//! per scan. The explored segment E = M_{t-1} - M_t is summed over exactly the cells the scan
//! changed, never over the whole map.
//!
//! For speed each cell is one 32-bit word, so the beam loop and the update each touch one array:
//! bits 16..32 hold the quantised log-odds (i16), bits 4..16 the tag of the last scan that touched
//! the cell, and bits 0..4 flags: the ground truth's occupancy (where beams stop, copied from the
//! [`GroundTruth`] at reset), whether the pending scan hit the cell, whether it was ever
//! observed, and whether it counts for coverage (free and reachable from the start).

use crate::config::OccupancyConfig;
use crate::grid::GroundTruth;
use crate::laser::{traverse, BeamReading, RayEnd};
use nalgebra::Point2;

/// Quantisation steps given to the larger of |logit(p_min)| and |logit(p_max)|.
const LEVELS: f64 = 30_000.0;

/// Cell word layout.
const TRUTH_OCCUPIED: u32 = 1;
const PENDING_HIT: u32 = 2;
const OBSERVED: u32 = 4;
const COUNTS_FOR_COVERAGE: u32 = 8;
const FLAGS: u32 = 0xF;
const TAG_SHIFT: u32 = 4;
const TAG_MASK: u32 = 0xFFF << TAG_SHIFT;
/// Scan tags wrap after this many scans (then every tag is cleared).
const TAG_MAX: u32 = 0xFFF;
const LEVEL_SHIFT: u32 = 16;

#[inline(always)]
fn level_of(word: u32) -> i16 {
    (word >> LEVEL_SHIFT) as u16 as i16
}

fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

/// What the robot's map says about one map cell ([`OccupancyMap::class`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellClass {
    /// Never observed.
    Unknown,
    /// Observed, p <= 0.5.
    Free,
    /// Observed, p > 0.5.
    Occupied,
}

/// What one scan did to the map.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScanUpdate {
    /// E_t: the fall of the map's total probability mass, in cells (paper Eq. 8, as Algorithm 1).
    pub explored: f64,
    /// Cells updated.
    pub cells_updated: u32,
    /// Cells observed for the first time.
    pub cells_first_seen: u32,
}

/// A probabilistic occupancy grid with one pending scan.
#[derive(Debug, Clone)]
pub struct OccupancyMap {
    width: usize,
    height: usize,
    /// Packed per-cell state (log-odds, scan tag, flags), see the module docs.
    word: Vec<u32>,
    /// Cells touched by the pending scan, each once (`touched_len` of them).
    touched: Vec<u32>,
    touched_len: usize,
    /// Cells the last applied scan updated: `touched[..last_scan_len]`.
    last_scan_len: usize,
    /// Those of them whose [`CellClass`] it changed: `changed[..last_scan_changed]` (one spare
    /// slot: the loop writes an index before deciding to keep it).
    changed: Vec<u32>,
    last_scan_changed: usize,
    /// Whether the last scan was applied by [`OccupancyMap::apply_scan_tracking_changes`].
    changes_tracked: bool,
    tag: u32,
    miss: i16,
    hit: i16,
    low: i16,
    high: i16,
    /// Probability of each quantised level, indexed by `level - low`.
    probability: Vec<f64>,
    /// Fall of a cell's probability when a miss (index 0) or a hit (index 1) is applied at each
    /// level: one lookup per updated cell gives its share of E.
    /// `fall[level - low]` for a miss, `fall[levels + level - low]` for a hit.
    fall: Vec<f64>,
    levels: usize,
    /// The words of an all-unknown map, built for `base_component` (reset is one copy).
    base_words: Vec<u32>,
    base_component: u32,
    observed_cells: usize,
    covered_cells: usize,
    mass: f64,
}

impl OccupancyMap {
    /// An all-unknown (p = 0.5) map over `truth`'s grid, no cell counting for coverage until
    /// [`OccupancyMap::reset`] names the start's component.
    pub fn new(truth: &GroundTruth, config: &OccupancyConfig) -> Self {
        let scale = logit(config.p_min).abs().max(logit(config.p_max).abs()) / LEVELS;
        let q = |p: f64| (logit(p) / scale).round() as i16;
        let (low, high) = (q(config.p_min), q(config.p_max));
        let probability: Vec<f64> =
            (low as i32..=high as i32).map(|level| 1.0 / (1.0 + (-(level as f64) * scale).exp())).collect();
        let fall_for = |delta: i16| -> Vec<f64> {
            (low as i32..=high as i32)
                .map(|level| {
                    let after = (level + delta as i32).clamp(low as i32, high as i32);
                    probability[(level - low as i32) as usize] - probability[(after - low as i32) as usize]
                })
                .collect()
        };
        let levels = probability.len();
        let fall = [fall_for(q(config.p_miss)), fall_for(q(config.p_hit))].concat();
        let cells = truth.cell_count();
        let mut map = Self {
            width: truth.width(),
            height: truth.height(),
            word: vec![0; cells],
            // One spare slot: the beam loop writes an index before deciding to keep it.
            touched: vec![0; cells + 1],
            touched_len: 0,
            last_scan_len: 0,
            changed: vec![0; cells + 1],
            last_scan_changed: 0,
            changes_tracked: false,
            tag: 1,
            miss: q(config.p_miss),
            hit: q(config.p_hit),
            low,
            high,
            probability,
            fall,
            levels,
            base_words: Vec::new(),
            base_component: crate::grid::OCCUPIED_COMPONENT,
            observed_cells: 0,
            covered_cells: 0,
            mass: 0.0,
        };
        map.rebuild_base(truth, crate::grid::OCCUPIED_COMPONENT);
        map.reset(truth, crate::grid::OCCUPIED_COMPONENT);
        map
    }

    fn rebuild_base(&mut self, truth: &GroundTruth, coverage_component: u32) {
        self.base_words = (0..truth.cell_count())
            .map(|index| {
                let occupied = truth.is_occupied(index);
                let counts = !occupied && truth.component(index) == coverage_component;
                (occupied as u32 * TRUTH_OCCUPIED) | (counts as u32 * COUNTS_FOR_COVERAGE)
            })
            .collect();
        self.base_component = coverage_component;
    }

    /// Sets every cell back to unknown; the free cells of `truth`'s component
    /// `coverage_component` are the ones coverage counts. `truth` must be the grid this map was
    /// built or last reset for, or one of the same size (then `truth_changed` must be set).
    pub fn reset(&mut self, truth: &GroundTruth, coverage_component: u32) {
        self.reset_for(truth, coverage_component, false)
    }

    /// [`OccupancyMap::reset`] for a ground truth that differs from the last one.
    pub fn reset_for(&mut self, truth: &GroundTruth, coverage_component: u32, truth_changed: bool) {
        assert_eq!((truth.width(), truth.height()), (self.width, self.height), "map size");
        if truth_changed || coverage_component != self.base_component {
            self.rebuild_base(truth, coverage_component);
        }
        self.word.copy_from_slice(&self.base_words);
        self.touched_len = 0;
        self.last_scan_len = 0;
        self.last_scan_changed = 0;
        self.tag = 1;
        self.observed_cells = 0;
        self.covered_cells = 0;
        self.mass = 0.5 * self.word.len() as f64;
    }

    /// Width in cells.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in cells.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Probability that cell `index` is occupied.
    #[inline]
    pub fn probability(&self, index: usize) -> f64 {
        self.level_probability(level_of(self.word[index]))
    }

    #[inline]
    fn level_probability(&self, level: i16) -> f64 {
        self.probability[(level as i32 - self.low as i32) as usize]
    }

    /// Whether cell `index` has been updated at least once.
    #[inline]
    pub fn is_observed(&self, index: usize) -> bool {
        self.word[index] & OBSERVED != 0
    }

    /// Unknown (never observed), free (p <= 0.5) or occupied (p > 0.5).
    #[inline]
    pub fn class(&self, index: usize) -> CellClass {
        let word = self.word[index];
        if word & OBSERVED == 0 {
            CellClass::Unknown
        } else if level_of(word) > 0 {
            CellClass::Occupied
        } else {
            CellClass::Free
        }
    }

    /// The cells the last applied scan updated (each once; empty after a reset): every cell
    /// whose state changed since the scan before it is among them
    /// ([`crate::plan::Planner::update_cells`]). Valid until the next scan marks a cell.
    pub fn last_scan_cells(&self) -> &[u32] {
        &self.touched[..self.last_scan_len]
    }

    /// Those of [`OccupancyMap::last_scan_cells`] whose [`CellClass`] the last applied scan
    /// changed, each once, in the same order: every cell whose class changed since the scan
    /// before it. After [`OccupancyMap::apply_scan`] (which does not sort them out) all of
    /// `last_scan_cells`. Valid until the next scan is applied.
    pub fn last_scan_changed(&self) -> &[u32] {
        if self.changes_tracked {
            &self.changed[..self.last_scan_changed]
        } else {
            self.last_scan_cells()
        }
    }

    /// Number of cells updated at least once.
    pub fn observed_cells(&self) -> usize {
        self.observed_cells
    }

    /// Number of cells that count for coverage and have been observed.
    pub fn covered_cells(&self) -> usize {
        self.covered_cells
    }

    /// M_t: the sum of all cell probabilities, kept up to date from the changed cells.
    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// M_t summed over every cell (for tests; the step never calls it).
    pub fn mass_brute_force(&self) -> f64 {
        (0..self.word.len()).map(|i| self.probability(i)).sum()
    }

    /// Casts one beam against the ground truth and marks it in the pending scan: the free cells
    /// it passes are misses, the occupied cell it stops at is a hit. A beam that leaves the grid
    /// returns the distance to the edge and marks no hit; one that reaches `max_range_m` is a
    /// "no return".
    #[inline]
    pub fn insert_beam(
        &mut self,
        truth: &GroundTruth,
        origin: &Point2<f64>,
        direction: [f64; 2],
        max_range_m: f64,
    ) -> BeamReading {
        debug_assert_eq!(truth.cell_count(), self.word.len());
        let tag = self.tag << TAG_SHIFT;
        let word = &mut self.word[..];
        let touched = &mut self.touched[..];
        let mut touched_len = self.touched_len;
        let mut hit_cell = None;
        let end = traverse(truth, origin, direction, max_range_m, |cell| {
            let w = word[cell];
            if w & TRUTH_OCCUPIED != 0 {
                hit_cell = Some(cell);
                return true;
            }
            // Branch-free: whether a beam already passed this cell in this scan is unpredictable
            // near the robot. Always tag it and write its index; keep the index only if new.
            let is_new = (w & TAG_MASK != tag) as usize;
            word[cell] = (w & !TAG_MASK) | tag;
            touched[touched_len] = cell as u32;
            touched_len += is_new;
            false
        });
        self.touched_len = touched_len;
        if let Some(cell) = hit_cell {
            self.mark_hit(cell);
        }
        match end {
            RayEnd::Stopped(t) => BeamReading { range_m: Some(t), hit_cell },
            RayEnd::LeftGrid(t) => BeamReading { range_m: Some(t), hit_cell: None },
            RayEnd::Reached => BeamReading { range_m: None, hit_cell: None },
        }
    }

    /// Marks a ray of `range_m` in the pending scan without consulting the ground truth (the
    /// `insertRay` of a measured, e.g. noisy, range): cells before the end point are misses, the
    /// cell holding the end point is a hit when `hit` is set.
    pub fn insert_ray(
        &mut self,
        truth: &GroundTruth,
        origin: &Point2<f64>,
        direction: [f64; 2],
        range_m: f64,
        hit: bool,
    ) {
        let mut last = None;
        let end = traverse(truth, origin, direction, range_m, |cell| {
            if let Some(previous) = last.replace(cell) {
                self.mark_miss(previous);
            }
            false
        });
        if let Some(cell) = last {
            if hit && end == RayEnd::Reached {
                self.mark_hit(cell);
            } else {
                self.mark_miss(cell);
            }
        }
    }

    /// Marks cell `index` as passed by a beam of the pending scan.
    #[inline]
    pub fn mark_miss(&mut self, index: usize) {
        let tag = self.tag << TAG_SHIFT;
        let w = self.word[index];
        if w & TAG_MASK != tag {
            self.word[index] = (w & !TAG_MASK) | tag;
            self.touched[self.touched_len] = index as u32;
            self.touched_len += 1;
        }
    }

    /// Marks cell `index` as the end cell of a beam that hit, in the pending scan.
    #[inline]
    pub fn mark_hit(&mut self, index: usize) {
        let tag = self.tag << TAG_SHIFT;
        let w = self.word[index];
        if w & TAG_MASK != tag {
            self.touched[self.touched_len] = index as u32;
            self.touched_len += 1;
        }
        self.word[index] = (w & !TAG_MASK) | tag | PENDING_HIT;
    }

    /// Applies the pending scan and returns what it did.
    #[inline]
    pub fn apply_scan(&mut self) -> ScanUpdate {
        self.apply::<false>()
    }

    /// [`OccupancyMap::apply_scan`], also listing the cells whose class the scan changed
    /// ([`OccupancyMap::last_scan_changed`]; a little more work per cell).
    #[inline]
    pub fn apply_scan_tracking_changes(&mut self) -> ScanUpdate {
        self.apply::<true>()
    }

    #[inline(always)]
    fn apply<const CHANGES: bool>(&mut self) -> ScanUpdate {
        let mut update = ScanUpdate { cells_updated: self.touched_len as u32, ..ScanUpdate::default() };
        let mut explored = 0.0;
        let mut covered = 0u32;
        let (low, high) = (self.low as i32, self.high as i32);
        let (miss, hit) = (self.miss as i32, self.hit as i32);
        let (fall, levels) = (&self.fall[..], self.levels);
        let word = &mut self.word[..];
        let touched = &self.touched[..self.touched_len];
        let changed_cells = &mut self.changed[..];
        let mut changed = 0;
        for &cell in touched {
            let cell = cell as usize;
            let w = word[cell];
            let before = level_of(w) as i32;
            let is_hit = (w & PENDING_HIT != 0) as usize;
            let after = (before + if is_hit == 1 { hit } else { miss }).clamp(low, high);
            explored += fall[is_hit * levels + (before - low) as usize];
            let first_seen = w & OBSERVED == 0;
            update.cells_first_seen += first_seen as u32;
            covered += (first_seen && w & COUNTS_FOR_COVERAGE != 0) as u32;
            word[cell] =
                ((after as i16 as u16 as u32) << LEVEL_SHIFT) | (w & (FLAGS | TAG_MASK) & !PENDING_HIT) | OBSERVED;
            if CHANGES {
                // Branch-free, as the beam loop: write the index, keep it if the class changed.
                changed_cells[changed] = cell as u32;
                changed += (first_seen || (before > 0) != (after > 0)) as usize;
            }
        }
        self.changes_tracked = CHANGES;
        self.last_scan_changed = changed;
        update.explored = explored;
        self.mass -= update.explored;
        self.observed_cells += update.cells_first_seen as usize;
        self.covered_cells += covered as usize;
        self.last_scan_len = self.touched_len;
        self.touched_len = 0;
        self.tag += 1;
        if self.tag == TAG_MAX {
            for w in &mut self.word {
                *w &= !TAG_MASK;
            }
            self.tag = 1;
        }
        update
    }
}
