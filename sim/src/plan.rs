//! Planning on the robot's own occupancy map (never the ground truth): a coarse traversability
//! grid, geodesic distances from the robot, frontiers between known-free and unknown space, and
//! paths to them. The frontier and GWO explorers ([`crate::explore`]) and the optional frontier
//! observation features ([`crate::config::ObservationConfig`]) share it.
//!
//! A coarse cell is `factor x factor` map cells. It is *occupied* if any of its map cells has
//! p > 0.5, *traversable* if neither it nor any of its 8 neighbours is occupied (with 0.2 m cells
//! the robot's centre then stays at least 0.3 m from any occupied map cell), and counts its map
//! cells never observed. A traversable cell is a *frontier* when it and its non-occupied
//! 4-neighbours hold at least [`FRONTIER_MIN_UNKNOWN`] unobserved map cells, so one-cell holes
//! between beams and the never-seen inside of walls do not make frontiers.
//!
//! Distances are 5-7 chamfer costs (orthogonal 5, diagonal 7: within 1 % of Euclidean along the
//! axes and diagonals) found by Dial's bucket queue: every search is O(cells), and stops at the
//! first frontier when only the nearest is wanted.

use crate::grid::GroundTruth;
use crate::occupancy::{CellClass, OccupancyMap};
use nalgebra::{Point2, Vector2};

/// Unobserved map cells a frontier's neighbourhood must hold.
pub const FRONTIER_MIN_UNKNOWN: u32 = 2;

/// Path-length decrease that counts as progress towards a goal ([`GoalProgress`]), metres.
pub const STALL_PROGRESS_M: f64 = 0.05;

/// "Is the robot still getting closer to its goal?": the shortest path length to the goal so
/// far and the periods since it last shrank by [`STALL_PROGRESS_M`]. The frontier and GWO
/// explorers drop a goal that stalls for too long, and so do the frontier observation features
/// (`observation.frontier_stall_steps`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalProgress {
    best_m: f64,
    stalled: u32,
}

impl Default for GoalProgress {
    fn default() -> Self {
        Self { best_m: f64::INFINITY, stalled: 0 }
    }
}

impl GoalProgress {
    /// Forgets the goal (a new one starts with no progress and no stall).
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Records this period's path length to the goal (infinite when unreachable); returns the
    /// periods since the last progress.
    pub fn observe(&mut self, distance_m: f64) -> u32 {
        if distance_m < self.best_m - STALL_PROGRESS_M {
            self.best_m = distance_m;
            self.stalled = 0;
        } else {
            self.stalled += 1;
        }
        self.stalled
    }
}

/// A frontier goal is kept until another is this much nearer, metres.
pub const STICKY_MARGIN_M: f64 = 1.0;

/// The gain choice's path-length offset, metres ([`Planner::gain_frontier`]; the `frontier-gain` explorer).
pub const GAIN_OFFSET_M: f64 = 1.0;

/// Rays of the gain choice's visibility scan from each frontier goal.
pub const GAIN_RAYS: usize = 32;

/// In the frontier features, a gain choice within this many planning cells (Chebyshev) of the
/// last goal is the same goal for the stall and arrival rules.
pub const GAIN_SAME_GOAL_CELLS: usize = 2;

/// Chamfer cost of an orthogonal move.
const ORTHOGONAL: u32 = 5;
/// Chamfer cost of a diagonal move.
const DIAGONAL: u32 = 7;
/// Bucket count of Dial's queue: more than the largest edge cost.
const BUCKETS: usize = 8;
/// Unreached.
pub const UNREACHED: u32 = u32::MAX;
/// Around the start, non-occupied cells are passable even when not traversable (Chebyshev
/// radius, coarse cells): the inflation is conservative, so the robot may stand inside it.
const ESCAPE_RADIUS: i64 = 2;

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

