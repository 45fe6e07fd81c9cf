//! DKD soft detection (ALIKE's differentiable keypoint detection), as the
//! reference's `SoftDetect` in top-k mode: non-maximum suppression, border
//! removal, top-k peaks, then a soft-argmax in the 5x5 window around each
//! peak for sub-pixel positions.
use rayon::prelude::*;

use super::kernels::point_sampling::bilinear;
use crate::buffers::par_overwrite;

/// DKD parameters (the reference's values by default).
#[derive(Debug, Clone, Copy)]
pub struct Dkd {
    pub radius: usize,
    pub top_k: usize,
    pub temperature: f32,
}

impl Default for Dkd {
    fn default() -> Self {
        Self { radius: 2, top_k: 4096, temperature: 0.1 }
    }
}

/// A single-channel map, row-major.
#[derive(Debug, Clone)]
pub struct ScoreMap {
    pub values: Vec<f32>,
    pub height: usize,
    pub width: usize,
}

/// Keypoints in score-map pixels (pixel-index convention) and their scores.
#[derive(Debug, Clone, Default)]
pub struct Detections {
    pub keypoints: Vec<[f32; 2]>,
    pub scores: Vec<f32>,
}

impl Dkd {
    pub fn detect(&self, map: &ScoreMap) -> Detections {
        let mut nms = simple_nms(map, self.radius);
        remove_border(&mut nms, map.width, map.height, self.radius);
        let peaks = top_k(&nms, self.top_k);
        let keypoints: Vec<[f32; 2]> = peaks.par_iter().map(|&i| self.soft_argmax(map, i)).collect();
        // The reference samples the score map at *pixel* coordinates read as
        // normalised ones, and so returns ~0; we return the score at the keypoint.
        let scores = keypoints.iter().map(|k| bilinear(&map.values, map.height, map.width, k[0], k[1])).collect();
        Detections { keypoints, scores }
    }

    /// Peak `index` plus the softmax-weighted mean offset in its window.
    fn soft_argmax(&self, map: &ScoreMap, index: usize) -> [f32; 2] {
        let (w, h, r) = (map.width as i64, map.height as i64, self.radius as i64);
        let (px, py) = (index as i64 % w, index as i64 / w);
        let window: Vec<(f32, f32, f32)> = (-r..=r)
            .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
            .map(|(dx, dy)| {
                let (x, y) = (px + dx, py + dy);
                let s = if x < 0 || y < 0 || x >= w || y >= h { 0.0 } else { map.values[(y * w + x) as usize] };
                (dx as f32, dy as f32, s)
            })
            .collect();
        let max = window.iter().map(|t| t.2).fold(f32::NEG_INFINITY, f32::max);
        let (mut sx, mut sy, mut sum) = (0f32, 0f32, 0f32);
        for (dx, dy, s) in window {
            let e = ((s - max) / self.temperature).exp();
            sx += e * dx;
            sy += e * dy;
            sum += e;
        }
        [px as f32 + sx / sum, py as f32 + sy / sum]
    }
}

/// Max over the `(2r+1)^2` window, windows clipped at the border (PyTorch's
/// max_pool2d with -inf padding).
fn max_pool(values: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let rows = par_overwrite(values.len(), w, |y, out| {
        let row = &values[y * w..][..w];
        for (x, o) in out.iter_mut().enumerate() {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            *o = row[a..=b].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        }
    });
    par_overwrite(values.len(), w, |y, out| {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        out.fill(f32::NEG_INFINITY);
        for row in rows[a * w..(b + 1) * w].chunks_exact(w) {
            out.iter_mut().zip(row).for_each(|(o, &v)| *o = o.max(v));
        }
    })
}

