//! ORB-SLAM2's feature grid (`Frame::AssignFeaturesToGrid` / `GetFeaturesInArea`): 64 × 48
//! cells over the undistorted image bounds, for finding the keypoints near a position in a
//! window search.
//!
//! A keypoint goes to cell `(round((x − min_x) · 64 / (max_x − min_x)), round(... · 48 / ...))`
//! and is left out when that cell is outside the grid (ORB-SLAM2's `PosInGrid`). The cells
//! are stored compactly (offsets into one index array).

use super::keypoint::KeyPoint;

/// Grid columns (ORB-SLAM2's `FRAME_GRID_COLS`).
pub const GRID_COLS: usize = 64;
/// Grid rows (ORB-SLAM2's `FRAME_GRID_ROWS`).
pub const GRID_ROWS: usize = 48;

/// The undistorted image bounds the grid spans (ORB-SLAM2's `mnMinX`…`mnMaxY`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridBounds {
    /// Smallest column.
    pub min_x: f32,
    /// Largest column.
    pub max_x: f32,
    /// Smallest row.
    pub min_y: f32,
    /// Largest row.
    pub max_y: f32,
}

impl GridBounds {
    /// The bounds of an undistorted `width × height` image: `[0, width] × [0, height]`.
    pub fn of_image(width: usize, height: usize) -> Self {
        GridBounds {
            min_x: 0.0,
            max_x: width as f32,
            min_y: 0.0,
            max_y: height as f32,
        }
    }

    /// ORB-SLAM2's `ComputeImageBounds` from the undistorted image corners, in the order
    /// top-left, top-right, bottom-left, bottom-right, as `(x, y)`.
    pub fn from_undistorted_corners(corners: [(f32, f32); 4]) -> Self {
        let [tl, tr, bl, br] = corners;
        GridBounds {
            min_x: tl.0.min(bl.0),
            max_x: tr.0.max(br.0),
            min_y: tl.1.min(tr.1),
            max_y: bl.1.max(br.1),
        }
    }
}

/// The keypoints of one frame bucketed into the 64 × 48 grid.
#[derive(Clone, Debug)]
pub struct FeatureGrid {
    bounds: GridBounds,
    inv_cell_width: f32,
    inv_cell_height: f32,
    /// `cell_start[c]..cell_start[c + 1]` indexes `indices` for cell `c = col · ROWS + row`.
    cell_start: Vec<u32>,
    indices: Vec<u32>,
    positions: Vec<(f32, f32, u8)>,
}

impl FeatureGrid {
    /// Buckets `keypoints` (undistorted positions) into the grid over `bounds`.
    pub fn new(bounds: GridBounds, keypoints: &[KeyPoint]) -> Self {
        let width = bounds.max_x - bounds.min_x;
        let height = bounds.max_y - bounds.min_y;
        let inv_cell_width = if width > 0.0 {
            GRID_COLS as f32 / width
        } else {
            0.0
        };
        let inv_cell_height = if height > 0.0 {
            GRID_ROWS as f32 / height
        } else {
            0.0
        };
        let mut grid = FeatureGrid {
            bounds,
            inv_cell_width,
            inv_cell_height,
            cell_start: vec![0; GRID_COLS * GRID_ROWS + 1],
            indices: Vec::with_capacity(keypoints.len()),
            positions: keypoints.iter().map(|k| (k.x, k.y, k.octave)).collect(),
        };
        let cells: Vec<Option<usize>> = keypoints.iter().map(|k| grid.cell_of(k.x, k.y)).collect();
        for &cell in cells.iter().flatten() {
            grid.cell_start[cell + 1] += 1;
        }
        for c in 0..GRID_COLS * GRID_ROWS {
            grid.cell_start[c + 1] += grid.cell_start[c];
        }
        grid.indices
            .resize(grid.cell_start[GRID_COLS * GRID_ROWS] as usize, 0);
        let mut cursor: Vec<u32> = grid.cell_start[..GRID_COLS * GRID_ROWS].to_vec();
        for (i, cell) in cells.iter().enumerate() {
            if let Some(cell) = *cell {
                grid.indices[cursor[cell] as usize] = i as u32;
                cursor[cell] += 1;
            }
        }
        grid
    }

    /// The bounds the grid spans.
    pub fn bounds(&self) -> GridBounds {
        self.bounds
    }