/// The coarse planning grid over one map, rebuilt from the occupancy map by [`Planner::update`].
#[derive(Debug, Clone)]
pub struct Planner {
    factor: usize,
    fine_width: usize,
    fine_height: usize,
    width: usize,
    height: usize,
    cell_m: f64,
    origin_m: Vector2<f64>,
    occupied: Vec<bool>,
    unknown: Vec<u8>,
    traversable: Vec<bool>,
    blacklisted: Vec<bool>,
    closed: Vec<bool>,
    /// Per search: `passable` of every cell (traversable, or the start's escape area).
    passable: Vec<bool>,
    /// Per update: whether a row-neighbour (or the cell) is occupied or off the grid.
    row_blocked: Vec<bool>,
    /// Coarse column of every fine column.
    coarse_column: Vec<u32>,
    /// Per incremental update: the coarse cells to rebuild, each once (then those whose
    /// `occupied` changed).
    dirty: Vec<bool>,
    dirty_cells: Vec<u32>,
    dist: Vec<u32>,
    parent: Vec<u32>,
    /// The cells the last search finished (popped with their final distance), in that order.
    visited: Vec<u32>,
    buckets: [Vec<u32>; BUCKETS],
    start: usize,
    /// Scratch of the cluster walk and the gain choice, kept so a warm step allocates nothing.
    scratch: ClusterScratch,
}

/// Reused buffers of [`Planner::for_each_cluster`] (cluster marks: a cell is marked when it
/// holds the current epoch; the flood's stack) and of [`Planner::gain_frontier`] (the visibility
/// scan's rays as coarse-cell offsets).
#[derive(Debug, Clone, Default)]
struct ClusterScratch {
    mark: Vec<u32>,
    epoch: u32,
    stack: Vec<u32>,
    /// For `(range_m bits, rays)`: every ray's cells as offsets from the scanning cell, the
    /// rays one after another, `ray_ends[k]` past ray k's last.
    key: Option<(u64, usize)>,
    ray_cells: Vec<(i32, i32)>,
    ray_ends: Vec<usize>,
}

impl Planner {
    /// A planner over `truth`'s grid (only its size, origin and resolution are used) with coarse
    /// cells of about `cell_m` (a whole number of map cells, at least one).
    pub fn new(truth: &GroundTruth, cell_m: f64) -> Self {
        let factor = ((cell_m / truth.resolution_m()).round() as usize).max(1);
        let width = truth.width().div_ceil(factor);
        let height = truth.height().div_ceil(factor);
        let n = width * height;
        Self {
            factor,
            fine_width: truth.width(),
            fine_height: truth.height(),
            width,
            height,
            cell_m: factor as f64 * truth.resolution_m(),
            origin_m: truth.origin_m(),
            occupied: vec![false; n],
            unknown: vec![0; n],
            traversable: vec![false; n],
            blacklisted: vec![false; n],
            closed: vec![false; n],
            passable: vec![false; n],
            row_blocked: vec![false; n],
            coarse_column: (0..truth.width()).map(|fx| (fx / factor) as u32).collect(),
            dirty: vec![false; n],
            dirty_cells: Vec::new(),
            dist: vec![UNREACHED; n],
            parent: vec![u32::MAX; n],
            visited: Vec::with_capacity(n),
            buckets: Default::default(),
            start: 0,
            scratch: ClusterScratch::default(),
        }
    }

    /// Whether this planner was built for `truth`'s grid.
    pub fn fits(&self, truth: &GroundTruth) -> bool {
        self.fine_width == truth.width() && self.fine_height == truth.height() && self.origin_m == truth.origin_m()
    }

    /// Coarse cell side, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }
    /// Coarse grid width, cells.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Coarse grid height, cells.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Coarse cell count.
    pub fn len(&self) -> usize {
        self.occupied.len()
    }
    /// Whether the grid has no cell.
    pub fn is_empty(&self) -> bool {
        self.occupied.is_empty()
    }

