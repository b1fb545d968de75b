//! Geodesic search over the coarse grid (Dial's bucket queue on 5-7 chamfer costs, one distance
//! at a time, so a search that stopped can go on), path lengths, paths and the lookahead point
//! along them.

use super::{Planner, BUCKETS, DIAGONAL, ESCAPE_RADIUS, ORTHOGONAL, UNREACHED};
use nalgebra::Point2;

/// Where a search stops.
#[derive(Debug, Clone, Copy)]
enum Until {
    /// Every reachable cell.
    All,
    /// The first frontier popped.
    FirstFrontier,
    /// Every cell up to the first frontier's distance plus `margin` (chamfer units), and `keep`.
    NearFrontier { keep: Option<usize>, margin: u32 },
}

/// The 8 moves as (dx, dy), in the order every search tries them (which decides the parent
/// among equally short ones).
const MOVES: [(i64, i64); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

impl Planner {
    /// Geodesic search from `from` over passable cells. With `nearest_frontier`, stops at the
    /// first frontier reached and returns it; otherwise searches everything and returns `None`.
    /// Afterwards [`Planner::distance_m`] and [`Planner::path_to`] describe the searched region.
    pub fn search(&mut self, from: &Point2<f64>, nearest_frontier: bool) -> Option<usize> {
        self.dial(from, if nearest_frontier { Until::FirstFrontier } else { Until::All })
    }

    /// The part of a full [`Planner::search`] that [`Planner::nearest_frontier_sticky`]`(keep,
    /// margin_m)` and `distance_m(keep)` read, so both give what they give after a full search:
    /// it stops once every cell up to the nearest frontier's distance plus `margin_m` (and
    /// `keep`, when reachable) has its final distance. Cells beyond have none or one that may
    /// be too long. Most steps need a small part of the room.
    pub fn search_near(&mut self, from: &Point2<f64>, keep: Option<usize>, margin_m: f64) {
        // One chamfer unit more than the margin, so the float comparison's rounding cannot
        // reach a cell left unfinished.
        let margin = (margin_m / self.cell_m * ORTHOGONAL as f64).ceil().max(0.0) as u32 + 1;
        self.dial(from, Until::NearFrontier { keep, margin });
    }

    /// The first part of a full [`Planner::search`]: it stops once `cell` has its final
    /// distance (searching everything when `cell` is unreachable), and goes on where a later
    /// read needs more ([`Planner::settle`]): every distance, parent and path read afterwards
    /// is the full search's. The gain choice's kept goal needs no more. From the last search's
    /// cell over a grid whose passable cells did not change, it goes on from that search.
    pub fn search_to(&mut self, from: &Point2<f64>, cell: usize) {
        if self.resume_or_begin(from).is_none() {
            return;
        }
        while self.pending > 0 && self.dist[cell] > self.level {
            self.expand_level::<false>(|_, _| false);
        }
        self.open = self.pending > 0;
    }

    /// [`Planner::begin`], unless the last search can go on as this one: it started in
    /// `from`'s cell, stopped at the end of a distance, and the grid has not changed its
    /// passable cells (traversable ones, and occupied or closed ones in the escape area), so
    /// its distances, parents and buckets are the first part of the same full search. Then
    /// nothing is searched again.
    pub(super) fn resume_or_begin(&mut self, from: &Point2<f64>) -> Option<usize> {
        if self.prefix && !self.grid_changed && self.cell_of(from) == Some(self.start) {
            self.visited_all = false;
            return Some(self.start);
        }
        self.begin(from)
    }

    /// Resets the search state and seeds it at `from`'s cell (`None` outside the grid, with
    /// nothing reached).
    pub(super) fn begin(&mut self, from: &Point2<f64>) -> Option<usize> {
        self.prefix = false;
        self.grid_changed = false;
        self.open = false;
        self.reach_known = false;
        self.visited_all = false;
        self.level = 0;
        self.pending = 0;
        self.dist.fill(UNREACHED);
        self.visited.clear();
        for b in &mut self.buckets {
            b.clear();
        }
        let start = self.cell_of(from)?;
        self.start = start;
        // `passable` once per cell: traversable, or not occupied nor closed near the start.
        self.passable.copy_from_slice(&self.traversable);
        let (w, h) = (self.width as i64, self.height as i64);
        let (sx, sy) = ((start % self.width) as i64, (start / self.width) as i64);
        for y in (sy - ESCAPE_RADIUS).max(0)..=(sy + ESCAPE_RADIUS).min(h - 1) {
            for x in (sx - ESCAPE_RADIUS).max(0)..=(sx + ESCAPE_RADIUS).min(w - 1) {
                let c = (y * w + x) as usize;
                self.passable[c] = self.traversable[c] || !(self.occupied[c] || self.closed[c]);
            }
        }
        self.dist[start] = 0;
        self.parent[start] = start as u32;
        self.buckets[0].push(start as u32);
        self.pending = 1;
        self.prefix = true;
        Some(start)
    }

    /// Dial's algorithm from `from` until `until`.
    fn dial(&mut self, from: &Point2<f64>, until: Until) -> Option<usize> {
        self.begin(from)?;
        self.visited_all = true;
        // The distance of the first frontier reached (Until::NearFrontier).
        let mut frontier_d: Option<u32> = None;
        // Every cell enters a bucket at most 8 times (once per neighbour): bounded.
        while self.pending > 0 {
            let d = self.level;
            let found = self.expand_level::<true>(|p, c| match until {
                Until::All => false,
                Until::FirstFrontier => p.is_frontier(c),
                Until::NearFrontier { .. } => {
                    if frontier_d.is_none() && p.is_frontier(c) {
                        frontier_d = Some(d);
                    }
                    false
                }
            });
            if found.is_some() {
                // Stopped inside a distance, before relaxing the cell found.
                self.prefix = false;
                return found;
            }
            // Every cell at distance d or less now has its final distance (pushes during level
            // d are at d + 5 or more), and no other cell has one that low.
            if let (Until::NearFrontier { keep, margin }, Some(frontier_d)) = (until, frontier_d) {
                if d >= frontier_d + margin && keep.is_none_or(|k| self.dist[k] <= d) {
                    break;
                }
            }
        }
        None
    }

    /// Pops every cell of distance `self.level` (those with a shorter one since are stale),
    /// records it in `visited` (with `RECORD`), calls `on_pop(self, cell)` (which cannot change
    /// the planner, so the loop keeps its arrays at hand) and relaxes its
    /// moves; then moves on to the next level. Returns the cell at which `on_pop` said stop
    /// (the level left unfinished), else `None`.
    #[inline(always)]
    pub(super) fn expand_level<const RECORD: bool>(
        &mut self,
        mut on_pop: impl FnMut(&Self, usize) -> bool,
    ) -> Option<usize> {
        let d = self.level;
        let slot = d as usize % BUCKETS;
        // Pushes go to other slots (every move costs 1 to BUCKETS - 1), so the bucket can be
        // taken out while it is worked off.
        let mut bucket = std::mem::take(&mut self.buckets[slot]);
        while let Some(c) = bucket.pop() {
            self.pending -= 1;
            let c = c as usize;
            if self.dist[c] != d {
                continue;
            }
            if RECORD {
                self.visited.push(c as u32);
            }
            if on_pop(&*self, c) {
                self.buckets[slot] = bucket;
                return Some(c);
            }
            self.relax(c, d);
        }
        self.buckets[slot] = bucket;
        self.level += 1;
        None
    }

    /// Offers `c`'s 8 moves from distance `d`, in [`MOVES`] order: a move needs a passable
    /// target, a diagonal one both cells beside it passable too.
    #[inline(always)]
    fn relax(&mut self, c: usize, d: u32) {
        let w = self.width;
        if self.inner[c] {
            // The 3 x 3 block around c as one window of each array (index w + 1 is c), so
            // the moves need no bounds test of their own.
            let lo = c - w - 1;
            let span = 2 * w + 3;
            let p = &self.passable[lo..lo + span];
            let (east, west, south, north) = (p[w + 2], p[w], p[2 * w + 1], p[1]);
            let ne = east && south && p[2 * w + 2];
            let se = east && north && p[2];
            let nw = west && south && p[2 * w];
            let sw = west && north && p[0];
            let (o, g) = (d + ORTHOGONAL, d + DIAGONAL);
            let dist = &mut self.dist[lo..lo + span];
            // The moves that shorten a neighbour's distance, found first (the 8 cells differ, so
            // no write below changes another's test), then applied in MOVES order.
            let window = [w + 2, w, 2 * w + 1, 1, 2 * w + 2, 2, 2 * w, 0];
            let allowed = [east, west, south, north, ne, se, nw, sw];
            let mut better = 0u32;
            for i in 0..8 {
                let nd = if i < 4 { o } else { g };
                better |= ((allowed[i] & (nd < dist[window[i]])) as u32) << i;
            }
            let parent = &mut self.parent[lo..lo + span];
            let mut pushed = 0;
            // One round per set bit.
            while better != 0 {
                let i = better.trailing_zeros() as usize;
                better &= better - 1;
                let (k, nd) = (window[i], if i < 4 { o } else { g });
                dist[k] = nd;
                parent[k] = c as u32;
                self.buckets[nd as usize % BUCKETS].push((lo + k) as u32);
                pushed += 1;
            }
            self.pending += pushed;
            return;
        }
        // On the grid's edge (only the start's escape area can be): with bounds checks.
        let (w, h) = (self.width as i64, self.height as i64);
        let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
        for (dx, dy) in MOVES {
            let (nx, ny) = (x + dx, y + dy);
            if nx < 0 || ny < 0 || nx >= w || ny >= h {
                continue;
            }
            let n = (ny * w + nx) as usize;
            let diagonal = dx != 0 && dy != 0;
            if !self.passable[n]
                || (diagonal && !(self.passable[(y * w + nx) as usize] && self.passable[(ny * w + x) as usize]))
            {
                continue;
            }
            self.offer(c, n, d + if diagonal { DIAGONAL } else { ORTHOGONAL });
        }
    }

    /// Lowers `n`'s distance to `nd` through `c` if that is shorter.
    #[inline(always)]
    fn offer(&mut self, c: usize, n: usize, nd: u32) {
        if nd < self.dist[n] {
            self.dist[n] = nd;
            self.parent[n] = c as u32;
            self.buckets[nd as usize % BUCKETS].push(n as u32);
            self.pending += 1;
        }
    }

    /// Whether `cell`'s distance (or its being unreached) is the full search's: always, unless
    /// the last search stopped early and can go on ([`Planner::search_to`], the gain choice),
    /// and then for the cells at its next distance or nearer and those the gain choice found
    /// out of reach.
    pub fn is_settled(&self, cell: usize) -> bool {
        !self.open || self.dist[cell] <= self.level || (self.reach_known && !self.gain_reaches(cell))
    }

    /// Goes on with a search that stopped early until `cell`'s distance is the full search's
    /// (bounded: each round finishes one more distance; the search ends when nothing is left).
    pub fn settle(&mut self, cell: usize) {
        while !self.is_settled(cell) {
            self.expand_level::<false>(|_, _| false);
            self.open = self.pending > 0;
        }
    }

    /// Finishes a search that stopped early: afterwards everything reads as after a full one.
    pub fn finish_search(&mut self) {
        while self.open {
            self.expand_level::<false>(|_, _| false);
            self.open = self.pending > 0;
        }
    }

    /// Path length from the last search's start to `cell`, metres (`None` if unreached).
    pub fn distance_m(&self, cell: usize) -> Option<f64> {
        debug_assert!(self.is_settled(cell), "distance of cell {cell} read before the search settled it");
        let d = self.dist[cell];
        (d != UNREACHED).then(|| d as f64 / ORTHOGONAL as f64 * self.cell_m)
    }

    /// Cells from the last search's start to `goal` (start first), empty if unreached.
    pub fn path_to(&self, goal: usize, out: &mut Vec<usize>) {
        out.clear();
        debug_assert!(self.is_settled(goal), "path to cell {goal} read before the search settled it");
        if self.dist[goal] == UNREACHED {
            return;
        }
        let mut c = goal;
        // A parent chain strictly decreases the distance: at most `len` links.
        for _ in 0..self.len() {
            out.push(c);
            if c == self.start {
                break;
            }
            c = self.parent[c] as usize;
        }
        out.reverse();
    }

    /// The farthest point of the path to `goal`, at most `lookahead_m` along it, that the robot
    /// sees along a straight line of traversable (or path) cells, so steering at it never cuts a
    /// corner; at least the path's next cell. World metres.
    pub fn lookahead(&self, goal: usize, lookahead_m: f64, path: &mut Vec<usize>) -> Option<Point2<f64>> {
        self.path_to(goal, path);
        let from = self.center(*path.first()?);
        let mut best = path[1.min(path.len() - 1)];
        for (i, &c) in path.iter().enumerate().skip(2) {
            // Only the path up to `c` may excuse a non-traversable cell on the line (and keeps
            // the check proportional to the lookahead, not to the whole path).
            if self.dist[c] as f64 / ORTHOGONAL as f64 * self.cell_m > lookahead_m
                || !self.line_clear(&from, &self.center(c), &path[..=i])
            {
                break;
            }
            best = c;
        }
        Some(self.center(best))
    }

    /// Whether the segment between two points crosses only traversable cells or cells of `path`
    /// (sampled every quarter cell).
    pub fn line_clear(&self, a: &Point2<f64>, b: &Point2<f64>, path: &[usize]) -> bool {
        let n = ((b - a).norm() / (0.25 * self.cell_m)).ceil() as usize;
        (0..=n).all(|k| {
            let p = a + (b - a) * (k as f64 / n.max(1) as f64);
            self.cell_of(&p).is_some_and(|c| self.traversable[c] || path.contains(&c))
        })
    }
}
