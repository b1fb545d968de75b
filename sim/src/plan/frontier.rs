//! Frontiers on the coarse grid: which cells are frontiers, their 8-connected clusters, and the
//! choices among them (the nearest, sticky; the most unobserved cells in view per metre).

use super::{Planner, UNREACHED};
use nalgebra::{Point2, Vector2};

/// Unobserved map cells a frontier's neighbourhood must hold.
pub const FRONTIER_MIN_UNKNOWN: u32 = 2;

/// A frontier goal is kept until another is this much nearer, metres.
pub const STICKY_MARGIN_M: f64 = 1.0;

/// The gain choice's path-length offset, metres ([`Planner::gain_frontier`]; the `frontier-gain` explorer).
pub const GAIN_OFFSET_M: f64 = 1.0;

/// Rays of the gain choice's visibility scan from each frontier goal.
pub const GAIN_RAYS: usize = 32;

/// In the frontier features, a gain choice within this many planning cells (Chebyshev) of the
/// last goal is the same goal for the stall and arrival rules.
pub const GAIN_SAME_GOAL_CELLS: usize = 2;

/// A frontier cluster: 8-connected frontier cells.
#[derive(Debug, Clone, PartialEq)]
pub struct Frontier {
    /// Its reachable cell closest to the robot (the goal).
    pub goal: usize,
    /// Path length from the robot to `goal`, metres.
    pub distance_m: f64,
    /// Frontier cells in the cluster.
    pub size: u32,
}

/// Reused buffers of [`Planner::for_each_cluster`] (cluster marks: a cell is marked when it
/// holds the current epoch; the flood's stack) and of [`Planner::gain_frontier`] (the visibility
/// scan's rays as coarse-cell offsets).
#[derive(Debug, Clone, Default)]
pub(super) struct ClusterScratch {
    mark: Vec<u32>,
    epoch: u32,
    stack: Vec<u32>,
    /// For `(range_m bits, rays)`: every ray's cells as offsets from the scanning cell, the
    /// rays one after another, `ray_ends[k]` past ray k's last.
    key: Option<(u64, usize)>,
    pub(super) ray_cells: Vec<(i32, i32)>,
    ray_ends: Vec<usize>,
}

impl Planner {
    /// Whether `cell` is a (non-blacklisted) frontier.
    pub fn is_frontier(&self, cell: usize) -> bool {
        if !self.traversable[cell] || self.blacklisted[cell] {
            return false;
        }
        let (x, y) = (cell % self.width, cell / self.width);
        let mut unknown = self.unknown[cell] as u32;
        // Traversable cells are never on the grid's border (the border has outside neighbours).
        for n in [cell - 1, cell + 1, cell - self.width, cell + self.width] {
            if !self.occupied[n] {
                unknown += self.unknown[n] as u32;
            }
        }
        debug_assert!(x > 0 && y > 0 && x + 1 < self.width && y + 1 < self.height);
        unknown >= FRONTIER_MIN_UNKNOWN
    }

    /// After a full [`Planner::search`] (or [`Planner::search_near`]): the nearest frontier, except that `current` is kept while
    /// it is still a reachable frontier less than `margin_m` farther than the nearest (so two
    /// frontiers at similar distances do not make the robot turn back and forth).
    pub fn nearest_frontier_sticky(&self, current: Option<usize>, margin_m: f64) -> Option<usize> {
        // The frontier with the least distance, the lowest index among equals; only finished
        // cells can be it (a cell a search stopped short of is farther than the margin).
        debug_assert!(self.visited_all, "the sticky choice reads a search_near or search");
        let mut nearest: Option<usize> = None;
        for &c in &self.visited {
            let c = c as usize;
            if nearest.is_none_or(|n| (self.dist[c], c) < (self.dist[n], n)) && self.is_frontier(c) {
                nearest = Some(c);
            }
        }
        self.keep_or_nearest(current, nearest?, margin_m)
    }

    /// `current` while it is a reachable frontier at most `margin_m` farther than `nearest`,
    /// else `nearest`.
    pub(super) fn keep_or_nearest(&self, current: Option<usize>, nearest: usize, margin_m: f64) -> Option<usize> {
        match current {
            Some(c) if self.dist[c] != UNREACHED && self.is_frontier(c) => {
                let (dc, dn) = (self.distance_m(c)?, self.distance_m(nearest)?);
                Some(if dc <= dn + margin_m { c } else { nearest })
            }
            _ => Some(nearest),
        }
    }

    /// Frontier clusters of the region the last full search reached (8-connected frontier
    /// cells), each with its goal (see [`Planner::for_each_cluster`]).
    pub fn frontiers(&mut self) -> Vec<Frontier> {
        let mut out = Vec::new();
        self.for_each_cluster(|p, _, goal, size| {
            out.push(Frontier { goal, distance_m: p.distance_m(goal).unwrap_or(f64::INFINITY), size })
        });
        out
    }

