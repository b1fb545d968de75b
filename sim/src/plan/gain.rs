//! The gain choice without a full search ([`Planner::gain_choice`]): the frontier clusters a
//! full search would reach are found first from the runs of passable cells (no distances
//! needed: a search reaches exactly the 4-connected passable cells around its start), then
//! Dial's search runs only until every one of them has its goal. The result is
//! [`Planner::search`] then [`Planner::gain_frontier`]'s, bit for bit; the search is left open
//! and goes on where a later read needs more ([`Planner::settle`]).

use super::{Planner, DIAGONAL, ORTHOGONAL, UNREACHED};
use nalgebra::Point2;

/// No cluster (a cell's label) / no cell yet (a cluster's goal).
const NONE: u32 = u32::MAX;

/// Cells `[x0, x1)` of row `y`.
#[derive(Debug, Clone, Copy)]
struct Run {
    y: u32,
    x0: u32,
    x1: u32,
}

/// Reused buffers of [`Planner::gain_choice`]: no heap allocation once they have grown.
#[derive(Debug, Clone, Default)]
pub(super) struct GainScratch {
    /// Runs of passable cells, row-major; row y's are `row_first[y]..row_first[y + 1]`.
    runs: Vec<Run>,
    row_first: Vec<u32>,
    /// Per run: whether the search from the start reaches it.
    reached: Vec<bool>,
    queue: Vec<u32>,
    /// Runs of reached frontier cells, row-major, with the same row index.
    fruns: Vec<Run>,
    frow_first: Vec<u32>,
    /// One row's frontier cells.
    frontier: Vec<bool>,
    /// Union-find over `fruns` (8-connected runs are one cluster), and each root's cluster.
    union: Vec<u32>,
    cluster_of_root: Vec<u32>,
    /// Per cluster, in the order of its lowest cell: (distance, cell) of its goal so far, the
    /// free-space chamfer distance from the start to its nearest cell (no path is shorter),
    /// and its value once its goal is final.
    pub(super) goals: Vec<(u32, u32)>,
    apart: Vec<u32>,
    values: Vec<f64>,
    /// The clusters first reached in the level being worked off.
    new: Vec<u32>,
    /// Per cell: the cluster of a reached frontier cell, else `NONE` (all `NONE` between calls).
    label: Vec<u32>,
}

impl GainScratch {
    /// Room for the most runs and clusters a `width x height` grid can have (a row holds at
    /// most half its cells' runs, rounded up), so a warm step allocates nothing.
    fn reserve(&mut self, width: usize, height: usize) {
        let runs = width.div_ceil(2) * height;
        *self = Self { label: vec![NONE; width * height], ..Self::default() };
        self.runs.reserve(runs);
        self.row_first.reserve(height + 1);
        self.reached.reserve(runs);
        self.queue.reserve(runs);
        self.fruns.reserve(runs);
        self.frow_first.reserve(height + 1);
        self.union.reserve(runs);
        self.cluster_of_root.reserve(runs);
        self.goals.reserve(runs);
        self.apart.reserve(runs);
        self.values.reserve(runs);
        self.new.reserve(runs);
    }

    fn find(&mut self, mut i: u32) -> u32 {
        // Path halving; every link points to a lower index, so bounded by the run count.
        while self.union[i as usize] != i {
            let next = self.union[self.union[i as usize] as usize];
            self.union[i as usize] = next;
            i = next;
        }
        i
    }

    fn join(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        let (low, high) = (a.min(b), a.max(b));
        self.union[high as usize] = low;
    }
}

/// The first index at or after `from` where `row` holds `value` (`row.len()` if none), eight
/// cells a step.
fn find(row: &[bool], from: usize, value: bool) -> usize {
    let flip = if value { 0 } else { 0x0101_0101_0101_0101u64 };
    let mut x = from;
    while x + 8 <= row.len() {
        let chunk: [bool; 8] = row[x..x + 8].try_into().expect("8 cells");
        let bytes = u64::from_le_bytes(chunk.map(u8::from)) ^ flip;
        if bytes != 0 {
            return x + (bytes.trailing_zeros() / 8) as usize;
        }
        x += 8;
    }
    while x < row.len() && row[x] != value {
        x += 1;
    }
    x
}

/// Appends the runs of set cells of `row` (its first cell is column `x0` of row `y`).
fn push_runs(row: &[bool], x0: usize, y: usize, out: &mut Vec<Run>) {
    let mut x = find(row, 0, true);
    // Each round moves x past one run: bounded by the row's length.
    while x < row.len() {
        let end = find(row, x, false);
        out.push(Run { y: y as u32, x0: (x0 + x) as u32, x1: (x0 + end) as u32 });
        x = find(row, end, true);
    }
}