    /// Rebuilds the coarse grid from `map` (one pass over its cells). Keeps the blacklist.
    pub fn update(&mut self, map: &OccupancyMap) {
        debug_assert!(map.width() == self.fine_width && map.height() == self.fine_height);
        self.occupied.fill(false);
        self.unknown.fill(0);
        let f = self.factor;
        for fy in 0..self.fine_height {
            let row = (fy / f) * self.width;
            let base = fy * self.fine_width;
            for (fx, &column) in self.coarse_column.iter().enumerate() {
                let c = row + column as usize;
                match map.class(base + fx) {
                    CellClass::Unknown => self.unknown[c] += 1,
                    CellClass::Occupied => self.occupied[c] = true,
                    CellClass::Free => {}
                }
            }
        }
        // A cell is blocked when any cell of its 3 x 3 block is occupied or off the grid: the
        // rows' 1 x 3 blocks first, then three of them stacked.
        let (w, h) = (self.width, self.height);
        for y in 0..h {
            let r = y * w;
            for x in 0..w {
                self.row_blocked[r + x] = x == 0
                    || x + 1 == w
                    || self.occupied[r + x - 1]
                    || self.occupied[r + x]
                    || self.occupied[r + x + 1];
            }
        }
        for y in 0..h {
            let r = y * w;
            for x in 0..w {
                let c = r + x;
                let blocked =
                    y == 0 || y + 1 == h || self.row_blocked[c - w] || self.row_blocked[c] || self.row_blocked[c + w];
                self.traversable[c] = !blocked && !self.closed[c];
            }
        }
    }

    /// [`Planner::update`] for a map that changed only at the fine `cells` since the last update
    /// (full or incremental) of this planner: rebuilds their coarse cells and the
    /// traversability around them, O(cells) instead of O(map). The same grid as a full update.
    pub fn update_cells(&mut self, map: &OccupancyMap, cells: &[u32]) {
        debug_assert!(map.width() == self.fine_width && map.height() == self.fine_height);
        let f = self.factor;
        self.dirty_cells.clear();
        for &cell in cells {
            let (fx, fy) = (cell as usize % self.fine_width, cell as usize / self.fine_width);
            let c = (fy / f) * self.width + self.coarse_column[fx] as usize;
            if !self.dirty[c] {
                self.dirty[c] = true;
                self.dirty_cells.push(c as u32);
            }
        }
        // Only a change of `occupied` moves traversability: keep those cells in the list.
        let mut changed = 0;
        for i in 0..self.dirty_cells.len() {
            let c = self.dirty_cells[i] as usize;
            self.dirty[c] = false;
            let (cx, cy) = (c % self.width, c / self.width);
            let (mut occupied, mut unknown) = (false, 0u8);
            for fy in cy * f..((cy + 1) * f).min(self.fine_height) {
                let base = fy * self.fine_width;
                for fx in cx * f..((cx + 1) * f).min(self.fine_width) {
                    match map.class(base + fx) {
                        CellClass::Unknown => unknown += 1,
                        CellClass::Occupied => occupied = true,
                        CellClass::Free => {}
                    }
                }
            }
            if self.occupied[c] != occupied {
                self.occupied[c] = occupied;
                self.dirty_cells[changed] = c as u32;
                changed += 1;
            }
            self.unknown[c] = unknown;
        }
        self.dirty_cells.truncate(changed);
        let (w, h) = (self.width as i64, self.height as i64);
        for i in 0..self.dirty_cells.len() {
            let c = self.dirty_cells[i] as usize;
            let (cx, cy) = ((c % self.width) as i64, (c / self.width) as i64);
            for y in (cy - 1).max(0)..=(cy + 1).min(h - 1) {
                for x in (cx - 1).max(0)..=(cx + 1).min(w - 1) {
                    let blocked = x == 0
                        || y == 0
                        || x + 1 == w
                        || y + 1 == h
                        || (-1..=1).any(|dy| (-1..=1).any(|dx| self.occupied[((y + dy) * w + x + dx) as usize]));
                    let n = (y * w + x) as usize;
                    self.traversable[n] = !blocked && !self.closed[n];
                }
            }
        }
    }

    /// Forgets the blacklist and the closed cells (a new episode).
    pub fn clear_blacklist(&mut self) {
        self.blacklisted.fill(false);
        self.closed.fill(false);
    }

