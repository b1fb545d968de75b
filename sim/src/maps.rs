//! Ground-truth maps: the built-in `simple` and `obstacles` rooms of the paper's Figure 9, and a
//! seeded procedural generator of rooms with interior walls (with doors) and box obstacles.
//!
//! Every room has interior `[0, W] x [0, H]` metres, enclosed by 0.2 m walls outside it, so the
//! paper's start poses (6, 4) and (13, 5) are room coordinates.

use crate::config::ProceduralConfig;
use crate::grid::{GridError, GridPainter, GroundTruth};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Thickness of the outer walls, metres.
pub const WALL_THICKNESS_M: f64 = 0.2;

/// Width of the paper's room, metres.
pub const PAPER_ROOM_WIDTH_M: f64 = 20.0;
/// Height of the paper's room, metres.
pub const PAPER_ROOM_HEIGHT_M: f64 = 15.0;

/// The box obstacles of the `obstacles` map, as `[x0, y0, x1, y1]` metres (after Figure 9b: boxes
/// of 1 to 2.5 m spread over the room, clear of the paper's start poses (6, 4) and (13, 5)).
pub const OBSTACLE_BOXES_M: &[[f64; 4]] = &[
    [2.5, 9.0, 4.5, 11.0],
    [3.0, 2.5, 4.2, 3.7],
    [8.0, 6.5, 10.5, 8.0],
    [7.0, 11.5, 8.2, 14.0],
    [11.5, 1.5, 13.0, 3.2],
    [15.0, 9.5, 17.0, 11.5],
    [16.0, 3.0, 18.0, 4.2],
    [12.0, 11.0, 13.2, 12.2],
];

/// Names of the built-in maps.
pub const BUILTIN_MAPS: &[&str] = &["simple", "obstacles"];

/// An empty walled room with interior `width_m x height_m`.
fn walled_room(width_m: f64, height_m: f64, resolution_m: f64) -> GridPainter {
    let t = WALL_THICKNESS_M;
    let mut painter = GridPainter::new(width_m + 2.0 * t, height_m + 2.0 * t, resolution_m, [-t, -t]);
    painter.fill_rect_m(-t, -t, width_m + t, 0.0);
    painter.fill_rect_m(-t, height_m, width_m + t, height_m + t);
    painter.fill_rect_m(-t, -t, 0.0, height_m + t);
    painter.fill_rect_m(width_m, -t, width_m + t, height_m + t);
    painter
}

/// The built-in map `name` (`simple` or `obstacles`) at `resolution_m`.
pub fn builtin(name: &str, resolution_m: f64) -> Option<Result<GroundTruth, GridError>> {
    let mut room = walled_room(PAPER_ROOM_WIDTH_M, PAPER_ROOM_HEIGHT_M, resolution_m);
    match name {
        "simple" => {}
        "obstacles" => {
            for b in OBSTACLE_BOXES_M {
                room.fill_rect_m(b[0], b[1], b[2], b[3]);
            }
        }
        _ => return None,
    }
    Some(room.build(name))
}

/// Largest number of box placements tried per map.
const BOX_ATTEMPTS_MAX: u32 = 400;

/// An axis-aligned rectangle in room metres.
#[derive(Debug, Clone, Copy)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn inflated(&self, by: f64) -> Rect {
        Rect { x0: self.x0 - by, y0: self.y0 - by, x1: self.x1 + by, y1: self.y1 + by }
    }
    fn intersects(&self, other: &Rect) -> bool {
        self.x0 < other.x1 && other.x0 < self.x1 && self.y0 < other.y1 && other.y0 < self.y1
    }
}

