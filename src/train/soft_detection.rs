//! DKD (ALIKE's differentiable keypoint detection) on a score map with its
//! graph, for stage-2 training. The peaks are found as at inference (NMS on
//! the detached map, border removal, top-k: [`crate::model::dkd`]); the
//! sub-pixel offset is the soft-argmax of the `(2r+1)^2` window around each
//! peak, built from candle ops so that the gradient reaches the score map.
//! The window's score dispersity (the softmax-weighted squared distance to
//! the soft-argmax) is what the dispersity peak loss minimises.
use candle_core::{Result, Tensor};

use super::score_sampling::points_tensor;
use crate::model::dkd::{remove_border, simple_nms, top_k, Dkd, ScoreMap};

/// DKD as stage 2 uses it (the paper: window 5, top 500).
pub const TRAINING_DKD: Dkd = Dkd { radius: 2, top_k: 500, temperature: 0.1 };

/// Keypoints of one score map, differentiable in the map.
#[derive(Debug, Clone)]
pub struct SoftDetections {
    /// `[M, 2]` `(x, y)` pixels: the peak plus the soft-argmax offset.
    pub positions: Tensor,
    /// `[M]` dispersity of each window, in units of the radius squared.
    pub dispersity: Tensor,
}

/// The peaks of a `[1, 1, H, W]` map (flat indices, largest first): local
/// maxima after NMS, at least `radius + 1` pixels from the border, at most `top_k`.
pub fn peaks(map: &Tensor, dkd: &Dkd) -> Result<Vec<usize>> {
    let (_, _, height, width) = map.dims4()?;
    let values = map.detach().flatten_all()?.to_vec1::<f32>()?;
    let mut nms = simple_nms(&ScoreMap { values, height, width }, dkd.radius);
    remove_border(&mut nms, width, height, dkd.radius);
    // Suppressed and border cells are zero: not peaks, even when fewer than top_k remain.
    Ok(top_k(&nms, dkd.top_k).into_iter().filter(|&i| nms[i] > 0.0).collect())
}

/// The window offsets `(dx, dy)`, row-major (dy outer), as `[(2r+1)^2, 2]`.
fn window_offsets(radius: usize) -> Vec<[f32; 2]> {
    let r = radius as i64;
    (-r..=r).flat_map(|dy| (-r..=r).map(move |dx| [dx as f32, dy as f32])).collect()
}