    /// Closes the first `metres` of `path` beyond its first cell (where the robot stands) for the
    /// rest of the episode: they stop being traversable at the next [`Planner::update`]. For a
    /// passage the robot turned out not to fit through.
    pub fn close_path_ahead(&mut self, path: &[usize], metres: f64) {
        let Some(&first) = path.first() else { return };
        let d0 = self.dist[first];
        for &c in path.iter().skip(1) {
            if (self.dist[c].saturating_sub(d0)) as f64 / ORTHOGONAL as f64 * self.cell_m > metres {
                break;
            }
            self.closed[c] = true;
            self.traversable[c] = false;
        }
    }

    /// Blacklists the cells within `radius` (Chebyshev, coarse cells) of `cell`: they are never
    /// frontiers again this episode.
    pub fn blacklist(&mut self, cell: usize, radius: usize) {
        let (cx, cy) = ((cell % self.width) as i64, (cell / self.width) as i64);
        let r = radius as i64;
        for y in (cy - r).max(0)..=(cy + r).min(self.height as i64 - 1) {
            for x in (cx - r).max(0)..=(cx + r).min(self.width as i64 - 1) {
                self.blacklisted[y as usize * self.width + x as usize] = true;
            }
        }
    }

    /// The coarse cell containing a world point.
    pub fn cell_of(&self, point: &Point2<f64>) -> Option<usize> {
        let g = (point.coords - self.origin_m) / self.cell_m;
        if !(g.x >= 0.0 && g.y >= 0.0 && g.x < self.width as f64 && g.y < self.height as f64) {
            return None;
        }
        Some(g.y as usize * self.width + g.x as usize)
    }

    /// World centre of coarse cell `cell`.
    pub fn center(&self, cell: usize) -> Point2<f64> {
        let (x, y) = (cell % self.width, cell / self.width);
        Point2::from(self.origin_m + Vector2::new(x as f64 + 0.5, y as f64 + 0.5) * self.cell_m)
    }

    /// Whether `cell` is traversable (see the module docs).
    pub fn is_traversable(&self, cell: usize) -> bool {
        self.traversable[cell]
    }
    /// Chebyshev distance between two cells, cells.
    pub fn chebyshev_cells(&self, a: usize, b: usize) -> usize {
        let (ax, ay, bx, by) = (a % self.width, a / self.width, b % self.width, b / self.width);
        ax.abs_diff(bx).max(ay.abs_diff(by))
    }
    /// Whether `cell` holds an occupied map cell.
    pub fn is_occupied(&self, cell: usize) -> bool {
        self.occupied[cell]
    }
    /// Unobserved map cells in `cell`.
    pub fn unknown_cells(&self, cell: usize) -> u32 {
        self.unknown[cell] as u32
    }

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

    /// Geodesic search from `from` over passable cells. With `nearest_frontier`, stops at the
    /// first frontier reached and returns it; otherwise searches everything and returns `None`.
    /// Afterwards [`Planner::distance`] and [`Planner::path_to`] describe the searched region.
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