/// A procedural room drawn from `seed`: size, up to `interior_walls_max` walls spanning the room
/// (one vertical, one horizontal, with a door in every segment between crossings, so all rooms
/// connect), and boxes kept `clearance_m` from walls and each other until `obstacle_density` of
/// the floor is covered. Deterministic in `(config, resolution_m, seed)`.
pub fn procedural(config: &ProceduralConfig, resolution_m: f64, seed: u64) -> Result<GroundTruth, GridError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let snap = |v: f64| (v / resolution_m).round() * resolution_m;
    let width_m = snap(rng.random_range(config.width_min_m..=config.width_max_m));
    let height_m = snap(rng.random_range(config.height_min_m..=config.height_max_m));
    let mut room = walled_room(width_m, height_m, resolution_m);
    let wall_half = 0.1;
    let door = config.door_width_m;
    let clearance = config.clearance_m;
    let mut blocked: Vec<Rect> = Vec::new();

    // Interior walls: at most one vertical (at x) and one horizontal (at y).
    let walls = rng.random_range(0..=config.interior_walls_max.min(2));
    let vertical_first = rng.random_bool(0.5);
    let mut vertical_x = None;
    let mut horizontal_y = None;
    for k in 0..walls {
        let vertical = (k == 0) == vertical_first;
        let span = if vertical { width_m } else { height_m };
        let at = snap(rng.random_range(0.3 * span..=0.7 * span));
        if vertical {
            vertical_x = Some(at);
        } else {
            horizontal_y = Some(at);
        }
    }
    // Each wall is cut into segments by the crossing wall; every segment gets a door.
    let mut paint_wall = |rng: &mut ChaCha8Rng, vertical: bool, at: f64, crossing: Option<f64>| {
        let length = if vertical { height_m } else { width_m };
        let mut segments = vec![(0.0, length)];
        if let Some(c) = crossing {
            segments = vec![(0.0, c - wall_half), (c + wall_half, length)];
        }
        for (s0, s1) in segments {
            let low = s0 + clearance;
            let high = (s1 - clearance - door).max(low);
            let d0 = snap(rng.random_range(low..=high));
            let d1 = d0 + door;
            for (p0, p1) in [(s0, d0), (d1, s1)] {
                if p1 <= p0 {
                    continue;
                }
                let r = if vertical {
                    Rect { x0: at - wall_half, y0: p0, x1: at + wall_half, y1: p1 }
                } else {
                    Rect { x0: p0, y0: at - wall_half, x1: p1, y1: at + wall_half }
                };
                room.fill_rect_m(r.x0, r.y0, r.x1, r.y1);
            }
            // Keep boxes out of the door and away from the whole wall line.
            let whole = if vertical {
                Rect { x0: at - wall_half, y0: s0, x1: at + wall_half, y1: s1 }
            } else {
                Rect { x0: s0, y0: at - wall_half, x1: s1, y1: at + wall_half }
            };
            blocked.push(whole);
        }
    };
    if let Some(x) = vertical_x {
        paint_wall(&mut rng, true, x, horizontal_y);
    }
    if let Some(y) = horizontal_y {
        paint_wall(&mut rng, false, y, vertical_x);
    }

    // Boxes, clear of the outer walls, the interior walls and each other.
    let target_area = config.obstacle_density * width_m * height_m;
    let mut area = 0.0;
    let mut boxes: Vec<Rect> = Vec::new();
    for _ in 0..BOX_ATTEMPTS_MAX {
        if area >= target_area {
            break;
        }
        let w = snap(rng.random_range(config.obstacle_side_min_m..=config.obstacle_side_max_m));
        let h = snap(rng.random_range(config.obstacle_side_min_m..=config.obstacle_side_max_m));
        let x_high = width_m - clearance - w;
        let y_high = height_m - clearance - h;
        if x_high <= clearance || y_high <= clearance {
            continue;
        }
        let x0 = snap(rng.random_range(clearance..x_high));
        let y0 = snap(rng.random_range(clearance..y_high));
        let candidate = Rect { x0, y0, x1: x0 + w, y1: y0 + h };
        let grown = candidate.inflated(clearance);
        if boxes.iter().chain(blocked.iter()).any(|b| b.intersects(&grown)) {
            continue;
        }
        boxes.push(candidate);
        area += w * h;
    }
    for b in &boxes {
        room.fill_rect_m(b.x0, b.y0, b.x1, b.y1);
    }
    room.build(format!("procedural-{seed}"))
}