/// SuperPoint's fast NMS with two rounds of suppression, as the reference.
pub fn simple_nms(map: &ScoreMap, r: usize) -> Vec<f32> {
    let (w, h) = (map.width, map.height);
    let scores = &map.values;
    let pooled = max_pool(scores, w, h, r);
    let mut max_mask: Vec<bool> = scores.iter().zip(&pooled).map(|(s, m)| s == m).collect();
    for _ in 0..2 {
        let as_float: Vec<f32> = max_mask.iter().map(|&m| if m { 1.0 } else { 0.0 }).collect();
        let supp_mask: Vec<bool> = max_pool(&as_float, w, h, r).into_iter().map(|v| v > 0.0).collect();
        let supp_scores: Vec<f32> = scores.iter().zip(&supp_mask).map(|(&s, &m)| if m { 0.0 } else { s }).collect();
        let supp_pooled = max_pool(&supp_scores, w, h, r);
        for i in 0..scores.len() {
            let new_max = supp_scores[i] == supp_pooled[i];
            max_mask[i] |= new_max && !supp_mask[i];
        }
    }
    scores.iter().zip(&max_mask).map(|(&s, &m)| if m { s } else { 0.0 }).collect()
}

/// Zero the first `r + 1` and last `r` rows and columns.
pub(crate) fn remove_border(values: &mut [f32], w: usize, h: usize, r: usize) {
    for y in 0..h {
        for x in 0..w {
            if y <= r || x <= r || y + r >= h || x + r >= w {
                values[y * w + x] = 0.0;
            }
        }
    }
}

/// Indices of the `k` largest values, largest first (ties: lower index first).
///
/// After NMS most of a score map is zero: when at least `k` values rank
/// above +0, only those are ranked (the same result, without ordering the
/// whole map's indices).
pub(crate) fn top_k(values: &[f32], k: usize) -> Vec<usize> {
    let k = k.min(values.len());
    let above_zero: Vec<usize> = (0..values.len()).filter(|&i| values[i].total_cmp(&0.0).is_gt()).collect();
    let mut idx = if above_zero.len() >= k { above_zero } else { (0..values.len()).collect() };
    let order = |a: &usize, b: &usize| values[*b].total_cmp(&values[*a]).then(a.cmp(b));
    if k < idx.len() {
        idx.select_nth_unstable_by(k, order);
        idx.truncate(k);
    }
    idx.sort_unstable_by(order);
    idx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_peak_is_found_with_subpixel_offset() {
        let (w, h) = (16, 12);
        let mut values = vec![0f32; w * h];
        values[6 * w + 7] = 1.0;
        values[6 * w + 8] = 1.0; // equal neighbour: the soft-argmax lands about halfway
        let d = Dkd { top_k: 1, ..Default::default() }.detect(&ScoreMap { values, height: h, width: w });
        assert_eq!(d.keypoints.len(), 1);
        let [x, y] = d.keypoints[0];
        // The 23 zeros of the window weigh exp(-10) each, pulling x slightly towards 7.
        assert!((x - 7.5).abs() < 1e-3 && x < 7.5 && (y - 6.0).abs() < 1e-4, "{x} {y}");
        assert!((d.scores[0] - 1.0).abs() < 1e-4);
    }

    #[test]
    fn top_k_ranks_above_zero_values_first_and_fills_with_the_rest() {
        let values = [0.0, 3.0, -1.0, 0.5, 0.0, 3.0, -0.0];
        assert_eq!(top_k(&values, 2), vec![1, 5]);
        // Fewer than k above zero: zeros next, lower index first, then negatives.
        assert_eq!(top_k(&values, 6), vec![1, 5, 3, 0, 4, 6]);
        assert_eq!(top_k(&values, 10), vec![1, 5, 3, 0, 4, 6, 2]);
    }

    #[test]
    fn border_peaks_are_removed() {
        let (w, h) = (10, 10);
        let mut nms = vec![1f32; w * h];
        remove_border(&mut nms, w, h, 2);
        let kept: Vec<usize> = (0..w * h).filter(|&i| nms[i] > 0.0).collect();
        assert!(kept.iter().all(|&i| (3..8).contains(&(i % w)) && (3..8).contains(&(i / w))));
        assert_eq!(kept.len(), 25);
    }
}
