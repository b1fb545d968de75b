//! Pictures as the paper's Figure 10: the occupancy map the robot built (unknown grey, free
//! white, occupied black), the ground truth's unseen obstacle edges outlined in blue, the robot's path in
//! black, the start in green and the end in red. Encoding is pure (`render_png` returns bytes).

use crate::grid::GroundTruth;
use crate::occupancy::OccupancyMap;
use crate::robot::Pose;

/// An RGB raster.
struct Canvas {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Self {
        Self { width, height, rgb: vec![255; width * height * 3] }
    }
    fn put(&mut self, x: i64, y: i64, color: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.rgb[i..i + 3].copy_from_slice(&color);
        }
    }
    fn disk(&mut self, cx: f64, cy: f64, r: f64, color: [u8; 3]) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    self.put(cx as i64 + dx, cy as i64 + dy, color);
                }
            }
        }
    }
    /// A line of `thickness` pixels (Bresenham with a square pen).
    fn line(&mut self, a: (f64, f64), b: (f64, f64), thickness: i64, color: [u8; 3]) {
        let (mut x0, mut y0, x1, y1) = (a.0 as i64, a.1 as i64, b.0 as i64, b.1 as i64);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        let half = thickness / 2;
        for _ in 0..=(dx - dy + 1) {
            for py in -half..=half {
                for px in -half..=half {
                    self.put(x0 + px, y0 + py, color);
                }
            }
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }
}

/// Colours of the picture.
pub const UNKNOWN_RGB: [u8; 3] = [160, 160, 160];
/// Cells seen free.
pub const FREE_RGB: [u8; 3] = [255, 255, 255];
/// Cells seen occupied.
pub const OCCUPIED_RGB: [u8; 3] = [40, 40, 40];
/// Outline of the ground truth's obstacles.
pub const TRUTH_RGB: [u8; 3] = [30, 90, 220];
/// The path.
pub const PATH_RGB: [u8; 3] = [0, 0, 0];
/// The start marker.
pub const START_RGB: [u8; 3] = [20, 170, 60];
/// The end marker.
pub const END_RGB: [u8; 3] = [220, 30, 30];

/// Renders the map with `pixels_per_cell` pixels per cell. `occupancy` may be `None` to draw
/// the ground truth alone (free white, obstacles black).
pub fn render_png(
    truth: &GroundTruth,
    occupancy: Option<&OccupancyMap>,
    path: &[Pose],
    pixels_per_cell: usize,
) -> Vec<u8> {
    let s = pixels_per_cell.max(1);
    let (w, h) = (truth.width(), truth.height());
    let mut canvas = Canvas::new(w * s, h * s);
    for iy in 0..h {
        for ix in 0..w {
            let index = truth.index(ix, iy);
            let color = match occupancy {
                None => {
                    if truth.is_occupied(index) {
                        OCCUPIED_RGB
                    } else {
                        FREE_RGB
                    }
                }
                Some(map) if !map.is_observed(index) => UNKNOWN_RGB,
                Some(map) => {
                    let p = map.probability(index);
                    if p > 0.5 {
                        OCCUPIED_RGB
                    } else {
                        FREE_RGB
                    }
                }
            };
            // Ground-truth obstacle edges: an occupied cell with a free 4-neighbour.
            let edge = truth.is_occupied(index)
                && [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .any(|(dx, dy)| !truth.is_occupied_at(ix as i64 + dx, iy as i64 + dy));
            let row0 = (h - 1 - iy) * s; // image rows grow downwards
            for py in 0..s {
                for px in 0..s {
                    let border = px == 0 || py == 0 || px == s - 1 || py == s - 1;
                    // Outline the true obstacles the robot has not seen yet.
                    let unseen = occupancy.is_some_and(|m| !m.is_observed(index));
                    let c = if edge && unseen && (border || s < 3) { TRUTH_RGB } else { color };
                    canvas.put((ix * s + px) as i64, (row0 + py) as i64, c);
                }
            }
        }
    }
    let origin = truth.origin_m();
    let to_px = |p: &Pose| {
        let g = (p.translation.vector - origin) / truth.resolution_m() * s as f64;
        (g.x, (h * s) as f64 - g.y)
    };
    let pen = (s as i64 / 2).max(1);
    for pair in path.windows(2) {
        canvas.line(to_px(&pair[0]), to_px(&pair[1]), pen, PATH_RGB);
    }
    let marker = (2.0 * s as f64).max(3.0);
    if let Some(first) = path.first() {
        let (x, y) = to_px(first);
        canvas.disk(x, y, marker, START_RGB);
    }
    if let Some(last) = path.last().filter(|_| path.len() > 1) {
        let (x, y) = to_px(last);
        canvas.disk(x, y, marker, END_RGB);
    }
    encode_png(canvas.width, canvas.height, &canvas.rgb)
}

/// Encodes an RGB8 raster as PNG bytes.
pub fn encode_png(width: usize, height: usize, rgb: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().expect("writing to a Vec cannot fail");
        writer.write_image_data(rgb).expect("raster size matches the header");
    }
    bytes
}
