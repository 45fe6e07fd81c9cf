//! Stage 2 losses (the keypoint branch, the paper's section 3.4), over the
//! DKD keypoints plus random non-salient points of both images of a pair
//! ([`super::training_keypoints`]):
//!
//! - reprojection: keypoints of A and B matched as mutual nearest neighbours
//!   of their symmetric reprojection distance under the pair's exact
//!   homography, within 5 px; the loss is the mean symmetric L1 reprojection
//!   distance `(|H a - b| + |H^-1 b - a|) / 2` of the matches (gradient into
//!   the soft-argmax positions);
//! - reliability: for the keypoints of A that land inside B, the weighted
//!   mean of `1 - r` with weights `s^1 * s^{1->2}` (A's score at the keypoint
//!   times B's score at its true position), `r` the frozen descriptors'
//!   reliability ([`super::reliability`]); symmetric in A and B;
//! - dispersity peak: the mean window dispersity of the DKD keypoints.
//!
//! As the reference, only points scoring above [`SCORE_THRESHOLD`] take part
//! in the reprojection and peak terms, and `L_K` weighs the terms 1, 0.5, 0.5.
use candle_core::{DType, Device, Result, Tensor};
use rand::Rng;

use super::homography::Homography;
use super::reliability::reliability;
use super::score_sampling::{bilinear_at, points_tensor};
use super::training_keypoints::{training_keypoints, TrainingKeypoints};
use crate::model::rdd::RddMaps;

/// Matches farther apart than this (pixels, symmetric L2) are no matches (the paper's 5 px).
pub const MATCH_DISTANCE: f32 = 5.0;
/// Points scoring at most this take no part in the reprojection and peak terms (the reference's `scores_th`).
pub const SCORE_THRESHOLD: f32 = 0.1;
/// Weights of the terms in `L_K` (the reference's `DetectorLoss`; the paper prints a plain sum).
pub const REPROJECTION_WEIGHT: f64 = 1.0;
pub const RELIABILITY_WEIGHT: f64 = 0.5;
pub const PEAKY_WEIGHT: f64 = 0.5;

/// The stage-2 terms of one pair (or their means over a batch).
#[derive(Debug, Clone)]
pub struct KeypointLoss {
    pub reprojection: Tensor,
    pub reliability: Tensor,
    pub peaky: Tensor,
    /// Reprojection matches (mean over a batch).
    pub matches: f64,
}

impl KeypointLoss {
    /// `L_K`.
    pub fn total(&self) -> Result<Tensor> {
        let reprojection = (&self.reprojection * REPROJECTION_WEIGHT)?;
        (reprojection + (&self.reliability * RELIABILITY_WEIGHT)?)? + (&self.peaky * PEAKY_WEIGHT)?
    }

    /// The mean of several pairs' losses.
    pub fn mean(losses: &[KeypointLoss]) -> Result<KeypointLoss> {
        let mean = |f: fn(&KeypointLoss) -> &Tensor| Tensor::stack(&losses.iter().map(f).collect::<Vec<_>>(), 0)?.mean_all();
        Ok(KeypointLoss {
            reprojection: mean(|l| &l.reprojection)?,
            reliability: mean(|l| &l.reliability)?,
            peaky: mean(|l| &l.peaky)?,
            matches: losses.iter().map(|l| l.matches).sum::<f64>() / losses.len().max(1) as f64,
        })
    }
}

