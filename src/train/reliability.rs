//! The reliability of keypoints (the paper's section 3.4): how surely the
//! frozen descriptors match each keypoint of A to its true place in B.
//!
//! The descriptor of each keypoint of A (sampled from A's map) is matched
//! densely against every cell of B's descriptor map with the dual-softmax
//! of the matcher (`P = softmax_rows * softmax_columns` of `20 * cosine`,
//! columns over the keypoints); `R = exp((P - 1) / t_rel)` is sampled
//! bilinearly at the keypoint's ground-truth position in B. The dense match
//! runs at the descriptor map's own 1/4 resolution (the reference upsamples
//! the map to full resolution first, which multiplies the cost by 16 and
//! spreads `P` over 16 interpolated copies of each cell). No graph: the
//! descriptors are frozen in stage 2, `r` is a constant weight.
use candle_core::{Result, Tensor};

use super::correspondences::Grid;
use super::data::DESCRIPTOR_STRIDE;
use super::dual_softmax::DualSoftmax;
use super::losses::{descriptors_at_points, l2_normalize_rows, INVERSE_TEMPERATURE};

/// `t_rel` (the reference's detector-loss temperature).
pub const RELIABILITY_TEMPERATURE: f64 = 0.1;
/// `P` is kept inside `[eps, 1 - eps]`, as the reference.
const PROBABILITY_EPS: f32 = 1e-6;

/// `r` for each keypoint: `points_a` in A's pixels, `targets_b` their
/// ground-truth positions in B's pixels; the maps are `[1, D, h, w]` (raw, not normalised).
pub fn reliability(map_a: &Tensor, map_b: &Tensor, points_a: &[[f32; 2]], targets_b: &[[f32; 2]]) -> Result<Vec<f32>> {
    if points_a.is_empty() {
        return Ok(Vec::new());
    }
    let (_, _, h, w) = map_b.dims4()?;
    let grid = Grid { width: w, height: h, stride: DESCRIPTOR_STRIDE };
    let queries = descriptors_at_points(&map_a.detach(), &clamped_map_points(map_a, points_a)?)?;
    let queries = l2_normalize_rows(&queries)?;
    let cells = l2_normalize_rows(&map_b.detach().squeeze(0)?.flatten_from(1)?.t()?)?;
    let cosines = queries.matmul(&cells.t()?)?.flatten_all()?.to_vec1::<f32>()?;
    let p = DualSoftmax::of_cosines(&cosines, w * h, INVERSE_TEMPERATURE as f32);
    let r_of = |p: f32| ((p.clamp(PROBABILITY_EPS, 1.0 - PROBABILITY_EPS) as f64 - 1.0) / RELIABILITY_TEMPERATURE).exp() as f32;
    Ok(targets_b
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let [x, y] = grid.to_map([t[0] as f64, t[1] as f64]);
            bilinear_taps(x, y, w, h).map(|(cell, weight)| weight * r_of(p.at(i, cell))).sum()
        })
        .collect())
}

/// The keypoints in A's map coordinates, moved onto the map where they lie
/// in the half cell outside the outermost cell centres.
fn clamped_map_points(map: &Tensor, points: &[[f32; 2]]) -> Result<Vec<[f64; 2]>> {
    let (_, _, h, w) = map.dims4()?;
    let grid = Grid { width: w, height: h, stride: DESCRIPTOR_STRIDE };
    Ok(points
        .iter()
        .map(|p| {
            let [x, y] = grid.to_map([p[0] as f64, p[1] as f64]);
            [x.clamp(0.0, (w - 1) as f64), y.clamp(0.0, (h - 1) as f64)]
        })
        .collect())
}

/// The four bilinear taps `(cell, weight)` of a map point; taps outside the map are dropped (weight zero).
fn bilinear_taps(x: f64, y: f64, w: usize, h: usize) -> impl Iterator<Item = (usize, f32)> {
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    [(0.0, 0.0, (1.0 - tx) * (1.0 - ty)), (1.0, 0.0, tx * (1.0 - ty)), (0.0, 1.0, (1.0 - tx) * ty), (1.0, 1.0, tx * ty)]
        .into_iter()
        .filter_map(move |(dx, dy, weight)| {
            let (cx, cy) = (x0 + dx, y0 + dy);
            let inside = cx >= 0.0 && cy >= 0.0 && cx < w as f64 && cy < h as f64;
            inside.then(|| (cy as usize * w + cx as usize, weight as f32))
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// B's map: two cells (an 8 x 4 image), descriptors (1, 0) and (0, 1); A's: one cell (0.6, 0.8).
    fn maps() -> (Tensor, Tensor) {
        let dev = Device::Cpu;
        let b = Tensor::new(&[[[[1f32, 0.0]], [[0.0, 1.0]]]], &dev).unwrap();
        let a = Tensor::new(&[[[[0.6f32]], [[0.8]]]], &dev).unwrap();
        (a, b)
    }

    #[test]
    fn one_keypoint_by_hand() {
        let (a, b) = maps();
        // Logits 12 and 16; one query, so the column softmax is 1.
        let p1 = 1.0 / (1.0 + (-4f64).exp());
        let r = |p: f64| ((p - 1.0) / 0.1).exp();
        // Cell centres are at pixels 1.5 and 5.5; pixel 3.5 is halfway.
        let want = [r(1.0 - p1), r(p1), 0.5 * (r(1.0 - p1) + r(p1))];
        for (target, w) in [[1.5, 1.5], [5.5, 1.5], [3.5, 1.5]].into_iter().zip(want) {
            let got = reliability(&a, &b, &[[1.5, 1.5]], &[target]).unwrap();
            assert!((got[0] as f64 - w).abs() < 1e-5, "at {target:?}: {got:?} vs {w}");
        }
        assert!((want[1] - 0.835_38).abs() < 1e-5);
    }

    #[test]
    fn the_columns_share_a_cell_between_keypoints() {
        let (a, b) = maps();
        // Two identical queries: the column softmax halves each one's P at cell 1.
        let p1 = 1.0 / (1.0 + (-4f64).exp());
        let got = reliability(&a, &b, &[[1.5, 1.5]; 2], &[[5.5, 1.5]; 2]).unwrap();
        let want = ((p1 * 0.5 - 1.0) / 0.1).exp();
        assert!(got.iter().all(|g| (*g as f64 - want).abs() < 1e-6), "{got:?} vs {want}");
    }
}