impl Planner {
    /// [`Planner::is_frontier`] of the inner cells `x0..x1` of inner row `y`, into `out`
    /// (branch-free on bytes, so it vectorises: each count is capped at the threshold, which
    /// keeps the sum in a byte and its test the same).
    fn frontier_row(&self, y: usize, x0: usize, x1: usize, out: &mut [bool]) {
        const { assert!(5 * super::FRONTIER_MIN_UNKNOWN <= u8::MAX as u32, "five capped counts fit a byte") };
        const MIN: u8 = super::FRONTIER_MIN_UNKNOWN as u8;
        let (w, n) = (self.width, x1 - x0);
        let a = y * w + x0;
        // Equal-length windows of the row and of its left, right, upper and lower neighbours.
        let open = |at: usize| (&self.unknown[at..at + n], &self.occupied[at..at + n]);
        let unknown = &self.unknown[a..a + n];
        let (l, r, up, down) = (open(a - 1), open(a + 1), open(a - w), open(a + w));
        let (traversable, blacklisted, out) = (&self.traversable[a..a + n], &self.blacklisted[a..a + n], &mut out[..n]);
        for i in 0..n {
            let side = |(u, o): (&[u8], &[bool])| u[i].min(MIN) * !o[i] as u8;
            let sum = unknown[i].min(MIN) + side(l) + side(r) + side(up) + side(down);
            out[i] = traversable[i] & !blacklisted[i] & (sum >= MIN);
        }
    }

    /// [`Planner::search`]`(from, false)` then [`Planner::gain_frontier`]`(range_m, rays,
    /// offset_m)`, the same choice, without searching the whole room: the search stops once
    /// every frontier cluster it would reach has its goal (its nearest cell) or cannot win,
    /// and `also`, when given, has its final distance. Afterwards [`Planner::distance_m`] and
    /// the path of the choice and of `also` read as after the full search; anything farther
    /// needs [`Planner::settle`] first (as [`Planner::close_path_ahead`] does). As
    /// [`Planner::search_to`], it goes on from the last search where that can.
    pub fn gain_choice(
        &mut self,
        from: &Point2<f64>,
        also: Option<usize>,
        range_m: f64,
        rays: usize,
        offset_m: f64,
    ) -> Option<usize> {
        self.prepare_rays(range_m, rays);
        let start = self.resume_or_begin(from)?;
        let mut g = std::mem::take(&mut self.gain);
        if g.label.len() != self.len() {
            g.reserve(self.width, self.height);
        }
        let clusters = self.reached_clusters(start, self.reach_known, &mut g);
        self.gain = g;
        self.reach_known = true;
        // A cell out of the search's reach keeps no distance: nothing to wait for.
        let also = also.filter(|&k| self.gain_reaches(k));
        let mut g = std::mem::take(&mut self.gain);
        let mut touched = 0;
        g.new.clear();
        // Going on with the last search: the cells it finished give their clusters' goals.
        if self.level > 0 {
            for i in 0..g.fruns.len() {
                let r = g.fruns[i];
                let row = r.y as usize * self.width;
                for c in row + r.x0 as usize..row + r.x1 as usize {
                    let d = self.dist[c];
                    if d < self.level {
                        let k = g.label[c];
                        let goal = &mut g.goals[k as usize];
                        if goal.0 == UNREACHED {
                            touched += 1;
                            g.new.push(k);
                        }
                        *goal = (*goal).min((d, c as u32));
                    }
                }
            }
        }
        // A cluster not reached yet has its goal at the next level or farther, and at least its
        // free-space distance away: below the best value so far by the value's own (monotone)
        // float formula with the largest scan there can be, it cannot win or tie, and the
        // search need not reach it. `bound` is the nearest distance at which none can; `near`
        // counts the clusters not reached that are nearer than that in free space.
        let most = self.scratch.ray_cells.len() as f64 * (self.factor * self.factor) as f64 + 1.0;
        let cell_m = self.cell_m;
        let value_at = |d: u32| most / (d as f64 / ORTHOGONAL as f64 * cell_m + offset_m);
        let (mut best, mut bound, mut near) = (f64::NEG_INFINITY, u32::MAX, clusters);
        g.values.clear();
        g.values.resize(clusters, f64::NEG_INFINITY);
        // Bounded: every level pops something or ends with the search.
        loop {
            // The clusters first reached in the last level have their goals: their values.
            let mut raised = false;
            for i in 0..g.new.len() {
                let k = g.new[i] as usize;
                let goal = g.goals[k].1 as usize;
                let gain = self.scan_unknown(goal, &self.scratch) as f64 + 1.0;
                let value = gain / (self.distance_m(goal).unwrap_or(f64::INFINITY) + offset_m);
                g.values[k] = value;
                if value > best {
                    (best, raised) = (value, true);
                }
                near -= (g.apart[k] < bound) as usize;
            }
            g.new.clear();
            if raised && offset_m > 0.0 && offset_m.is_finite() {
                // The least distance whose bound is below the best (value_at does not rise),
                // a few steps from the formula's inverse; a larger one where those do not
                // reach it (still a bound), none where no distance was found.
                let guess = ((most / best - offset_m) / cell_m * ORTHOGONAL as f64).clamp(0.0, (u32::MAX / 2) as f64);
                let mut d = guess as u32;
                let found = (0..64).any(|_| {
                    let below = value_at(d) < best;
                    d += !below as u32;
                    below
                });
                for _ in 0..64 {
                    if d == 0 || value_at(d - 1) >= best {
                        break;
                    }
                    d -= 1;
                }
                bound = if found { d } else { u32::MAX };
                near = (0..clusters).filter(|&k| g.goals[k].0 == UNREACHED && g.apart[k] < bound).count();
            }
            let out_of_play = touched == clusters || self.level >= bound || near == 0;
            if self.pending == 0 || (out_of_play && also.is_none_or(|k| self.dist[k] <= self.level)) {
                break;
            }
            let level = self.level;
            self.expand_level::<false>(|_, c| {
                let k = g.label[c];
                if k != NONE {
                    // Cells pop by distance (this level's): a cluster's first is its nearest,
                    // and among equals the lowest index is its goal, as the full walk picks.
                    let (d, goal) = &mut g.goals[k as usize];
                    if *d == UNREACHED {
                        (*d, *goal) = (level, c as u32);
                        touched += 1;
                        g.new.push(k);
                    } else if *d == level && (c as u32) < *goal {
                        *goal = c as u32;
                    }
                }
                false
            });
        }
        self.open = self.pending > 0;
        for i in 0..g.fruns.len() {
            let r = g.fruns[i];
            let row = r.y as usize * self.width;
            g.label[row + r.x0 as usize..row + r.x1 as usize].fill(NONE);
        }
        // As gain_frontier: the clusters in the order of their lowest cell, the first of equals
        // (those never reached are below the best).
        let mut choice: Option<(f64, usize)> = None;
        for (k, &(_, goal)) in g.goals.iter().enumerate() {
            if goal != NONE && choice.is_none_or(|(b, _)| g.values[k] > b) {
                choice = Some((g.values[k], goal as usize));
            }
        }
        self.gain = g;
        choice.map(|(_, goal)| goal)
    }

