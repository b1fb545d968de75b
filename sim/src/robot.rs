//! The differential-drive robot: unicycle kinematics integrated in physics sub-steps, and the
//! collision rule of the MATLAB simulator (a sub-step whose disk would overlap an occupied cell
//! is not applied, and the pose stays).

use crate::grid::GroundTruth;
use nalgebra::{Isometry2, Point2, UnitComplex, Vector2};

/// A robot pose in the world frame: translation in metres, rotation = heading.
pub type Pose = Isometry2<f64>;

/// Builds a pose from `(x_m, y_m, theta_rad)`.
pub fn pose(x_m: f64, y_m: f64, theta_rad: f64) -> Pose {
    Isometry2::new(Vector2::new(x_m, y_m), theta_rad)
}

/// Answers "does a disk of the robot's radius centred here overlap an occupied cell?", exactly
/// (disk against cell squares), with a precomputed mask that skips the exact test far from
/// obstacles. Outside the grid counts as occupied.
#[derive(Debug, Clone)]
pub struct CollisionGrid {
    radius_m: f64,
    /// 1 where a disk centred anywhere in the cell may touch an occupied cell or the grid's edge.
    near_obstacle: Vec<u8>,
}

impl CollisionGrid {
    /// Precomputes the mask for `truth` and a robot of `radius_m`.
    pub fn new(truth: &GroundTruth, radius_m: f64) -> Self {
        let (w, h) = (truth.width() as i64, truth.height() as i64);
        // A disk centred in cell c reaches cells within ceil(r / res) + 1 in Chebyshev distance.
        let reach = (radius_m / truth.resolution_m()).ceil() as i64 + 1;
        // Separable dilation: first along x, then along y.
        let mut along_x = vec![0u8; (w * h) as usize];
        for iy in 0..h {
            for ix in 0..w {
                let hit = (ix - reach..=ix + reach).any(|x| truth.is_occupied_at(x, iy));
                along_x[(iy * w + ix) as usize] = hit as u8;
            }
        }
        let mut near_obstacle = vec![0u8; (w * h) as usize];
        for iy in 0..h {
            for ix in 0..w {
                let hit = (iy - reach..=iy + reach).any(|y| y < 0 || y >= h || along_x[(y * w + ix) as usize] != 0);
                near_obstacle[(iy * w + ix) as usize] = hit as u8;
            }
        }
        Self { radius_m, near_obstacle }
    }

    /// The robot's radius, metres.
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }

    /// Whether a disk centred at `center` overlaps an occupied cell or leaves the grid.
    #[inline]
    pub fn overlaps(&self, truth: &GroundTruth, center: &Point2<f64>) -> bool {
        let Some((cx, cy)) = truth.cell_of(center) else {
            return true;
        };
        if self.near_obstacle[truth.index(cx, cy)] == 0 {
            return false;
        }
        disk_overlaps_occupied(truth, center, self.radius_m)
    }
}

/// The exact test: does the disk `(center, radius_m)` overlap the interior of an occupied cell, or
/// reach outside the grid? Touching a cell's edge is not an overlap.
pub fn disk_overlaps_occupied(truth: &GroundTruth, center: &Point2<f64>, radius_m: f64) -> bool {
    let res = truth.resolution_m();
    let g = (center.coords - truth.origin_m()) / res;
    let r = radius_m / res;
    if g.x - r < 0.0 || g.y - r < 0.0 || g.x + r > truth.width() as f64 || g.y + r > truth.height() as f64 {
        return true;
    }
    // All four are >= 0 here, so truncation is floor.
    let (x0, x1) = ((g.x - r) as i64, (g.x + r) as i64);
    let (y0, y1) = ((g.y - r) as i64, (g.y + r) as i64);
    let r2 = r * r;
    for iy in y0..=y1 {
        for ix in x0..=x1 {
            if !truth.is_occupied_at(ix, iy) {
                continue;
            }
            let nx = g.x.clamp(ix as f64, ix as f64 + 1.0);
            let ny = g.y.clamp(iy as f64, iy as f64 + 1.0);
            let (dx, dy) = (g.x - nx, g.y - ny);
            if dx * dx + dy * dy < r2 {
                return true;
            }
        }
    }
    false
}

/// The result of applying one action for one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// Metres driven this step (sum over the sub-steps applied).
    pub distance_m: f64,
    /// Whether a sub-step was refused because of a collision.
    pub blocked: bool,
}

/// Drives `pose` with `(v_mps, w_radps)` for `step_s`, in `substeps` equal sub-steps; each
/// sub-step moves along the heading at its midpoint (second-order accurate). The first sub-step
/// that would overlap an occupied cell is refused, and so would every later one (same pose, same
/// command), so the motion stops there.
#[inline]
pub fn drive(
    pose: &mut Pose,
    v_mps: f64,
    w_radps: f64,
    step_s: f64,
    substeps: u32,
    truth: &GroundTruth,
    collision: &CollisionGrid,
) -> Motion {
    let dt = step_s / substeps as f64;
    let turn = UnitComplex::new(w_radps * dt);
    let half_turn = UnitComplex::new(0.5 * w_radps * dt);
    let advance = v_mps * dt;
    let mut motion = Motion { distance_m: 0.0, blocked: false };
    for _ in 0..substeps {
        let mid = pose.rotation * half_turn;
        let translation = pose.translation.vector + Vector2::new(mid.re, mid.im) * advance;
        if collision.overlaps(truth, &Point2::from(translation)) {
            motion.blocked = true;
            break;
        }
        pose.translation.vector = translation;
        pose.rotation *= turn;
        motion.distance_m += advance.abs();
    }
    motion
}