    /// Dial's algorithm from `from` until `until`.
    fn dial(&mut self, from: &Point2<f64>, until: Until) -> Option<usize> {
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
        // The 8 moves as (dx, dy), in the order they are tried.
        const MOVES: [(i64, i64); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];
        let mut pending = 1usize;
        let mut d = 0u32;
        // The distance of the first frontier reached (Until::NearFrontier).
        let mut frontier_d: Option<u32> = None;
        // Every cell enters a bucket at most 8 times (once per neighbour): bounded.
        while pending > 0 {
            let slot = d as usize % BUCKETS;
            while let Some(c) = self.buckets[slot].pop() {
                pending -= 1;
                let c = c as usize;
                if self.dist[c] != d {
                    continue;
                }
                self.visited.push(c as u32);
                match until {
                    Until::FirstFrontier if self.is_frontier(c) => return Some(c),
                    Until::NearFrontier { .. } if frontier_d.is_none() && self.is_frontier(c) => frontier_d = Some(d),
                    _ => {}
                }
                let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
                let interior = x > 0 && y > 0 && x + 1 < w && y + 1 < h;
                for (dx, dy) in MOVES {
                    let (nx, ny) = (x + dx, y + dy);
                    if !interior && (nx < 0 || ny < 0 || nx >= w || ny >= h) {
                        continue;
                    }
                    let n = (ny * w + nx) as usize;
                    let diagonal = dx != 0 && dy != 0;
                    if !self.passable[n]
                        || (diagonal && !(self.passable[(y * w + nx) as usize] && self.passable[(ny * w + x) as usize]))
                    {
                        continue;
                    }
                    let nd = d + if diagonal { DIAGONAL } else { ORTHOGONAL };
                    if nd < self.dist[n] {
                        self.dist[n] = nd;
                        self.parent[n] = c as u32;
                        self.buckets[nd as usize % BUCKETS].push(n as u32);
                        pending += 1;
                    }
                }
            }
            // Every cell at distance d or less now has its final distance (pushes during level
            // d are at d + 5 or more), and no other cell has one that low.
            if let (Until::NearFrontier { keep, margin }, Some(frontier_d)) = (until, frontier_d) {
                if d >= frontier_d + margin && keep.is_none_or(|k| self.dist[k] <= d) {
                    break;
                }
            }
            d += 1;
        }
        None
    }