    /// Whether the last gain choice's search can reach `cell` (its start, or a cell of a
    /// reached run).
    pub(super) fn gain_reaches(&self, cell: usize) -> bool {
        let g = &self.gain;
        let (x, y) = ((cell % self.width) as u32, cell / self.width);
        if cell == self.start {
            return true;
        }
        let rows = g.row_first[y] as usize..g.row_first[y + 1] as usize;
        let r = rows.start + g.runs[rows.clone()].partition_point(|r| r.x1 <= x);
        r < rows.end && g.runs[r].x0 <= x && g.reached[r]
    }

    /// The frontier clusters a full search from `start` reaches (8-connected reached frontier
    /// cells), from the passable runs (and which of them the search reaches, unless
    /// `reach_known`: kept from a gain choice of the same search): labels their cells in
    /// `g.label` and returns how many.
    fn reached_clusters(&self, start: usize, reach_known: bool, g: &mut GainScratch) -> usize {
        let (w, h) = (self.width, self.height);
        if !reach_known {
            self.reached_runs(start, g);
        }
        // Frontier cells are traversable, so passable: all reached ones lie in reached runs.
        // Traversable cells are never on the grid's edge: only inner rows and columns count.
        g.fruns.clear();
        g.frow_first.clear();
        g.frontier.clear();
        g.frontier.resize(w, false);
        for y in 0..h {
            g.frow_first.push(g.fruns.len() as u32);
            let runs = g.row_first[y] as usize..g.row_first[y + 1] as usize;
            if y == 0 || y + 1 == h || w < 3 || !g.reached[runs.clone()].contains(&true) {
                continue;
            }
            // The row's frontier cells in one pass, then its runs of them that lie in reached
            // passable runs (each lies in one: frontier cells are passable).
            self.frontier_row(y, 1, w - 1, &mut g.frontier[1..w - 1]);
            let first = g.fruns.len();
            push_runs(&g.frontier[1..w - 1], 1, y, &mut g.fruns);
            let (mut kept, mut r) = (first, runs.start);
            for i in first..g.fruns.len() {
                let f = g.fruns[i];
                while g.runs[r].x1 <= f.x0 {
                    r += 1;
                }
                debug_assert!(r < runs.end && g.runs[r].x0 <= f.x0 && f.x1 <= g.runs[r].x1);
                if g.reached[r] {
                    g.fruns[kept] = f;
                    kept += 1;
                }
            }
            g.fruns.truncate(kept);
        }
        g.frow_first.push(g.fruns.len() as u32);
        // 8-connected runs of neighbouring rows are one cluster: [a0, a1) and [b0, b1) touch
        // when a0 <= b1 and b0 <= a1. Both rows' runs are sorted and apart, so one pass each.
        g.union.clear();
        g.union.extend(0..g.fruns.len() as u32);
        for y in 1..h {
            let (mut i, end_i) = (g.frow_first[y], g.frow_first[y + 1]);
            let (mut j, end_j) = (g.frow_first[y - 1], g.frow_first[y]);
            while i < end_i && j < end_j {
                let (a, b) = (g.fruns[i as usize], g.fruns[j as usize]);
                if a.x0 <= b.x1 && b.x0 <= a.x1 {
                    g.join(i, j);
                }
                // The run that ends first (b reaching one cell further) touches nothing later.
                if a.x1 <= b.x1 {
                    i += 1;
                } else {
                    j += 1;
                }
            }
        }
        g.cluster_of_root.clear();
        g.cluster_of_root.resize(g.fruns.len(), NONE);
        g.goals.clear();
        g.apart.clear();
        let (sx, sy) = ((start % w) as u32, (start / w) as u32);
        for i in 0..g.fruns.len() {
            let root = g.find(i as u32) as usize;
            let r = g.fruns[i];
            if g.cluster_of_root[root] == NONE {
                g.cluster_of_root[root] = g.goals.len() as u32;
                g.goals.push((UNREACHED, NONE));
                g.apart.push(UNREACHED);
            }
            let k = g.cluster_of_root[root];
            // The run's nearest cell in free space (5-7 chamfer moves: 5 per step along the
            // longer axis, 2 more per diagonal one).
            let (dx, dy) = (r.x0.saturating_sub(sx).max(sx.saturating_sub(r.x1 - 1)), r.y.abs_diff(sy));
            let apart = ORTHOGONAL * dx.max(dy) + (DIAGONAL - ORTHOGONAL) * dx.min(dy);
            g.apart[k as usize] = g.apart[k as usize].min(apart);
            let row = r.y as usize * w;
            g.label[row + r.x0 as usize..row + r.x1 as usize].fill(k);
        }
        g.goals.len()
    }