/// Stage-2 loss of one homography pair (`h`: A's pixels to B's) from the
/// network's maps of A and B (the descriptor maps are used detached); `rng`
/// draws the random points.
pub fn keypoint_loss(a: &RddMaps, b: &RddMaps, h: &Homography, rng: &mut impl Rng) -> Result<KeypointLoss> {
    let ka = training_keypoints(&a.scoremap, rng)?;
    let kb = training_keypoints(&b.scoremap, rng)?;
    let size_a = map_size(&a.scoremap)?;
    let size_b = map_size(&b.scoremap)?;
    let h_inv = h.inverse().ok_or_else(|| candle_core::Error::Msg("the pair's homography is singular".into()))?;
    let (reprojection, matches) = reprojection_loss(&ka, &kb, h, size_a, size_b)?;
    let desc_a = a.descriptor.descriptor_map.detach();
    let desc_b = b.descriptor.descriptor_map.detach();
    let forward = unreliability(&ka, &b.scoremap, &desc_a, &desc_b, h, size_b)?;
    let backward = unreliability(&kb, &a.scoremap, &desc_b, &desc_a, &h_inv, size_a)?;
    let directions: Vec<Tensor> = [forward, backward].into_iter().flatten().collect();
    let reliability = if directions.is_empty() { zero(a.scoremap.device())? } else { Tensor::stack(&directions, 0)?.mean_all()? };
    let peaky = ((peaky_loss(&ka)? + peaky_loss(&kb)?)? * 0.5)?;
    Ok(KeypointLoss { reprojection, reliability, peaky, matches: matches as f64 })
}

/// `(width, height)` of a `[1, 1, H, W]` map.
fn map_size(map: &Tensor) -> Result<(usize, usize)> {
    let (_, _, h, w) = map.dims4()?;
    Ok((w, h))
}

fn zero(device: &Device) -> Result<Tensor> {
    Tensor::zeros((), DType::F32, device)
}

/// `H(p)` when it lies inside a `w x h` image (pixel centres `0..=w-1`).
fn warp_inside(h: &Homography, p: [f32; 2], (w, hh): (usize, usize)) -> Option<[f32; 2]> {
    let [x, y] = h.apply([p[0] as f64, p[1] as f64])?;
    (x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (hh - 1) as f64).then_some([x as f32, y as f32])
}

/// Pairs `(i, j)` of points of A and B that are each other's nearest by the
/// symmetric distance `(|H a_i - b_j| + |a_i - H^-1 b_j|) / 2` (L2), below
/// `max_distance`; only points whose warp lands inside the other image take part.
pub fn mutual_matches(
    a: &[[f32; 2]],
    b: &[[f32; 2]],
    h: &Homography,
    size_a: (usize, usize),
    size_b: (usize, usize),
    max_distance: f32,
) -> Vec<(usize, usize)> {
    let Some(h_inv) = h.inverse() else { return Vec::new() };
    let valid_a: Vec<(usize, [f32; 2])> = a.iter().enumerate().filter_map(|(i, &p)| Some((i, warp_inside(h, p, size_b)?))).collect();
    let valid_b: Vec<(usize, [f32; 2])> = b.iter().enumerate().filter_map(|(j, &p)| Some((j, warp_inside(&h_inv, p, size_a)?))).collect();
    // B's points and their warps into A by coordinate, so that each row of
    // distances is one vectorised loop (not `hypot`, whose library call for
    // each of the `|A| |B|` pairs took half the time: pixel distances cannot overflow).
    let (bx, by): (Vec<f32>, Vec<f32>) = valid_b.iter().map(|&(j, _)| (b[j][0], b[j][1])).unzip();
    let (wx, wy): (Vec<f32>, Vec<f32>) = valid_b.iter().map(|&(_, w)| (w[0], w[1])).unzip();
    let nb = valid_b.len();
    // Row minima (nearest B of each A) and column minima (nearest A of each B), a row at a time.
    let mut row_best = vec![(usize::MAX, f32::INFINITY); valid_a.len()];
    let mut col_best = vec![(usize::MAX, f32::INFINITY); nb];
    let mut row = vec![0f32; nb];
    for (ia, &(i, [ax, ay])) in valid_a.iter().enumerate() {
        let [px, py] = a[i];
        for ((((d, bx), by), wx), wy) in row.iter_mut().zip(&bx).zip(&by).zip(&wx).zip(&wy) {
            *d = (((ax - bx).powi(2) + (ay - by).powi(2)).sqrt() + ((px - wx).powi(2) + (py - wy).powi(2)).sqrt()) / 2.0;
        }
        for (ib, &d) in row.iter().enumerate() {
            if d < row_best[ia].1 {
                row_best[ia] = (ib, d);
            }
            if d < col_best[ib].1 {
                col_best[ib] = (ia, d);
            }
        }
    }
    row_best
        .iter()
        .enumerate()
        .filter(|&(ia, &(ib, d))| d < max_distance && col_best[ib].0 == ia)
        .map(|(ia, &(ib, _))| (valid_a[ia].0, valid_b[ib].0))
        .collect()
}