    /// After a full [`Planner::search`] (or [`Planner::search_near`]): the nearest frontier, except that `current` is kept while
    /// it is still a reachable frontier less than `margin_m` farther than the nearest (so two
    /// frontiers at similar distances do not make the robot turn back and forth).
    pub fn nearest_frontier_sticky(&self, current: Option<usize>, margin_m: f64) -> Option<usize> {
        // The frontier with the least distance, the lowest index among equals; only finished
        // cells can be it (a cell a search stopped short of is farther than the margin).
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
    fn keep_or_nearest(&self, current: Option<usize>, nearest: usize, margin_m: f64) -> Option<usize> {
        match current {
            Some(c) if self.dist[c] != UNREACHED && self.is_frontier(c) => {
                let (dc, dn) = (self.distance_m(c)?, self.distance_m(nearest)?);
                Some(if dc <= dn + margin_m { c } else { nearest })
            }
            _ => Some(nearest),
        }
    }

    /// Path length from the last search's start to `cell`, metres (`None` if unreached).
    pub fn distance_m(&self, cell: usize) -> Option<f64> {
        let d = self.dist[cell];
        (d != UNREACHED).then(|| d as f64 / ORTHOGONAL as f64 * self.cell_m)
    }

    /// Cells from the last search's start to `goal` (start first), empty if unreached.
    pub fn path_to(&self, goal: usize, out: &mut Vec<usize>) {
        out.clear();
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
    fn prepare_rays(&mut self, range_m: f64, rays: usize) {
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
    fn scan_unknown(&self, cell: usize, g: &ClusterScratch) -> u32 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use crate::env::{Env, MapSource, Start};

    /// The planner's update and search as first written (a bounds check and a `passable` test
    /// per neighbour, a 3 x 3 scan per cell): the optimised ones must give the same grid,
    /// distances, parents and frontier, so the features (and trained policies) do not change.
    impl Planner {
        fn update_reference(&mut self, map: &OccupancyMap) {
            self.occupied.fill(false);
            self.unknown.fill(0);
            let f = self.factor;
            for fy in 0..self.fine_height {
                for fx in 0..self.fine_width {
                    let c = (fy / f) * self.width + fx / f;
                    match map.class(fy * self.fine_width + fx) {
                        CellClass::Unknown => self.unknown[c] += 1,
                        CellClass::Occupied => self.occupied[c] = true,
                        CellClass::Free => {}
                    }
                }
            }
            let (w, h) = (self.width as i64, self.height as i64);
            for y in 0..h {
                for x in 0..w {
                    let mut blocked = false;
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            let (nx, ny) = (x + dx, y + dy);
                            blocked |= nx < 0 || ny < 0 || nx >= w || ny >= h || self.occupied[(ny * w + nx) as usize];
                        }
                    }
                    let c = (y * w + x) as usize;
                    self.traversable[c] = !blocked && !self.closed[c];
                }
            }
        }

        fn nearest_frontier_sticky_reference(&self, current: Option<usize>, margin_m: f64) -> Option<usize> {
            let mut nearest: Option<usize> = None;
            for c in 0..self.len() {
                if self.dist[c] != UNREACHED
                    && nearest.is_none_or(|n| self.dist[c] < self.dist[n])
                    && self.is_frontier(c)
                {
                    nearest = Some(c);
                }
            }
            self.keep_or_nearest(current, nearest?, margin_m)
        }

        fn passable_reference(&self, cell: usize) -> bool {
            if self.traversable[cell] {
                return true;
            }
            if self.occupied[cell] || self.closed[cell] {
                return false;
            }
            let (x, y) = ((cell % self.width) as i64, (cell / self.width) as i64);
            let (sx, sy) = ((self.start % self.width) as i64, (self.start / self.width) as i64);
            (x - sx).abs() <= ESCAPE_RADIUS && (y - sy).abs() <= ESCAPE_RADIUS
        }

        fn search_reference(&mut self, from: &Point2<f64>, nearest_frontier: bool) -> Option<usize> {
            self.dist.fill(UNREACHED);
            for b in &mut self.buckets {
                b.clear();
            }
            let start = self.cell_of(from)?;
            self.start = start;
            self.dist[start] = 0;
            self.parent[start] = start as u32;
            self.buckets[0].push(start as u32);
            let (w, h) = (self.width as i64, self.height as i64);
            let mut pending = 1usize;
            let mut d = 0u32;
            while pending > 0 {
                let slot = d as usize % BUCKETS;
                while let Some(c) = self.buckets[slot].pop() {
                    pending -= 1;
                    let c = c as usize;
                    if self.dist[c] != d {
                        continue;
                    }
                    if nearest_frontier && self.is_frontier(c) {
                        return Some(c);
                    }
                    let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
                    for (dx, dy) in [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)] {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= w || ny >= h {
                            continue;
                        }
                        let n = (ny * w + nx) as usize;
                        let diagonal = dx != 0 && dy != 0;
                        if !self.passable_reference(n)
                            || (diagonal
                                && !(self.passable_reference((y * w + nx) as usize)
                                    && self.passable_reference((ny * w + x) as usize)))
                        {
                            continue;
                        }
                        let nd = d + if diagonal { DIAGONAL } else { ORTHOGONAL };
                        if nd < self.dist[n] {
                            self.dist[n] = nd;
                            self.parent[n] = c as u32;
                            self.buckets[nd as usize % BUCKETS].push(n as u32);
                            pending += 1;
                        }
                    }
                }
                d += 1;
            }
            None
        }
    }