    /// Cuts the passable cells into runs and marks those a search from `start` reaches.
    fn reached_runs(&self, start: usize, g: &mut GainScratch) {
        let (w, h) = (self.width, self.height);
        g.runs.clear();
        g.row_first.clear();
        for y in 0..h {
            g.row_first.push(g.runs.len() as u32);
            push_runs(&self.passable[y * w..(y + 1) * w], 0, y, &mut g.runs);
        }
        g.row_first.push(g.runs.len() as u32);
        // The search reaches the start and the 4-connected passable cells around its passable
        // 4-neighbours (a diagonal move needs both cells beside it passable: no other way on).
        g.reached.clear();
        g.reached.resize(g.runs.len(), false);
        g.queue.clear();
        let (sx, sy) = (start % w, start / w);
        for (x, y) in [(sx, sy), (sx.wrapping_sub(1), sy), (sx + 1, sy), (sx, sy.wrapping_sub(1)), (sx, sy + 1)] {
            if x < w && y < h && self.passable[y * w + x] {
                let rows = g.row_first[y] as usize..g.row_first[y + 1] as usize;
                let r = rows.start + g.runs[rows].partition_point(|r| r.x1 as usize <= x);
                if !g.reached[r] {
                    g.reached[r] = true;
                    g.queue.push(r as u32);
                }
            }
        }
        // Each run is queued once.
        while let Some(r) = g.queue.pop() {
            let run = g.runs[r as usize];
            for ny in [run.y.wrapping_sub(1), run.y + 1] {
                if ny as usize >= h {
                    continue;
                }
                let rows = g.row_first[ny as usize] as usize..g.row_first[ny as usize + 1] as usize;
                let mut q = rows.start + g.runs[rows.clone()].partition_point(|o| o.x1 <= run.x0);
                while q < rows.end && g.runs[q].x0 < run.x1 {
                    if !g.reached[q] {
                        g.reached[q] = true;
                        g.queue.push(q as u32);
                    }
                    q += 1;
                }
            }
        }
    }
}
