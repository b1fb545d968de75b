//! Grid ray traversal and the laser range finder built on it.
//!
//! [`traverse`] visits the cells a segment passes through. Inside the grid it walks column by
//! column along the major axis (one data-dependent branch per column); a segment that may leave
//! the grid goes cell by cell ([`traverse_cells`], Amanatides and Woo) with edge checks. Both
//! visit the same cells in the same order (checked by a property test).

use crate::grid::GroundTruth;
use nalgebra::{Point2, UnitComplex};

/// How a traversal ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RayEnd {
    /// The visitor stopped at a cell entered at this distance, metres.
    Stopped(f64),
    /// The ray left the grid at this distance, metres.
    LeftGrid(f64),
    /// The ray reached its length; the last visited cell contains the end point.
    Reached,
}

/// Visits, in order, every cell the segment from `origin` along unit `direction` for `length_m`
/// passes through. The visitor returns `true` to stop. The first cell is the one containing
/// `origin`, which must lie inside the grid.
#[inline]
pub fn traverse(
    truth: &GroundTruth,
    origin: &Point2<f64>,
    direction: [f64; 2],
    length_m: f64,
    visit: impl FnMut(usize) -> bool,
) -> RayEnd {
    let res = truth.resolution_m();
    let inv_res = truth.inverse_resolution();
    let g = (origin.coords - truth.origin_m()) * inv_res;
    let (w, h) = (truth.width() as f64, truth.height() as f64);
    let [dx, dy] = direction;
    // Where the ray leaves the grid (cells along the ray); the walk stops just short of it.
    // One division per axis per beam; everything after multiplies.
    let (inv_dx, inv_dy) = (1.0 / dx, 1.0 / dy);
    let leave = |g: f64, d: f64, inv_d: f64, side: f64| {
        if d > 0.0 {
            (side - g) * inv_d
        } else if d < 0.0 {
            -g * inv_d
        } else {
            f64::INFINITY
        }
    };
    let t_leave = leave(g.x, dx, inv_dx, w).min(leave(g.y, dy, inv_dy, h));
    let t_end = length_m * inv_res;
    let clipped = t_end >= t_leave - LEAVE_MARGIN;
    let t_walk = if clipped { t_leave - LEAVE_MARGIN } else { t_end };
    let end_x = g.x + dx * t_walk;
    let end_y = g.y + dy * t_walk;
    if t_walk >= 0.0 && end_x >= 0.0 && end_y >= 0.0 && end_x < w && end_y < h {
        // Both ends inside, so the whole segment is: no bounds checks needed.
        let inv_du = if dx.abs() >= dy.abs() { inv_dx } else { inv_dy };
        return match walk_major_axis(truth, [g.x, g.y], [end_x, end_y], direction, inv_du, visit) {
            RayEnd::Reached if clipped => RayEnd::LeftGrid(t_leave * res),
            end => end,
        };
    }
    traverse_cells(truth, origin, direction, length_m, visit)
}

/// How far short of the grid's edge (in cells) a clipped walk ends.
const LEAVE_MARGIN: f64 = 1e-9;

/// The cell-by-cell traversal (Amanatides and Woo) with grid-edge checks: the reference for
/// [`traverse`], and its path for segments that may leave the grid.
pub fn traverse_cells(
    truth: &GroundTruth,
    origin: &Point2<f64>,
    direction: [f64; 2],
    length_m: f64,
    mut visit: impl FnMut(usize) -> bool,
) -> RayEnd {
    let res = truth.resolution_m();
    let (w, h) = (truth.width() as i64, truth.height() as i64);
    let g = (origin.coords - truth.origin_m()) / res;
    let (mut ix, mut iy) = (floor_isize(g.x) as i64, floor_isize(g.y) as i64);
    debug_assert!(ix >= 0 && iy >= 0 && ix < w && iy < h, "ray origin outside the grid");
    let t_end = length_m / res;
    let [dx, dy] = direction;
    let (step_x, t_delta_x, mut t_next_x) = axis(g.x, ix, dx);
    let (step_y, t_delta_y, mut t_next_y) = axis(g.y, iy, dy);
    let mut t_enter = 0.0;
    for _ in 0..(w + h + 2) {
        if ix < 0 || iy < 0 || ix >= w || iy >= h {
            return RayEnd::LeftGrid(t_enter * res);
        }
        if visit((iy * w + ix) as usize) {
            return RayEnd::Stopped(t_enter * res);
        }
        if t_next_x < t_next_y {
            if t_next_x > t_end {
                return RayEnd::Reached;
            }
            t_enter = t_next_x;
            t_next_x += t_delta_x;
            ix += step_x;
        } else {
            if t_next_y > t_end {
                return RayEnd::Reached;
            }
            t_enter = t_next_y;
            t_next_y += t_delta_y;
            iy += step_y;
        }
    }
    RayEnd::Reached
}

