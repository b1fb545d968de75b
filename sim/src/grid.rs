//! The ground truth: a binary occupancy grid with its geometry, and the 4-connected components of
//! its free cells (coverage counts the free cells reachable from the start).
//!
//! Cell `(ix, iy)` covers `[origin.x + ix * res, origin.x + (ix + 1) * res) x [origin.y + iy * res, ..)`;
//! row 0 is at the bottom (y grows upwards), unlike image rows.

use nalgebra::{Point2, Vector2};

/// Errors building a ground truth from raw cells.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GridError {
    /// Width or height is zero or too large.
    #[error("map `{name}`: size {width} x {height} cells is outside 1..={max} per side")]
    Size { name: String, width: usize, height: usize, max: usize },
    /// The cell vector does not match the size.
    #[error("map `{name}`: {got} cells given for a {width} x {height} grid ({expected} expected)")]
    CellCount { name: String, width: usize, height: usize, expected: usize, got: usize },
    /// The resolution is not a positive finite number.
    #[error("map `{name}`: resolution must be a positive number of metres, got {resolution_m}")]
    Resolution { name: String, resolution_m: f64 },
    /// The origin is not finite.
    #[error("map `{name}`: origin must be finite, got {origin:?}")]
    Origin { name: String, origin: [f64; 2] },
    /// Every cell is occupied.
    #[error("map `{name}`: has no free cell")]
    NoFreeCell { name: String },
    /// Resampling to another cell size cannot give a usable grid.
    #[error("map `{name}`: resampling from {from_m} m to {to_m} m cells {reason}")]
    Resample { name: String, from_m: f64, to_m: f64, reason: String },
}

/// Largest side of a grid, in cells.
pub const GRID_SIDE_MAX: usize = 8192;

/// Label of an occupied cell in [`GroundTruth::component`].
pub const OCCUPIED_COMPONENT: u32 = u32::MAX;

/// A binary ground-truth occupancy grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    name: String,
    width: usize,
    height: usize,
    resolution_m: f64,
    inverse_resolution: f64,
    origin_m: Vector2<f64>,
    /// 1 = occupied, 0 = free; row-major from the bottom row.
    occupied: Vec<u8>,
    /// 4-connected free component of each cell, or [`OCCUPIED_COMPONENT`].
    component: Vec<u32>,
    /// Cell count of each component.
    component_cells: Vec<u32>,
    /// Label of the component with the most cells.
    largest_component: u32,
}

