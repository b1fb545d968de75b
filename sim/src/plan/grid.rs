//! The coarse planning grid: its full rebuild from the occupancy map, the incremental update
//! from one scan's cells, and the cells an episode closes or blacklists.

use super::{Planner, ORTHOGONAL};
use crate::occupancy::{CellClass, OccupancyMap};

impl Planner {
    /// Rebuilds the coarse grid from `map` (one pass over its cells). Keeps the blacklist.
    pub fn update(&mut self, map: &OccupancyMap) {
        debug_assert!(map.width() == self.fine_width && map.height() == self.fine_height);
        self.grid_changed = true;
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
        let (f, fw) = (self.factor, self.fine_width);
        self.dirty_cells.clear();
        // Every coarse cell at most once: room for all, so no later update allocates.
        self.dirty_cells.reserve(self.len());
        self.dirty_xy.reserve(self.len());
        self.dirty_xy.clear();
        for &cell in cells {
            // The fine row by a multiplication, put right where the float rounding is off.
            let cell = cell as usize;
            let mut fy = (cell as f64 * self.fine_width_inverse) as usize;
            if fy * fw > cell {
                fy -= 1;
            } else if (fy + 1) * fw <= cell {
                fy += 1;
            }
            let fx = cell - fy * fw;
            debug_assert_eq!((fx, fy), (cell % fw, cell / fw));
            let (cx, cy) = (self.coarse_column[fx], self.coarse_row[fy]);
            let c = cy as usize * self.width + cx as usize;
            if !self.dirty[c] {
                self.dirty[c] = true;
                self.dirty_cells.push(c as u32);
                self.dirty_xy.push((cx, cy));
            }
        }
        // Only a change of `occupied` moves traversability: keep those cells in the list.
        let mut changed = 0;
        for i in 0..self.dirty_cells.len() {
            let c = self.dirty_cells[i] as usize;
            let (cx, cy) = self.dirty_xy[i];
            let (cx, cy) = (cx as usize, cy as usize);
            self.dirty[c] = false;
            let (mut occupied, mut unknown) = (false, 0u8);
            for fy in cy * f..((cy + 1) * f).min(self.fine_height) {
                let base = fy * fw;
                for fx in cx * f..((cx + 1) * f).min(fw) {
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
                self.dirty_xy[changed] = self.dirty_xy[i];
                changed += 1;
            }
            self.unknown[c] = unknown;
        }
        self.dirty_cells.truncate(changed);
        self.dirty_xy.truncate(changed);
        let (w, h) = (self.width as i64, self.height as i64);
        // The last search's passable cells change with a traversable cell, or with an occupied
        // one in its start's escape area.
        let (sx, sy) = ((self.start % self.width) as i64, (self.start / self.width) as i64);
        for i in 0..self.dirty_xy.len() {
            let (cx, cy) = (self.dirty_xy[i].0 as i64, self.dirty_xy[i].1 as i64);
            self.grid_changed |= (cx - sx).abs() <= super::ESCAPE_RADIUS && (cy - sy).abs() <= super::ESCAPE_RADIUS;
            for y in (cy - 1).max(0)..=(cy + 1).min(h - 1) {
                for x in (cx - 1).max(0)..=(cx + 1).min(w - 1) {
                    let blocked = x == 0
                        || y == 0
                        || x + 1 == w
                        || y + 1 == h
                        || (-1..=1).any(|dy| (-1..=1).any(|dx| self.occupied[((y + dy) * w + x + dx) as usize]));
                    let n = (y * w + x) as usize;
                    let traversable = !blocked && !self.closed[n];
                    self.grid_changed |= self.traversable[n] != traversable;
                    self.traversable[n] = traversable;
                }
            }
        }
    }

    /// Forgets the blacklist and the closed cells (a new episode).
    pub fn clear_blacklist(&mut self) {
        self.blacklisted.fill(false);
        self.closed.fill(false);
        self.dropped = false;
        self.grid_changed = true;
    }

    /// For a chooser left with no frontier: when this episode dropped or closed cells, forgets
    /// them and updates from `map`, so that it can choose again (true); false when there were none.
    /// A robot wedged beside a box can close every way out.
    pub fn give_back_dropped(&mut self, map: &OccupancyMap) -> bool {
        if !self.dropped {
            return false;
        }
        self.clear_blacklist();
        self.update(map);
        true
    }

    /// Closes the first `metres` of `path` beyond its first cell (where the robot stands) for the
    /// rest of the episode: they stop being traversable at the next [`Planner::update`]. For a
    /// passage the robot turned out not to fit through.
    pub fn close_path_ahead(&mut self, path: &[usize], metres: f64) {
        let Some(&first) = path.first() else { return };
        // The distances a full search gives, also after one that stopped early.
        self.settle(first);
        let d0 = self.dist[first];
        for &c in path.iter().skip(1) {
            self.settle(c);
            if (self.dist[c].saturating_sub(d0)) as f64 / ORTHOGONAL as f64 * self.cell_m > metres {
                break;
            }
            self.closed[c] = true;
            self.traversable[c] = false;
            self.grid_changed = true;
            self.dropped = true;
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
        self.dropped = true;
    }
}