    /// The cell (`col · ROWS + row`) of a position, `None` outside the grid.
    fn cell_of(&self, x: f32, y: f32) -> Option<usize> {
        let col = ((x - self.bounds.min_x) * self.inv_cell_width).round();
        let row = ((y - self.bounds.min_y) * self.inv_cell_height).round();
        let inside =
            (0.0..GRID_COLS as f32).contains(&col) && (0.0..GRID_ROWS as f32).contains(&row);
        inside.then(|| col as usize * GRID_ROWS + row as usize)
    }

    /// The keypoints of the grid's cell `(col, row)`.
    pub fn cell(&self, col: usize, row: usize) -> &[u32] {
        let c = col * GRID_ROWS + row;
        &self.indices[self.cell_start[c] as usize..self.cell_start[c + 1] as usize]
    }

    /// Indices of the keypoints with `|x − kx| < r` and `|y − ky| < r` whose octave is at least
    /// `min_level` and, when given, at most `max_level` (ORB-SLAM2's `GetFeaturesInArea`).
    pub fn features_in_area(
        &self,
        x: f32,
        y: f32,
        r: f32,
        min_level: u8,
        max_level: Option<u8>,
    ) -> Vec<usize> {
        let mut out = Vec::new();
        let b = &self.bounds;
        let min_col = ((x - b.min_x - r) * self.inv_cell_width).floor().max(0.0);
        let max_col = ((x - b.min_x + r) * self.inv_cell_width)
            .ceil()
            .min((GRID_COLS - 1) as f32);
        let min_row = ((y - b.min_y - r) * self.inv_cell_height).floor().max(0.0);
        let max_row = ((y - b.min_y + r) * self.inv_cell_height)
            .ceil()
            .min((GRID_ROWS - 1) as f32);
        if min_col >= GRID_COLS as f32
            || max_col < 0.0
            || min_row >= GRID_ROWS as f32
            || max_row < 0.0
            || !(min_col <= max_col && min_row <= max_row)
        {
            return out;
        }
        let check_levels = min_level > 0 || max_level.is_some();
        for col in min_col as usize..=max_col as usize {
            for row in min_row as usize..=max_row as usize {
                for &i in self.cell(col, row) {
                    let (kx, ky, octave) = self.positions[i as usize];
                    if check_levels
                        && (octave < min_level || max_level.is_some_and(|max| octave > max))
                    {
                        continue;
                    }
                    if (kx - x).abs() < r && (ky - y).abs() < r {
                        out.push(i as usize);
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keypoint(x: f32, y: f32, octave: u8) -> KeyPoint {
        KeyPoint {
            x,
            y,
            size: 31.0,
            angle: 0.0,
            response: 1.0,
            octave,
        }
    }

    #[test]
    fn area_search_matches_a_linear_scan() {
        let mut keypoints = Vec::new();
        let mut state = 7u32;
        for i in 0..2000 {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let x = (state >> 8) as f32 / (1u32 << 24) as f32 * 660.0 - 10.0;
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let y = (state >> 8) as f32 / (1u32 << 24) as f32 * 480.0;
            keypoints.push(keypoint(x, y, (i % 8) as u8));
        }
        let grid = FeatureGrid::new(GridBounds::of_image(640, 480), &keypoints);
        for &(x, y, r, min_level, max_level) in &[
            (320.0, 240.0, 15.0, 0, None),
            (5.0, 5.0, 40.0, 2, Some(4)),
            (630.0, 470.0, 100.0, 0, Some(0)),
            (100.0, 300.0, 12.0, 1, None),
        ] {
            let mut found = grid.features_in_area(x, y, r, min_level, max_level);
            found.sort_unstable();
            let expected: Vec<usize> = keypoints
                .iter()
                .enumerate()
                .filter(|(_, k)| {
                    let in_grid = grid.cell_of(k.x, k.y).is_some();
                    in_grid
                        && (k.x - x).abs() < r
                        && (k.y - y).abs() < r
                        && k.octave >= min_level
                        && max_level.is_none_or(|m| k.octave <= m)
                })
                .map(|(i, _)| i)
                .collect();
            assert!(!expected.is_empty());
            assert_eq!(found, expected, "area ({x}, {y}) r {r}");
        }
    }

    #[test]
    fn keypoints_outside_the_bounds_are_not_bucketed() {
        let keypoints = [keypoint(-20.0, 10.0, 0), keypoint(700.0, 10.0, 0)];
        let grid = FeatureGrid::new(GridBounds::of_image(640, 480), &keypoints);
        assert!(grid.features_in_area(0.0, 10.0, 1000.0, 0, None).is_empty());
    }
}