/// Visits the cells of a segment that lies inside the grid, column by column along its major
/// axis: a column holds one or two of its cells (|minor slope| <= 1), so there is at most one
/// data-dependent branch per column, where cell-by-cell stepping has one per cell. The entry
/// distance of the stopping cell comes from the slab method.
#[inline]
fn walk_major_axis(
    truth: &GroundTruth,
    start: [f64; 2],
    end: [f64; 2],
    direction: [f64; 2],
    inv_du: f64,
    mut visit: impl FnMut(usize) -> bool,
) -> RayEnd {
    let res = truth.resolution_m();
    let w = truth.width() as isize;
    let x_major = direction[0].abs() >= direction[1].abs();
    // (major, minor) roles of the axes; index strides of one step along each.
    let (u, v) = if x_major { (0, 1) } else { (1, 0) };
    let (du, dv) = (direction[u], direction[v]);
    let (stride_u, stride_v) = if x_major { (1isize, w) } else { (w, 1isize) };
    let su: isize = if du >= 0.0 { 1 } else { -1 };
    let sv: isize = if dv >= 0.0 { 1 } else { -1 };
    let slope = if du != 0.0 { dv * inv_du.abs() } else { 0.0 };
    let (u0, v0) = (start[u], start[v]);
    let (mut iu, mut iv) = (floor_isize(u0), floor_isize(v0));
    let iu_end = floor_isize(end[u]);
    let cell = |iu: isize, iv: isize| -> (isize, isize) {
        if x_major {
            (iu, iv)
        } else {
            (iv, iu)
        }
    };
    let mut index = {
        let (ix, iy) = cell(iu, iv);
        iy * w + ix
    };
    // Distance at which the ray enters cell (iu, iv): the later of the two slab entries.
    let entry = |iu: isize, iv: isize| -> f64 {
        let tu = if du > 0.0 {
            (iu as f64 - u0) / du
        } else if du < 0.0 {
            (iu as f64 + 1.0 - u0) / du
        } else {
            0.0
        };
        let tv = if dv > 0.0 {
            (iv as f64 - v0) / dv
        } else if dv < 0.0 {
            (iv as f64 + 1.0 - v0) / dv
        } else {
            0.0
        };
        tu.max(tv).max(0.0) * res
    };
    if visit(index as usize) {
        return RayEnd::Stopped(0.0);
    }
    // Work in m = v * sv, which grows along the ray: the minor cell changes when m passes the
    // next boundary.
    let slope_m = slope * sv as f64;
    let first_boundary = if su > 0 { iu as f64 + 1.0 } else { iu as f64 };
    let mut m_exit = v0 * sv as f64 + (first_boundary - u0).abs() * slope_m;
    let m_end = end[v] * sv as f64;
    let mut m_boundary = if sv > 0 { iv as f64 + 1.0 } else { -(iv as f64) };
    let stride_minor = sv * stride_v;
    let stride_major = su * stride_u;
    // One column per iteration; a segment inside the grid spans at most `width + height` columns.
    for _ in 0..(truth.width() + truth.height() + 2) {
        let last_column = iu == iu_end;
        let m_here = if last_column { m_end } else { m_exit };
        if m_here > m_boundary {
            m_boundary += 1.0;
            iv += sv;
            index += stride_minor;
            if visit(index as usize) {
                return RayEnd::Stopped(entry(iu, iv));
            }
        }
        if last_column {
            return RayEnd::Reached;
        }
        iu += su;
        index += stride_major;
        if visit(index as usize) {
            return RayEnd::Stopped(entry(iu, iv));
        }
        m_exit += slope_m;
    }
    RayEnd::Reached
}

