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
//! The parts: `grid.rs` the coarse grid and its update, `search.rs` the geodesic search and
//! paths, `frontier.rs` frontiers, their clusters and the choices among them, `gain.rs` the
//! gain choice without a full search; this file holds the [`Planner`] itself and
//! [`GoalProgress`].
//!
//! Distances are 5-7 chamfer costs (orthogonal 5, diagonal 7: within 1 % of Euclidean along the
//! axes and diagonals) found by Dial's bucket queue: every search is O(cells), and stops at the
//! first frontier when only the nearest is wanted. The frontier features' searches stop as soon
//! as they have what they read (the kept goal's path: [`Planner::search_to`]; the gain choice:
//! [`Planner::gain_choice`]) and go on where a later read needs more ([`Planner::settle`]), or
//! from the last search where the robot stayed in its cell over an unchanged grid: every
//! distance, parent and choice is a full search's.

mod frontier;
mod gain;
mod grid;
mod search;
#[cfg(test)]
mod tests;

pub use frontier::{Frontier, FRONTIER_MIN_UNKNOWN, GAIN_OFFSET_M, GAIN_RAYS, GAIN_SAME_GOAL_CELLS, STICKY_MARGIN_M};

use crate::grid::GroundTruth;
use frontier::ClusterScratch;
use nalgebra::{Point2, Vector2};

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
    /// Whether any cell is blacklisted or closed (since the last `clear_blacklist`): what
    /// `give_back_dropped` gives back.
    dropped: bool,
    /// Per search: `passable` of every cell (traversable, or the start's escape area).
    passable: Vec<bool>,
    /// Whether a cell is off the grid's edge (all 8 neighbours on the grid).
    inner: Vec<bool>,
    /// Per update: whether a row-neighbour (or the cell) is occupied or off the grid.
    row_blocked: Vec<bool>,
    /// Coarse column of every fine column, coarse row of every fine row.
    coarse_column: Vec<u32>,
    coarse_row: Vec<u32>,
    /// 1 / `fine_width`, for the row of a fine cell without a division.
    fine_width_inverse: f64,
    /// Per incremental update: the coarse cells to rebuild, each once (then those whose
    /// `occupied` changed).
    dirty: Vec<bool>,
    dirty_cells: Vec<u32>,
    /// The column and row of each of `dirty_cells`.
    dirty_xy: Vec<(u32, u32)>,
    dist: Vec<u32>,
    parent: Vec<u32>,
    /// The cells the last search finished (popped with their final distance), in that order,
    /// when `visited_all` (the searches that stop early and go on do not list them).
    visited: Vec<u32>,
    visited_all: bool,
    buckets: [Vec<u32>; BUCKETS],
    start: usize,
    /// The search's next distance to finish and the bucket entries left. Every cell at this
    /// distance or nearer has its final distance and parent: the cells nearer have made their
    /// moves, and a move from a cell not yet finished costs 5 or more.
    level: u32,
    pending: usize,
    /// Whether the last search stopped before the end and goes on when a read needs more
    /// ([`Planner::settle`]).
    open: bool,
    /// Whether the gain choice's runs tell which cells the last search can reach.
    reach_known: bool,
    /// Whether the search state is the first part of the full search from `start` over
    /// `passable`, stopped at the end of a distance, and whether the grid may have changed
    /// `passable` since that search began (a traversable cell, or an occupied or closed one
    /// near `start`; [`Planner::resume_or_begin`]).
    prefix: bool,
    grid_changed: bool,
    /// Scratch of the cluster walk and the gain choice, kept so a warm step allocates nothing.
    scratch: ClusterScratch,
    /// Buffers of the bounded gain choice.
    gain: gain::GainScratch,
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
            dropped: false,
            passable: vec![false; n],
            inner: (0..n)
                .map(|c| {
                    (1..width.saturating_sub(1)).contains(&(c % width))
                        && (1..height.saturating_sub(1)).contains(&(c / width))
                })
                .collect(),
            row_blocked: vec![false; n],
            coarse_column: (0..truth.width()).map(|fx| (fx / factor) as u32).collect(),
            coarse_row: (0..truth.height()).map(|fy| (fy / factor) as u32).collect(),
            fine_width_inverse: 1.0 / truth.width().max(1) as f64,
            dirty: vec![false; n],
            dirty_cells: Vec::new(),
            dirty_xy: Vec::new(),
            dist: vec![UNREACHED; n],
            parent: vec![u32::MAX; n],
            visited: Vec::with_capacity(n),
            visited_all: false,
            // Room for a wavefront's worth of cells per distance, so that searches which stop
            // early do not grow their buckets step after step.
            buckets: std::array::from_fn(|_| Vec::with_capacity(4 * (width + height))),
            start: 0,
            level: 0,
            pending: 0,
            open: false,
            reach_known: false,
            prefix: false,
            grid_changed: true,
            scratch: ClusterScratch::default(),
            gain: gain::GainScratch::default(),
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
}