    /// Walks the frontier clusters the last search reached (8-connected reached frontier
    /// cells), each once, in the order of their lowest cell, and calls
    /// `visit(planner, scratch, goal, size)` with the cluster's goal (its cell nearest the
    /// start, the lowest index of equals) and its cell count. Bounded: every reached frontier
    /// cell is marked once. No heap allocation once the scratch has grown.
    fn for_each_cluster(&mut self, mut visit: impl FnMut(&Self, &ClusterScratch, usize, u32)) {
        self.finish_search();
        let mut g = std::mem::take(&mut self.scratch);
        if g.mark.len() != self.len() {
            g.mark = vec![0; self.len()];
            g.epoch = 0;
        }
        g.epoch = g.epoch.wrapping_add(1);
        if g.epoch == 0 {
            g.mark.fill(0);
            g.epoch = 1;
        }
        let (w, h) = (self.width as i64, self.height as i64);
        for seed in 0..self.len() {
            if g.mark[seed] == g.epoch || self.dist[seed] == UNREACHED || !self.is_frontier(seed) {
                continue;
            }
            g.mark[seed] = g.epoch;
            g.stack.clear();
            g.stack.push(seed as u32);
            let (mut goal, mut size) = (seed, 0u32);
            while let Some(c) = g.stack.pop() {
                let c = c as usize;
                size += 1;
                if (self.dist[c], c) < (self.dist[goal], goal) {
                    goal = c;
                }
                let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= w || ny >= h {
                            continue;
                        }
                        let m = (ny * w + nx) as usize;
                        if g.mark[m] != g.epoch && self.dist[m] != UNREACHED && self.is_frontier(m) {
                            g.mark[m] = g.epoch;
                            g.stack.push(m as u32);
                        }
                    }
                }
            }
            visit(self, &g, goal, size);
        }
        self.scratch = g;
    }

    /// After a full [`Planner::search`]: the frontier cluster with the most unobserved cells
    /// in view of its goal per metre of path (Gonzalez-Banos and Latombe 2002's cost-utility
    /// choice): the goal ([`Planner::for_each_cluster`]) of the cluster maximising (`gain` + 1)
    /// / (path length + `offset_m`), the first walked of equals; `None` with no reached
    /// frontier. `gain` counts the unobserved map cells a 360-degree scan of `rays` rays from
    /// the goal cell's centre reaches within `range_m` (as [`Planner::visible_unknown`] from
    /// that point, the rays' cells taken as offsets from the cell). The offset keeps a frontier
    /// next to the robot from winning on its distance alone. One scan per cluster; no heap
    /// allocation once the buffers have grown.
    pub fn gain_frontier(&mut self, range_m: f64, rays: usize, offset_m: f64) -> Option<usize> {
        self.prepare_rays(range_m, rays);
        let mut best: Option<(f64, usize)> = None;
        self.for_each_cluster(|p, g, goal, _| {
            let gain = p.scan_unknown(goal, g) as f64 + 1.0;
            let value = gain / (p.distance_m(goal).unwrap_or(f64::INFINITY) + offset_m);
            if best.is_none_or(|(b, _)| value > b) {
                best = Some((value, goal));
            }
        });
        best.map(|(_, goal)| goal)
    }

    /// Builds the gain scan's ray offsets for `(range_m, rays)` unless they are built: the
    /// cells [`Planner::visible_unknown`]'s half-cell steps cross from a cell's centre.
    pub(super) fn prepare_rays(&mut self, range_m: f64, rays: usize) {
        let key = (range_m.to_bits(), rays);
        if self.scratch.key == Some(key) {
            return;
        }
        let g = &mut self.scratch;
        g.key = Some(key);
        g.ray_cells.clear();
        g.ray_ends.clear();
        let steps = (range_m / (0.5 * self.cell_m)).ceil() as usize;
        for k in 0..rays {
            let a = k as f64 * std::f64::consts::TAU / rays as f64;
            let d = Vector2::new(a.cos(), a.sin()) * 0.5;
            let mut last = (i32::MAX, i32::MAX);
            for s in 1..=steps {
                // In cell units from the centre of cell (0, 0).
                let p = Vector2::new(0.5, 0.5) + d * s as f64;
                let cell = (p.x.floor() as i32, p.y.floor() as i32);
                if cell != last {
                    g.ray_cells.push(cell);
                    last = cell;
                }
            }
            g.ray_ends.push(g.ray_cells.len());
        }
    }

    /// Unobserved map cells along the prepared rays from `cell` (a ray stops at an occupied
    /// cell or the grid's edge).
    pub(super) fn scan_unknown(&self, cell: usize, g: &ClusterScratch) -> u32 {
        let (x, y) = ((cell % self.width) as i32, (cell / self.width) as i32);
        let (w, h) = (self.width as i32, self.height as i32);
        let mut total = 0;
        let mut from = 0;
        for &end in &g.ray_ends {
            for &(dx, dy) in &g.ray_cells[from..end] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= w || ny >= h {
                    break;
                }
                let c = (ny * w + nx) as usize;
                if self.occupied[c] {
                    break;
                }
                total += self.unknown[c] as u32;
            }
            from = end;
        }
        total
    }

    /// Unobserved map cells a 360-degree scan of `rays` rays from `at` would reach within
    /// `range_m` on the coarse grid (rays stop at occupied cells). Each coarse cell counts once
    /// per ray.
    pub fn visible_unknown(&self, at: &Point2<f64>, range_m: f64, rays: usize) -> u32 {
        let steps = (range_m / (0.5 * self.cell_m)).ceil() as usize;
        let mut total = 0;
        for k in 0..rays {
            let a = k as f64 * std::f64::consts::TAU / rays as f64;
            let d = Vector2::new(a.cos(), a.sin()) * (0.5 * self.cell_m);
            let mut last = usize::MAX;
            for s in 1..=steps {
                let Some(c) = self.cell_of(&(at + d * s as f64)) else { break };
                if c == last {
                    continue;
                }
                last = c;
                if self.occupied[c] {
                    break;
                }
                total += self.unknown[c] as u32;
            }
        }
        total
    }
}