/// `v.floor() as isize` without a libm call (x86-64 without SSE4.1 has no rounding instruction).
#[inline(always)]
fn floor_isize(v: f64) -> isize {
    let truncated = v as isize;
    truncated - ((truncated as f64) > v) as isize
}

/// Step direction, distance between crossings and distance to the first crossing on one axis,
/// in cell units.
#[inline]
fn axis(g: f64, i: i64, d: f64) -> (i64, f64, f64) {
    if d > 0.0 {
        (1, 1.0 / d, (i as f64 + 1.0 - g) / d)
    } else if d < 0.0 {
        (-1, -1.0 / d, (g - i as f64) / -d)
    } else {
        (0, f64::INFINITY, f64::INFINITY)
    }
}

/// The beam layout of a laser: directions relative to the heading, evenly spread over the field
/// of view (the first beam at -fov/2, the last at +fov/2).
#[derive(Debug, Clone)]
pub struct BeamLayout {
    offsets: Vec<UnitComplex<f64>>,
    max_range_m: f64,
}

impl BeamLayout {
    /// `beams` beams over `fov_deg` degrees with range `max_range_m`.
    pub fn new(beams: usize, fov_deg: f64, max_range_m: f64) -> Self {
        let fov = fov_deg.to_radians();
        let offsets = (0..beams)
            .map(|k| {
                let a = if beams == 1 { 0.0 } else { -0.5 * fov + fov * k as f64 / (beams - 1) as f64 };
                UnitComplex::new(a)
            })
            .collect();
        Self { offsets, max_range_m }
    }
    /// Number of beams.
    pub fn beams(&self) -> usize {
        self.offsets.len()
    }
    /// Maximum range, metres.
    pub fn max_range_m(&self) -> f64 {
        self.max_range_m
    }
    /// World direction of beam `k` for a robot heading `heading`, as a unit vector.
    #[inline]
    pub fn direction(&self, heading: &UnitComplex<f64>, k: usize) -> [f64; 2] {
        let d = heading * self.offsets[k];
        [d.re, d.im]
    }
    /// Angle of beam `k` relative to the heading, radians.
    pub fn offset_rad(&self, k: usize) -> f64 {
        self.offsets[k].angle()
    }
}

/// What one beam measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamReading {
    /// Range to the first occupied cell or the grid's edge, metres; `None` is a "no return"
    /// (nothing within max range).
    pub range_m: Option<f64>,
    /// The occupied cell the beam hit, if any (none for no return or the grid's edge).
    pub hit_cell: Option<usize>,
}

/// Casts one beam on the ground truth, calling `on_free_cell` for every free cell it passes
/// (the cells a map update marks "miss").
#[inline]
pub fn cast(
    truth: &GroundTruth,
    origin: &Point2<f64>,
    direction: [f64; 2],
    max_range_m: f64,
    mut on_free_cell: impl FnMut(usize),
) -> BeamReading {
    let mut hit_cell = None;
    let end = traverse(truth, origin, direction, max_range_m, |cell| {
        if truth.is_occupied(cell) {
            hit_cell = Some(cell);
            true
        } else {
            on_free_cell(cell);
            false
        }
    });
    match end {
        RayEnd::Stopped(t) if t <= max_range_m => BeamReading { range_m: Some(t), hit_cell },
        RayEnd::LeftGrid(t) if t <= max_range_m => BeamReading { range_m: Some(t), hit_cell: None },
        _ => BeamReading { range_m: None, hit_cell: None },
    }
}