impl GroundTruth {
    /// Builds a grid from `occupied` (row-major, row 0 at the bottom).
    pub fn new(
        name: impl Into<String>,
        width: usize,
        height: usize,
        resolution_m: f64,
        origin_m: [f64; 2],
        occupied: Vec<bool>,
    ) -> Result<Self, GridError> {
        let name = name.into();
        if width == 0 || height == 0 || width > GRID_SIDE_MAX || height > GRID_SIDE_MAX {
            return Err(GridError::Size { name, width, height, max: GRID_SIDE_MAX });
        }
        if occupied.len() != width * height {
            return Err(GridError::CellCount { name, width, height, expected: width * height, got: occupied.len() });
        }
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(GridError::Resolution { name, resolution_m });
        }
        if !origin_m.iter().all(|v| v.is_finite()) {
            return Err(GridError::Origin { name, origin: origin_m });
        }
        if occupied.iter().all(|&o| o) {
            return Err(GridError::NoFreeCell { name });
        }
        let occupied: Vec<u8> = occupied.into_iter().map(u8::from).collect();
        let (component, component_cells) = label_components(width, height, &occupied);
        let largest_component = (0..component_cells.len() as u32)
            .max_by_key(|&c| (component_cells[c as usize], std::cmp::Reverse(c)))
            .expect("at least one free cell");
        Ok(Self {
            name,
            width,
            height,
            resolution_m,
            inverse_resolution: 1.0 / resolution_m,
            origin_m: Vector2::new(origin_m[0], origin_m[1]),
            occupied,
            component,
            component_cells,
            largest_component,
        })
    }

    /// The map's name (built-in name, file path or procedural seed).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Width in cells.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height in cells.
    pub fn height(&self) -> usize {
        self.height
    }
    /// Cell side, metres.
    pub fn resolution_m(&self) -> f64 {
        self.resolution_m
    }
    /// Cells per metre (1 / resolution), for multiplying instead of dividing on hot paths.
    #[inline]
    pub fn inverse_resolution(&self) -> f64 {
        self.inverse_resolution
    }
    /// World position of the grid's lower-left corner, metres.
    pub fn origin_m(&self) -> Vector2<f64> {
        self.origin_m
    }
    /// Number of cells.
    pub fn cell_count(&self) -> usize {
        self.occupied.len()
    }
    /// Row-major index of cell `(ix, iy)`.
    #[inline]
    pub fn index(&self, ix: usize, iy: usize) -> usize {
        debug_assert!(ix < self.width && iy < self.height);
        iy * self.width + ix
    }
    /// Whether cell `index` is occupied.
    #[inline]
    pub fn is_occupied(&self, index: usize) -> bool {
        self.occupied[index] != 0
    }
    /// Occupancy of every cell (1 = occupied), row-major from the bottom row.
    pub fn occupied_cells(&self) -> &[u8] {
        &self.occupied
    }
    /// Whether the cell at integer coordinates is occupied; outside the grid counts as occupied.
    #[inline]
    pub fn is_occupied_at(&self, ix: i64, iy: i64) -> bool {
        if ix < 0 || iy < 0 || ix >= self.width as i64 || iy >= self.height as i64 {
            return true;
        }
        self.occupied[iy as usize * self.width + ix as usize] != 0
    }
    /// The cell containing a world point, if inside the grid.
    pub fn cell_of(&self, point: &Point2<f64>) -> Option<(usize, usize)> {
        let g = (point.coords - self.origin_m) * self.inverse_resolution;
        // Compare before converting: also rejects NaN. `floor` is a libm call on baseline x86-64.
        if !(g.x >= 0.0 && g.y >= 0.0 && g.x < self.width as f64 && g.y < self.height as f64) {
            return None;
        }
        Some((g.x as usize, g.y as usize))
    }
    /// World position of the centre of cell `(ix, iy)`.
    pub fn cell_center(&self, ix: usize, iy: usize) -> Point2<f64> {
        Point2::from(self.origin_m + Vector2::new(ix as f64 + 0.5, iy as f64 + 0.5) * self.resolution_m)
    }
    /// World extent of the grid: (lower-left, upper-right) corners, metres.
    pub fn bounds_m(&self) -> (Point2<f64>, Point2<f64>) {
        let low = Point2::from(self.origin_m);
        let high = low + Vector2::new(self.width as f64, self.height as f64) * self.resolution_m;
        (low, high)
    }
    /// Free component of cell `index`, or [`OCCUPIED_COMPONENT`].
    #[inline]
    pub fn component(&self, index: usize) -> u32 {
        self.component[index]
    }
    /// Number of free cells in component `label`.
    pub fn component_cells(&self, label: u32) -> u32 {
        self.component_cells[label as usize]
    }
    /// The free component with the most cells.
    pub fn largest_component(&self) -> u32 {
        self.largest_component
    }
    /// Number of free cells.
    pub fn free_cell_count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o == 0).count()
    }

    /// The same map on cells of `resolution_m`, keeping the origin and the name. A new cell is
    /// occupied when any cell of `self` it overlaps (by more than a millionth of a cell) is
    /// occupied, or when it reaches past `self`'s grid: going coarser a one-cell wall stays
    /// closed and free space shrinks by less than a new cell along its border; going finer by a
    /// whole factor each cell is copied onto its sub-cells. The new grid covers `self`'s extent
    /// (rounded up to whole new cells). Errors when the grid would be empty, larger than
    /// [`GRID_SIDE_MAX`] per side, or without a free cell.
    pub fn resampled(&self, resolution_m: f64) -> Result<GroundTruth, GridError> {
        let fail = |reason: String| GridError::Resample {
            name: self.name.clone(),
            from_m: self.resolution_m,
            to_m: resolution_m,
            reason,
        };
        if !(resolution_m.is_finite() && resolution_m > 0.0) {
            return Err(GridError::Resolution { name: self.name.clone(), resolution_m });
        }
        // Old cells per new cell; the tolerance keeps exact ratios (0.1 / 0.05) from touching a
        // neighbour through rounding.
        let ratio = resolution_m / self.resolution_m;
        const TOLERANCE: f64 = 1e-6;
        let side = |cells: usize| -> f64 { (cells as f64 / ratio - TOLERANCE).ceil().max(0.0) };
        let (width, height) = (side(self.width), side(self.height));
        if width < 1.0 || height < 1.0 {
            return Err(fail(format!("gives an empty grid ({width} x {height} cells)")));
        }
        if width > GRID_SIDE_MAX as f64 || height > GRID_SIDE_MAX as f64 {
            return Err(fail(format!("gives {width} x {height} cells, more than {GRID_SIDE_MAX} per side")));
        }
        let (width, height) = (width as usize, height as usize);
        // The old cells [first, end) under new cell k; `end` may pass the old grid (occupied).
        let spans = |count: usize| -> Vec<(usize, usize)> {
            (0..count)
                .map(|k| {
                    let first = (k as f64 * ratio + TOLERANCE).floor() as usize;
                    let end = ((k + 1) as f64 * ratio - TOLERANCE).ceil() as usize;
                    (first, end.max(first + 1))
                })
                .collect()
        };
        let (xs, ys) = (spans(width), spans(height));
        let mut occupied = vec![false; width * height];
        for (iy, &(y0, y1)) in ys.iter().enumerate() {
            for (ix, &(x0, x1)) in xs.iter().enumerate() {
                occupied[iy * width + ix] = x1 > self.width
                    || y1 > self.height
                    || (y0..y1)
                        .any(|y| self.occupied[y * self.width + x0..y * self.width + x1].iter().any(|&o| o != 0));
            }
        }
        if occupied.iter().all(|&o| o) {
            return Err(fail("leaves no free cell".into()));
        }
        GroundTruth::new(self.name.clone(), width, height, resolution_m, [self.origin_m.x, self.origin_m.y], occupied)
    }
}