/// Soft-argmax keypoints and dispersities at `peaks` (from [`peaks`]; their
/// windows lie inside the map).
pub fn soft_detect_at(map: &Tensor, peaks: &[usize], dkd: &Dkd) -> Result<SoftDetections> {
    let (_, _, _, width) = map.dims4()?;
    let device = map.device();
    let offsets = window_offsets(dkd.radius);
    let k = offsets.len();
    let ids: Vec<u32> = peaks
        .iter()
        .flat_map(|&p| {
            let (px, py) = ((p % width) as i64, (p / width) as i64);
            offsets.iter().map(move |o| ((py + o[1] as i64) * width as i64 + px + o[0] as i64) as u32)
        })
        .collect();
    let m = peaks.len();
    let windows = map.flatten_all()?.index_select(&Tensor::from_vec(ids, m * k, device)?, 0)?.reshape((m, k))?;
    // The maximum is a constant shift (detached, as the reference): it does not change the softmax.
    let max = windows.max_keepdim(1)?.detach();
    let weights = (windows.broadcast_sub(&max)? / dkd.temperature as f64)?.exp()?;
    let total = weights.sum_keepdim(1)?;
    let grid = points_tensor(&offsets, device)?;
    let residual = weights.matmul(&grid)?.broadcast_div(&total)?;
    let spread = grid.unsqueeze(0)?.broadcast_sub(&residual.unsqueeze(1)?)?.sqr()?.sum(2)?;
    let spread = (spread / (dkd.radius * dkd.radius) as f64)?;
    let dispersity = (weights * spread)?.sum_keepdim(1)?.broadcast_div(&total)?.squeeze(1)?;
    let origins: Vec<[f32; 2]> = peaks.iter().map(|&p| [(p % width) as f32, (p / width) as f32]).collect();
    let positions = (points_tensor(&origins, device)? + residual)?;
    Ok(SoftDetections { positions, dispersity })
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn single_peak(w: usize, h: usize, at: &[(usize, f32)]) -> Var {
        let mut values = vec![0f32; w * h];
        for &(i, v) in at {
            values[i] = v;
        }
        Var::from_tensor(&Tensor::from_vec(values, (1, 1, h, w), &Device::Cpu).unwrap()).unwrap()
    }

    #[test]
    fn an_isolated_peak_has_the_hand_computed_dispersity() {
        let map = single_peak(12, 12, &[(5 * 12 + 6, 1.0)]);
        let p = peaks(map.as_tensor(), &TRAINING_DKD).unwrap();
        assert_eq!(p, vec![5 * 12 + 6]);
        let d = soft_detect_at(map.as_tensor(), &p, &TRAINING_DKD).unwrap();
        let xy = d.positions.to_vec2::<f32>().unwrap();
        assert!((xy[0][0] - 6.0).abs() < 1e-6 && (xy[0][1] - 5.0).abs() < 1e-6, "{xy:?}");
        // 24 zeros of weight e^-10 at squared offsets summing to 100, over r^2 = 4.
        let e = (-10f64).exp();
        let want = 25.0 * e / (1.0 + 24.0 * e);
        let got = d.dispersity.to_vec1::<f32>().unwrap()[0] as f64;
        assert!((got - want).abs() < 1e-7, "{got} vs {want}");
    }

    #[test]
    fn the_border_and_suppressed_cells_are_no_peaks() {
        // A peak at x = 2 (inside the border of 3) and a lower one next to a higher one.
        let map = single_peak(16, 12, &[(6 * 16 + 2, 1.0), (6 * 16 + 8, 0.9), (6 * 16 + 9, 0.5)]);
        assert_eq!(peaks(map.as_tensor(), &TRAINING_DKD).unwrap(), vec![6 * 16 + 8]);
    }

    #[test]
    fn the_gradient_reaches_the_window_and_matches_finite_differences() {
        let (w, h) = (12, 10);
        let mut values: Vec<f32> = (0..w * h).map(|i| 0.3 + 0.2 * ((i * 7 % 11) as f32 / 11.0)).collect();
        // A flat peak, so that the whole window weighs in (f32 differences stay above rounding).
        values[5 * w + 6] = 0.6;
        let make = |v: &[f32]| Tensor::from_vec(v.to_vec(), (1, 1, h, w), &Device::Cpu).unwrap();
        let map = Var::from_tensor(&make(&values)).unwrap();
        let peak = [5 * w + 6];
        let x_of = |t: &Tensor| {
            let d = soft_detect_at(t, &peak, &TRAINING_DKD).unwrap();
            (d.positions.narrow(1, 0, 1).unwrap().sum_all().unwrap() + d.dispersity.sum_all().unwrap()).unwrap()
        };
        let grads = x_of(map.as_tensor()).backward().unwrap();
        let g = grads.get(map.as_tensor()).expect("gradient reaches the score map").flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let window = |i: usize| (i % w).abs_diff(6) <= 2 && (i / w).abs_diff(5) <= 2;
        assert!((0..w * h).all(|i| window(i) || g[i] == 0.0), "gradient outside the window");
        for cell in [5 * w + 8, 4 * w + 6, 7 * w + 4] {
            let eps = 5e-3f32;
            let mut plus = values.clone();
            plus[cell] += eps;
            let mut minus = values.clone();
            minus[cell] -= eps;
            let f = |v: &[f32]| x_of(&make(v)).to_scalar::<f32>().unwrap();
            let numeric = (f(&plus) - f(&minus)) / (2.0 * eps);
            assert!(g[cell] != 0.0 && (g[cell] - numeric).abs() < 3e-4 + 3e-2 * numeric.abs(), "cell {cell}: {} vs {numeric}", g[cell]);
        }
    }
}
