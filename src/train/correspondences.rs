//! Ground truth at the descriptor map's resolution (stride 4): which cell of
//! B each cell of A corresponds to (the paper's `m_gt / k`), and which cells
//! are matchable at all (their correspondence lands inside the other image).
//!
//! Map convention (align_corners=False, as the descriptor map is built): cell
//! `(i, j)` is centred on pixel `(stride * j + (stride - 1) / 2, ...)`.
use super::homography::Homography;

/// Size of a descriptor map and its stride in image pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
}

impl Grid {
    /// The grid of a `width x height` image at `stride`.
    pub fn of_image((width, height): (usize, usize), stride: usize) -> Self {
        Self { width: width / stride, height: height / stride, stride }
    }

    fn offset(&self) -> f64 {
        (self.stride as f64 - 1.0) / 2.0
    }

    /// Image pixel at the centre of cell `index` (row-major).
    pub fn cell_centre(&self, index: usize) -> [f64; 2] {
        let s = self.stride as f64;
        [(index % self.width) as f64 * s + self.offset(), (index / self.width) as f64 * s + self.offset()]
    }

    /// Map coordinates of an image pixel.
    pub fn to_map(&self, [x, y]: [f64; 2]) -> [f64; 2] {
        let s = self.stride as f64;
        [(x - self.offset()) / s, (y - self.offset()) / s]
    }

    /// Whether map coordinates lie where all four bilinear taps exist.
    pub fn contains(&self, [x, y]: [f64; 2]) -> bool {
        x >= 0.0 && y >= 0.0 && x <= (self.width - 1) as f64 && y <= (self.height - 1) as f64
    }

    pub fn cells(&self) -> usize {
        self.width * self.height
    }
}

/// One ground-truth correspondence: a cell of A and the map point of B it lands on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellMatch {
    pub cell_a: usize,
    pub point_b: [f64; 2],
}

/// Every cell of `grid_a` whose centre `h` maps inside `grid_b`.
pub fn cell_matches(h: &Homography, grid_a: &Grid, grid_b: &Grid) -> Vec<CellMatch> {
    (0..grid_a.cells())
        .filter_map(|cell_a| {
            let q = h.apply(grid_a.cell_centre(cell_a))?;
            let point_b = grid_b.to_map(q);
            grid_b.contains(point_b).then_some(CellMatch { cell_a, point_b })
        })
        .collect()
}

/// The matchability ground truth of `grid_a`: 1 where the cell's
/// correspondence (by `h`) lands inside `grid_b`, else 0.
pub fn matchability(h: &Homography, grid_a: &Grid, grid_b: &Grid) -> Vec<f32> {
    let mut m = vec![0f32; grid_a.cells()];
    for c in cell_matches(h, grid_a, grid_b) {
        m[c.cell_a] = 1.0;
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_centres_and_map_coordinates_agree() {
        let g = Grid::of_image((64, 32), 4);
        assert_eq!((g.width, g.height), (16, 8));
        assert_eq!(g.cell_centre(17), [5.5, 5.5]);
        assert_eq!(g.to_map([5.5, 5.5]), [1.0, 1.0]);
    }

    #[test]
    fn a_shift_by_one_cell_matches_the_neighbour_and_loses_a_column() {
        let g = Grid::of_image((32, 32), 4);
        let matches = cell_matches(&Homography::translation(4.0, 0.0), &g, &g);
        assert_eq!(matches.len(), 7 * 8);
        assert!(matches.iter().all(|m| m.point_b == [(m.cell_a % 8) as f64 + 1.0, (m.cell_a / 8) as f64]));
        let m = matchability(&Homography::translation(4.0, 0.0), &g, &g);
        assert_eq!(m[7], 0.0);
        assert_eq!(m[6], 1.0);
    }
}