/// 4-connected labelling of free cells by flood fill (bounded by the cell count).
fn label_components(width: usize, height: usize, occupied: &[u8]) -> (Vec<u32>, Vec<u32>) {
    let mut component = vec![OCCUPIED_COMPONENT; occupied.len()];
    let mut cells = Vec::new();
    let mut stack = Vec::with_capacity(occupied.len());
    for seed in 0..occupied.len() {
        if occupied[seed] != 0 || component[seed] != OCCUPIED_COMPONENT {
            continue;
        }
        let label = cells.len() as u32;
        let mut count = 0u32;
        component[seed] = label;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            count += 1;
            let (x, y) = (i % width, i / width);
            let mut visit = |j: usize| {
                if occupied[j] == 0 && component[j] == OCCUPIED_COMPONENT {
                    component[j] = label;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < width {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - width);
            }
            if y + 1 < height {
                visit(i + width);
            }
        }
        cells.push(count);
    }
    (component, cells)
}

/// Builds a grid by painting axis-aligned rectangles (world metres) as occupied.
#[derive(Debug, Clone)]
pub struct GridPainter {
    width: usize,
    height: usize,
    resolution_m: f64,
    origin_m: [f64; 2],
    occupied: Vec<bool>,
}

impl GridPainter {
    /// An all-free grid covering `[origin, origin + size)` metres.
    pub fn new(width_m: f64, height_m: f64, resolution_m: f64, origin_m: [f64; 2]) -> Self {
        let width = (width_m / resolution_m).round().max(1.0) as usize;
        let height = (height_m / resolution_m).round().max(1.0) as usize;
        Self { width, height, resolution_m, origin_m, occupied: vec![false; width * height] }
    }

    /// Marks every cell whose centre lies in `[x0, x1] x [y0, y1]` (metres) as occupied.
    pub fn fill_rect_m(&mut self, x0: f64, y0: f64, x1: f64, y1: f64) {
        let to_cell = |v: f64, o: f64| (v - o) / self.resolution_m - 0.5;
        let ix0 = to_cell(x0, self.origin_m[0]).ceil().max(0.0) as usize;
        let iy0 = to_cell(y0, self.origin_m[1]).ceil().max(0.0) as usize;
        let ix1 = to_cell(x1, self.origin_m[0]).floor();
        let iy1 = to_cell(y1, self.origin_m[1]).floor();
        if ix1 < 0.0 || iy1 < 0.0 {
            return;
        }
        let ix1 = (ix1 as usize).min(self.width - 1);
        let iy1 = (iy1 as usize).min(self.height - 1);
        for iy in iy0..=iy1 {
            for ix in ix0..=ix1 {
                self.occupied[iy * self.width + ix] = true;
            }
        }
    }

    /// Finishes the grid.
    pub fn build(self, name: impl Into<String>) -> Result<GroundTruth, GridError> {
        GroundTruth::new(name, self.width, self.height, self.resolution_m, self.origin_m, self.occupied)
    }
}