    #[test]
    fn the_gain_choice_is_the_best_cluster_by_the_straightforward_scan() {
        // On partly seen rooms: the choice's value by the float scan from its goal's centre
        // (`visible_unknown`) is within 5 % of the best cluster's by that scan (the offset rays
        // can differ where a ray runs along a cell edge), and the two scans agree closely.
        let config = SimConfig::default();
        let source =
            MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
        let mut chosen = 0;
        for seed in 1..=12u64 {
            let mut env = Env::new(&config, source.clone()).unwrap();
            env.reset(seed, &Start::Random).unwrap();
            let mut planner = Planner::new(&env.world().truth, 0.2);
            for step in 0..100u64 {
                env.step([0.3, if (step / 12) % 2 == 0 { 0.3 } else { -0.25 }]).unwrap();
                if env.episode().end.is_some() {
                    break;
                }
                if step % 3 != 0 {
                    continue;
                }
                planner.update(env.occupancy());
                let at = Point2::from(env.pose().translation.vector);
                planner.search(&at, false);
                let value = |p: &Planner, goal: usize| {
                    (p.visible_unknown(&p.center(goal), 4.0, 32) as f64 + 1.0) / (p.distance_m(goal).unwrap() + 1.0)
                };
                // The clusters' goals, straightforwardly: flood each cluster from its lowest
                // cell, keep its least (distance, index) cell.
                let mut label = vec![false; planner.len()];
                let mut goals = Vec::new();
                for seed in 0..planner.len() {
                    if label[seed] || planner.dist[seed] == UNREACHED || !planner.is_frontier(seed) {
                        continue;
                    }
                    let (mut stack, mut goal) = (vec![seed], seed);
                    label[seed] = true;
                    while let Some(c) = stack.pop() {
                        if (planner.dist[c], c) < (planner.dist[goal], goal) {
                            goal = c;
                        }
                        let (x, y) = ((c % planner.width) as i64, (c / planner.width) as i64);
                        for (dx, dy) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dx, dy))) {
                            let (nx, ny) = (x + dx, y + dy);
                            if nx < 0 || ny < 0 || nx >= planner.width as i64 || ny >= planner.height as i64 {
                                continue;
                            }
                            let m = (ny * planner.width as i64 + nx) as usize;
                            if !label[m] && planner.dist[m] != UNREACHED && planner.is_frontier(m) {
                                label[m] = true;
                                stack.push(m);
                            }
                        }
                    }
                    goals.push(goal);
                }
                // The walk that frontiers() and the gain choice share finds the same clusters.
                let mut walked: Vec<usize> = planner.frontiers().iter().map(|f| f.goal).collect();
                walked.sort_unstable();
                let mut sorted = goals.clone();
                sorted.sort_unstable();
                assert_eq!(walked, sorted, "seed {seed} step {step}");
                let best = goals.iter().map(|&g| value(&planner, g)).fold(f64::MIN, f64::max);
                let Some(goal) = planner.gain_frontier(4.0, 32, 1.0) else {
                    assert!(goals.is_empty(), "seed {seed} step {step}");
                    continue;
                };
                assert!(goals.contains(&goal), "seed {seed} step {step}: {goal} is no cluster's goal");
                assert!(
                    value(&planner, goal) >= 0.95 * best,
                    "seed {seed} step {step}: {} vs {best}",
                    value(&planner, goal)
                );
                for &g in &goals {
                    let (a, b) = (
                        planner.scan_unknown(g, &planner.scratch),
                        planner.visible_unknown(&planner.center(g), 4.0, 32),
                    );
                    assert!(a.abs_diff(b) as f64 <= 0.05 * b as f64 + 8.0, "seed {seed} step {step}: {a} vs {b}");
                }
                chosen += 1;
            }
        }
        assert!(chosen >= 30, "too few choices compared: {chosen}");
    }

    #[test]
    fn update_and_search_equal_the_reference_on_partly_seen_rooms() {
        let config = SimConfig::default();
        let source =
            MapSource::Procedural { config: config.world.procedural.clone(), resolution_m: config.world.resolution_m };
        let (mut compared, mut sticky_checked) = (0, 0);
        for seed in 1..=6u64 {
            let mut env = Env::new(&config, source.clone()).unwrap();
            env.reset(seed, &Start::Random).unwrap();
            let truth = env.world().truth.clone();
            let (mut fast, mut reference) = (Planner::new(&truth, 0.2), Planner::new(&truth, 0.2));
            // Updated from each scan's cells only, from the first scan's full update on.
            let mut incremental = Planner::new(&truth, 0.2);
            incremental.update(env.occupancy());
            for step in 0..120u64 {
                // A wandering robot: the map fills in from one side.
                let w = if (step / 15) % 2 == 0 { 0.3 } else { -0.2 };
                env.step([0.3, w]).unwrap();
                if env.episode().end.is_some() {
                    break;
                }
                incremental.update_cells(env.occupancy(), env.occupancy().last_scan_cells());
                if step % 10 != 0 {
                    continue;
                }
                if step == 60 {
                    // Closed cells and a blacklist count in both.
                    let at = Point2::from(env.pose().translation.vector);
                    fast.search(&at, false);
                    let mut path = Vec::new();
                    if let Some(goal) = fast.nearest_frontier_sticky_reference(None, 0.0) {
                        fast.path_to(goal, &mut path);
                        fast.close_path_ahead(&path, 0.6);
                        reference.closed.copy_from_slice(&fast.closed);
                        // As close_path_ahead does: closed, and not traversable from now on.
                        for c in (0..fast.len()).filter(|&c| fast.closed[c]) {
                            incremental.closed[c] = true;
                            incremental.traversable[c] = false;
                        }
                        fast.blacklist(goal, 1);
                        reference.blacklist(goal, 1);
                    }
                }
                fast.update(env.occupancy());
                reference.update_reference(env.occupancy());
                assert_eq!(fast.occupied, reference.occupied, "seed {seed} step {step}");
                assert_eq!(fast.unknown, reference.unknown, "seed {seed} step {step}");
                assert_eq!(fast.traversable, reference.traversable, "seed {seed} step {step}");
                assert_eq!(incremental.occupied, reference.occupied, "seed {seed} step {step}");
                assert_eq!(incremental.unknown, reference.unknown, "seed {seed} step {step}");
                assert_eq!(incremental.traversable, reference.traversable, "seed {seed} step {step}");
                // From the robot, from a cell beside a wall (the escape area), from the corner.
                let at = Point2::from(env.pose().translation.vector);
                for from in [at, at + Vector2::new(0.45, -0.3), Point2::new(0.05, 0.05)] {
                    for nearest in [false, true] {
                        let a = fast.search(&from, nearest);
                        let b = reference.search_reference(&from, nearest);
                        assert_eq!(a, b, "seed {seed} step {step} from {from}");
                        assert_eq!(fast.dist, reference.dist, "seed {seed} step {step} from {from}");
                        let reached: Vec<usize> = (0..fast.len()).filter(|&c| fast.dist[c] != UNREACHED).collect();
                        for &c in &reached {
                            assert_eq!(fast.parent[c], reference.parent[c], "seed {seed} step {step} cell {c}");
                        }
                        compared += reached.len();
                        if !nearest {
                            let (a, b) = (
                                fast.nearest_frontier_sticky(None, 1.0),
                                reference.nearest_frontier_sticky_reference(None, 1.0),
                            );
                            assert_eq!(a, b, "seed {seed} step {step} from {from}");
                        }
                    }
                    // The features' search stops early: the same sticky choice, the same
                    // distance to the kept goal and the same path, whichever goal is kept.
                    reference.search_reference(&from, false);
                    let frontiers = reference.frontiers();
                    let mut keeps = vec![None, Some(reference.start)];
                    keeps.extend(frontiers.iter().map(|f| Some(f.goal)));
                    for keep in keeps {
                        for margin_m in [0.0, 1.0] {
                            fast.search_near(&from, keep, margin_m);
                            let a = fast.nearest_frontier_sticky(keep, margin_m);
                            let b = reference.nearest_frontier_sticky_reference(keep, margin_m);
                            assert_eq!(a, b, "seed {seed} step {step} keep {keep:?}");
                            if let Some(k) = keep {
                                assert_eq!(fast.distance_m(k), reference.distance_m(k), "seed {seed} step {step}");
                            }
                            if let Some(goal) = a {
                                let (mut pa, mut pb) = (Vec::new(), Vec::new());
                                fast.path_to(goal, &mut pa);
                                reference.path_to(goal, &mut pb);
                                assert_eq!(pa, pb, "seed {seed} step {step} goal {goal}");
                                assert_eq!(fast.distance_m(goal), reference.distance_m(goal));
                                sticky_checked += 1;
                            }
                        }
                    }
                }
            }
        }
        assert!(compared > 100_000, "too few reached cells compared: {compared}");
        assert!(sticky_checked > 200, "too few sticky choices compared: {sticky_checked}");
    }
}