/// Mean symmetric L1 reprojection distance of the mutual matches whose two
/// scores pass [`SCORE_THRESHOLD`], and their count (zero without matches).
pub fn reprojection_loss(
    a: &TrainingKeypoints,
    b: &TrainingKeypoints,
    h: &Homography,
    size_a: (usize, usize),
    size_b: (usize, usize),
) -> Result<(Tensor, usize)> {
    let scored = |k: &TrainingKeypoints, i: usize| k.score_values[i] > SCORE_THRESHOLD;
    let matches: Vec<(usize, usize)> = mutual_matches(&a.points, &b.points, h, size_a, size_b, MATCH_DISTANCE)
        .into_iter()
        .filter(|&(i, j)| scored(a, i) && scored(b, j))
        .collect();
    let device = a.positions.device();
    let h_inv = h.inverse().ok_or_else(|| candle_core::Error::Msg("the pair's homography is singular".into()))?;
    if matches.is_empty() {
        return Ok((zero(device)?, 0));
    }
    let ids = |pick: fn(&(usize, usize)) -> usize| {
        Tensor::from_vec(matches.iter().map(|m| pick(m) as u32).collect::<Vec<_>>(), matches.len(), device)
    };
    let pa = a.positions.index_select(&ids(|m| m.0)?, 0)?;
    let pb = b.positions.index_select(&ids(|m| m.1)?, 0)?;
    let ab = (h.apply_tensor(&pa)? - &pb)?.abs()?.sum(1)?;
    let ba = (h_inv.apply_tensor(&pb)? - &pa)?.abs()?.sum(1)?;
    Ok((((ab + ba)? * 0.5)?.mean_all()?, matches.len()))
}

/// One direction of the reliability loss: the keypoints `k` of one image,
/// `h` to the other image (`size_other`, its score map and descriptor map).
/// `None` when no keypoint lands inside or all weights are zero.
fn unreliability(
    k: &TrainingKeypoints,
    scoremap_other: &Tensor,
    desc: &Tensor,
    desc_other: &Tensor,
    h: &Homography,
    size_other: (usize, usize),
) -> Result<Option<Tensor>> {
    let (ids, targets): (Vec<u32>, Vec<[f32; 2]>) =
        k.points.iter().enumerate().filter_map(|(i, &p)| Some((i as u32, warp_inside(h, p, size_other)?))).unzip();
    if ids.is_empty() {
        return Ok(None);
    }
    let device = k.positions.device();
    let sources: Vec<[f32; 2]> = ids.iter().map(|&i| k.points[i as usize]).collect();
    let r = reliability(desc, desc_other, &sources, &targets)?;
    let ids = Tensor::from_vec(ids, targets.len(), device)?;
    let here = k.scores.index_select(&ids, 0)?;
    let there = bilinear_at(scoremap_other, &points_tensor(&targets, device)?)?;
    let weights = (here * there)?;
    if weights.detach().sum_all()?.to_scalar::<f32>()? <= f32::EPSILON {
        return Ok(None);
    }
    Ok(Some(weighted_unreliability(&weights, &r)?))
}

/// `sum(w (1 - r)) / sum(w)`: the weights are normalised, so the loss moves
/// score mass towards reliable points rather than lowering every score.
pub fn weighted_unreliability(weights: &Tensor, r: &[f32]) -> Result<Tensor> {
    let one_minus: Vec<f32> = r.iter().map(|r| 1.0 - r).collect();
    let one_minus = Tensor::from_vec(one_minus, r.len(), weights.device())?;
    (weights * one_minus)?.sum_all()? / weights.sum_all()?
}

