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
use crate::occupancy::OccupancyMap;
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
    dist: Vec<u32>,
    parent: Vec<u32>,
    buckets: [Vec<u32>; BUCKETS],
    start: usize,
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
            dist: vec![UNREACHED; n],
            parent: vec![u32::MAX; n],
            buckets: Default::default(),
            start: 0,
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
            for fx in 0..self.fine_width {
                let c = row + fx / f;
                match map.class(base + fx) {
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
                'n: for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= w || ny >= h || self.occupied[(ny * w + nx) as usize] {
                            blocked = true;
                            break 'n;
                        }
                    }
                }
                let c = (y * w + x) as usize;
                self.traversable[c] = !blocked && !self.closed[c];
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

    fn passable(&self, cell: usize) -> bool {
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

    /// Geodesic search from `from` over passable cells. With `nearest_frontier`, stops at the
    /// first frontier reached and returns it; otherwise searches everything and returns `None`.
    /// Afterwards [`Planner::distance`] and [`Planner::path_to`] describe the searched region.
    pub fn search(&mut self, from: &Point2<f64>, nearest_frontier: bool) -> Option<usize> {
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
        // Every cell enters a bucket at most 8 times (once per neighbour): bounded.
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
                    if !self.passable(n)
                        || (diagonal && !(self.passable((y * w + nx) as usize) && self.passable((ny * w + x) as usize)))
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

    /// After a full [`Planner::search`]: the nearest frontier, except that `current` is kept while
    /// it is still a reachable frontier less than `margin_m` farther than the nearest (so two
    /// frontiers at similar distances do not make the robot turn back and forth).
    pub fn nearest_frontier_sticky(&self, current: Option<usize>, margin_m: f64) -> Option<usize> {
        let mut nearest: Option<usize> = None;
        for c in 0..self.len() {
            if self.dist[c] != UNREACHED && nearest.is_none_or(|n| self.dist[c] < self.dist[n]) && self.is_frontier(c) {
                nearest = Some(c);
            }
        }
        let nearest = nearest?;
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

    /// After a full [`Planner::search`] from `at`: for each of `out.len()` equal sectors around
    /// the robot (sector 0 centred on `heading_rad`, the others counter-clockwise), 1 - d /
    /// `scale_m` for the nearest reachable frontier cell whose centre lies in the sector (d its
    /// path length, capped at `scale_m`), 0 when there is none. O(cells).
    pub fn frontier_sectors(&self, at: &Point2<f64>, heading_rad: f64, scale_m: f64, out: &mut [f32]) {
        out.fill(0.0);
        let n = out.len();
        if n == 0 {
            return;
        }
        let width = std::f64::consts::TAU / n as f64;
        for c in 0..self.len() {
            let Some(d) = self.distance_m(c) else { continue };
            if d >= scale_m || !self.is_frontier(c) {
                continue;
            }
            let value = (1.0 - d / scale_m) as f32;
            let to = self.center(c) - at;
            let bearing = to.y.atan2(to.x) - heading_rad + 0.5 * width;
            let k = (bearing.rem_euclid(std::f64::consts::TAU) / width) as usize % n;
            out[k] = out[k].max(value);
        }
    }

    /// Frontier clusters of the region the last full search reached (8-connected frontier
    /// cells), each with its closest reachable cell.
    pub fn frontiers(&self) -> Vec<Frontier> {
        let n = self.len();
        let mut label = vec![u32::MAX; n];
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for seed in 0..n {
            if label[seed] != u32::MAX || self.dist[seed] == UNREACHED || !self.is_frontier(seed) {
                continue;
            }
            let id = out.len() as u32;
            label[seed] = id;
            stack.push(seed);
            let (mut size, mut goal) = (0u32, seed);
            while let Some(c) = stack.pop() {
                size += 1;
                if self.dist[c] < self.dist[goal] {
                    goal = c;
                }
                let (x, y) = ((c % self.width) as i64, (c / self.width) as i64);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let (nx, ny) = (x + dx, y + dy);
                        if nx < 0 || ny < 0 || nx >= self.width as i64 || ny >= self.height as i64 {
                            continue;
                        }
                        let m = (ny * self.width as i64 + nx) as usize;
                        if label[m] == u32::MAX && self.dist[m] != UNREACHED && self.is_frontier(m) {
                            label[m] = id;
                            stack.push(m);
                        }
                    }
                }
            }
            out.push(Frontier { goal, distance_m: self.distance_m(goal).unwrap_or(f64::INFINITY), size });
        }
        out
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

/// What the robot's map says about one map cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellClass {
    /// Never observed.
    Unknown,
    /// Observed, p <= 0.5.
    Free,
    /// Observed, p > 0.5.
    Occupied,
}