/// Mean dispersity of the DKD keypoints scoring above [`SCORE_THRESHOLD`] (zero without any).
pub fn peaky_loss(k: &TrainingKeypoints) -> Result<Tensor> {
    let ids: Vec<u32> = (0..k.detected).filter(|&i| k.score_values[i] > SCORE_THRESHOLD).map(|i| i as u32).collect();
    if ids.is_empty() {
        return zero(k.positions.device());
    }
    let n = ids.len();
    k.dispersity.index_select(&Tensor::from_vec(ids, n, k.positions.device())?, 0)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn keypoints(points: &[[f32; 2]], scores: &[f32], dispersity: &[f32]) -> (Var, TrainingKeypoints) {
        let dev = Device::Cpu;
        let var = Var::from_tensor(&points_tensor(points, &dev).unwrap()).unwrap();
        let k = TrainingKeypoints {
            positions: var.as_tensor().clone(),
            scores: Tensor::new(scores, &dev).unwrap(),
            dispersity: Tensor::new(dispersity, &dev).unwrap(),
            detected: dispersity.len(),
            points: points.to_vec(),
            score_values: scores.to_vec(),
        };
        (var, k)
    }

    fn scalar(t: &Tensor) -> f32 {
        t.to_scalar::<f32>().unwrap()
    }

    #[test]
    fn reprojection_by_hand_under_a_shift() {
        let h = Homography::translation(1.0, 0.0);
        let (va, a) = keypoints(&[[10.0, 10.0], [20.0, 20.0], [30.0, 5.0]], &[0.5; 3], &[0.0; 3]);
        let (_, b) = keypoints(&[[12.0, 10.0], [21.0, 20.5], [60.0, 60.0]], &[0.5; 3], &[0.0; 3]);
        assert_eq!(mutual_matches(&a.points, &b.points, &h, (64, 64), (64, 64), 5.0), vec![(0, 0), (1, 1)]);
        // Match 0: 1 px both ways; match 1: 0.5 px both ways.
        let (loss, n) = reprojection_loss(&a, &b, &h, (64, 64), (64, 64)).unwrap();
        assert_eq!(n, 2);
        assert!((scalar(&loss) - 0.75).abs() < 1e-6);
        // Moving a_0 right shortens both of its distances: d/dx = -(1 + 1) / 2 / 2.
        let grads = loss.backward().unwrap();
        let g = grads.get(va.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
        assert!((g[0][0] + 0.5).abs() < 1e-6 && g[2] == vec![0.0, 0.0], "{g:?}");
        // A low-scoring point takes no part.
        let (_, low) = keypoints(&[[10.0, 10.0], [20.0, 20.0], [30.0, 5.0]], &[0.5, 0.05, 0.5], &[0.0; 3]);
        let (loss, n) = reprojection_loss(&low, &b, &h, (64, 64), (64, 64)).unwrap();
        assert_eq!((n, scalar(&loss)), (1, 1.0));
    }

    #[test]
    fn points_warped_outside_or_too_far_do_not_match() {
        let h = Homography::translation(10.0, 0.0);
        // a_0 lands at x = 65 (outside a 64-wide B); a_1 is 6 px from b_1.
        let m = mutual_matches(&[[55.0, 5.0], [20.0, 20.0]], &[[63.0, 5.0], [36.0, 20.0]], &h, (64, 64), (64, 64), 5.0);
        assert!(m.is_empty(), "{m:?}");
    }

    #[test]
    fn reliability_weights_and_peaks_by_hand() {
        let w = Tensor::new(&[1f32, 3.0], &Device::Cpu).unwrap();
        // (1 * 0.5 + 3 * 0.9) / 4.
        assert!((scalar(&weighted_unreliability(&w, &[0.5, 0.1]).unwrap()) - 0.8).abs() < 1e-6);
        let (_, k) = keypoints(&[[5.0, 5.0], [9.0, 9.0], [13.0, 5.0], [20.0, 20.0]], &[0.5, 0.05, 0.3, 0.9], &[0.2, 0.4, 0.9]);
        // Detected 0 and 2 pass the threshold; point 3 is a random point.
        assert!((scalar(&peaky_loss(&k).unwrap()) - 0.55).abs() < 1e-6);
    }
}
