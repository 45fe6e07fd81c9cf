//! Stage 1 losses (the descriptor branch, the paper's section 3.4):
//!
//! - descriptor loss: descriptors sampled at ground-truth correspondences of
//!   A and B (at the 1/4-resolution map), the dual-softmax matrix `P` over
//!   them, and the focal loss `alpha (1 - P_ii)^gamma (-log P_ii)` on its
//!   diagonal (the positives);
//! - matchability loss: the same focal modulation with `lambda = exp(-BCE)`
//!   in place of `P_ii`, i.e. `alpha (1 - lambda)^gamma BCE` against the
//!   ground-truth matchability map. (The paper prints a leading minus sign;
//!   with BCE already non-negative, the loss is this positive form.)
//!
//! A real pair's sparse correspondences say nothing of the cells between
//! them, so it has the descriptor loss only.
use candle_core::{DType, Result, Tensor, D};

use super::data::{GroundTruth, HomographyTruth, PointMatches, TrainingPair};
use super::dual_softmax_focal::dual_softmax_focal_loss_cpu;
use crate::model::descriptor_branch::DescriptorOutput;
use crate::model::Compute;

/// Focal loss parameters of the paper.
pub const FOCAL_ALPHA: f64 = 0.25;
pub const FOCAL_GAMMA: i32 = 2;
/// Inverse temperature `1 / tau` of the dual-softmax: the matcher's 20, so
/// that training optimises the matrix that matching thresholds.
pub const INVERSE_TEMPERATURE: f64 = 20.0;
/// Probabilities are kept this far from 0 and 1 inside logarithms.
const PROBABILITY_EPS: f64 = 1e-6;

/// `alpha (1 - p)^gamma * nll`, elementwise (`nll = -log p`).
fn focal(p: &Tensor, nll: &Tensor) -> Result<Tensor> {
    let one_minus = p.affine(-1.0, 1.0)?;
    let modulation = one_minus.powf(FOCAL_GAMMA as f64)?;
    (modulation * nll)?.affine(FOCAL_ALPHA, 0.0)
}

/// `log sum exp` over `dim` (kept), shifted by the detached maximum for stability.
pub(crate) fn log_sum_exp(x: &Tensor, dim: usize) -> Result<Tensor> {
    let max = x.max_keepdim(dim)?.detach();
    x.broadcast_sub(&max)?.exp()?.sum_keepdim(dim)?.log()? + max
}

/// Rows of `x` divided by their L2 norm.
pub(crate) fn l2_normalize_rows(x: &Tensor) -> Result<Tensor> {
    let norm = (x.sqr()?.sum_keepdim(D::Minus1)? + 1e-12)?.sqrt()?;
    x.broadcast_div(&norm)
}

/// Dual-softmax focal loss of matching descriptors: row `i` of `desc_a`
/// (`[N, D]`) corresponds to row `i` of `desc_b`; one op on the CPU
/// kernels ([`dual_softmax_focal_loss_cpu`]), else its tensor-ops twin.
pub fn dual_softmax_focal_loss(compute: Compute, desc_a: &Tensor, desc_b: &Tensor, inverse_temperature: f64) -> Result<Tensor> {
    if compute.kernels_on(desc_a.device()) {
        dual_softmax_focal_loss_cpu(desc_a, desc_b, inverse_temperature)
    } else {
        dual_softmax_focal_loss_ops(desc_a, desc_b, inverse_temperature)
    }
}

/// [`dual_softmax_focal_loss`] in tensor ops: `log P_ii` is computed as
/// `2 S_ii - lse_row_i - lse_col_i`, without the `N x N` softmaxes.
pub fn dual_softmax_focal_loss_ops(desc_a: &Tensor, desc_b: &Tensor, inverse_temperature: f64) -> Result<Tensor> {
    let a = l2_normalize_rows(desc_a)?;
    let b = l2_normalize_rows(desc_b)?;
    let scores = (a.matmul(&b.t()?)? * inverse_temperature)?;
    let diagonal = ((&a * &b)?.sum(1)? * inverse_temperature)?;
    let row = log_sum_exp(&scores, 1)?.squeeze(1)?;
    let col = log_sum_exp(&scores, 0)?.squeeze(0)?;
    let log_p = ((diagonal * 2.0)? - row - col)?;
    let p = log_p.exp()?;
    focal(&p, &log_p.neg()?)?.mean_all()
}

/// Focal-modulated BCE of a probability map against a 0/1 target (same shape).
pub fn matchability_loss(predicted: &Tensor, target: &Tensor) -> Result<Tensor> {
    let p = predicted.clamp(PROBABILITY_EPS, 1.0 - PROBABILITY_EPS)?;
    let positive = (target * p.log()?)?;
    let negative = (target.affine(-1.0, 1.0)? * p.affine(-1.0, 1.0)?.log()?)?;
    let bce = (positive + negative)?.neg()?;
    let lambda = bce.neg()?.exp()?;
    focal(&lambda, &bce)?.mean_all()
}

/// `[N, D]` rows of a `[1, D, h, w]` map at the cells `cells` (row-major).
pub fn descriptors_at_cells(map: &Tensor, cells: &[usize]) -> Result<Tensor> {
    let rows = channels_last(map)?;
    let ids = Tensor::from_vec(cells.iter().map(|&c| c as u32).collect::<Vec<_>>(), cells.len(), map.device())?;
    rows.index_select(&ids, 0)
}

/// `[N, D]` bilinear samples of a `[1, D, h, w]` map at map coordinates
/// (inside `[0, w-1] x [0, h-1]`). The weights are ground truth (constants);
/// the gradient flows into the map.
pub fn descriptors_at_points(map: &Tensor, points: &[[f64; 2]]) -> Result<Tensor> {
    let (_, _, h, w) = map.dims4()?;
    let rows = channels_last(map)?;
    let n = points.len();
    let mut sum: Option<Tensor> = None;
    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        let mut ids = Vec::with_capacity(n);
        let mut weights = Vec::with_capacity(n);
        for &[x, y] in points {
            let (x0, y0) = (x.floor().min((w - 1) as f64), y.floor().min((h - 1) as f64));
            let (tx, ty) = (x - x0, y - y0);
            let cx = (x0 as usize + dx).min(w - 1);
            let cy = (y0 as usize + dy).min(h - 1);
            ids.push((cy * w + cx) as u32);
            let wx = if dx == 0 { 1.0 - tx } else { tx };
            let wy = if dy == 0 { 1.0 - ty } else { ty };
            weights.push((wx * wy) as f32);
        }
        let ids = Tensor::from_vec(ids, n, map.device())?;
        let weights = Tensor::from_vec(weights, (n, 1), map.device())?;
        let tap = rows.index_select(&ids, 0)?.broadcast_mul(&weights)?;
        sum = Some(match sum {
            Some(s) => (s + tap)?,
            None => tap,
        });
    }
    sum.ok_or_else(|| candle_core::Error::Msg("no taps".into()))
}

/// `[1, D, h, w]` -> `[h * w, D]`.
fn channels_last(map: &Tensor) -> Result<Tensor> {
    map.squeeze(0)?.flatten_from(1)?.t()?.contiguous()
}

/// The two stage-1 terms of one pair (or their means over a batch; the
/// matchability's over the pairs that have one).
#[derive(Debug, Clone)]
pub struct Stage1Loss {
    pub descriptor: Tensor,
    pub matchability: Option<Tensor>,
}

impl Stage1Loss {
    /// `L_D = L_focal + L_matchability`.
    pub fn total(&self) -> Result<Tensor> {
        match &self.matchability {
            Some(m) => &self.descriptor + m,
            None => Ok(self.descriptor.clone()),
        }
    }

    /// The mean of several pairs' losses.
    pub fn mean(losses: &[Stage1Loss]) -> Result<Stage1Loss> {
        let mean = |terms: Vec<&Tensor>| Tensor::stack(&terms, 0)?.mean_all();
        let matchability: Vec<&Tensor> = losses.iter().filter_map(|l| l.matchability.as_ref()).collect();
        Ok(Stage1Loss {
            descriptor: mean(losses.iter().map(|l| &l.descriptor).collect())?,
            matchability: if matchability.is_empty() { None } else { Some(mean(matchability)?) },
        })
    }
}

/// At most `max_matches` correspondences, evenly spread over the list
/// (the dual-softmax is `N x N`).
pub fn spread<T: Copy>(matches: &[T], max_matches: usize) -> Vec<T> {
    if matches.len() <= max_matches {
        return matches.to_vec();
    }
    (0..max_matches).map(|k| matches[k * matches.len() / max_matches]).collect()
}

/// Stage-1 loss of one pair from the two descriptor branch outputs, on
/// the kernels `compute` names.
pub fn stage1_loss(
    compute: Compute,
    a: &DescriptorOutput,
    b: &DescriptorOutput,
    pair: &TrainingPair,
    max_matches: usize,
) -> Result<Stage1Loss> {
    match &pair.truth {
        GroundTruth::Homography(truth) => homography_loss(compute, a, b, truth, max_matches),
        GroundTruth::Reconstruction(matches) => {
            Ok(Stage1Loss { descriptor: point_loss(compute, a, b, matches, max_matches)?, matchability: None })
        }
    }
}

fn homography_loss(
    compute: Compute,
    a: &DescriptorOutput,
    b: &DescriptorOutput,
    truth: &HomographyTruth,
    max_matches: usize,
) -> Result<Stage1Loss> {
    let matches = spread(&truth.matches, max_matches);
    let cells: Vec<usize> = matches.iter().map(|m| m.cell_a).collect();
    let points: Vec<[f64; 2]> = matches.iter().map(|m| m.point_b).collect();
    let desc_a = descriptors_at_cells(&a.descriptor_map, &cells)?;
    let desc_b = descriptors_at_points(&b.descriptor_map, &points)?;
    let descriptor = dual_softmax_focal_loss(compute, &desc_a, &desc_b, INVERSE_TEMPERATURE)?;
    let target = |m: &[f32], like: &Tensor| Tensor::from_vec(m.to_vec(), like.shape(), like.device())?.to_dtype(DType::F32);
    let matchability_a = matchability_loss(&a.matchability, &target(&truth.matchable_a, &a.matchability)?)?;
    let matchability_b = matchability_loss(&b.matchability, &target(&truth.matchable_b, &b.matchability)?)?;
    let matchability = ((matchability_a + matchability_b)? * 0.5)?;
    Ok(Stage1Loss { descriptor, matchability: Some(matchability) })
}

/// The descriptor loss of sparse correspondences, both sides sampled bilinearly.
fn point_loss(compute: Compute, a: &DescriptorOutput, b: &DescriptorOutput, matches: &PointMatches, max_matches: usize) -> Result<Tensor> {
    let desc_a = descriptors_at_points(&a.descriptor_map, &spread(&matches.a, max_matches))?;
    let desc_b = descriptors_at_points(&b.descriptor_map, &spread(&matches.b, max_matches))?;
    dual_softmax_focal_loss(compute, &desc_a, &desc_b, INVERSE_TEMPERATURE)
}

#[cfg(test)]
mod tests {
    use super::super::correspondences::CellMatch;
    use super::*;
    use candle_core::{Device, Var};

    fn scalar(t: &Tensor) -> f64 {
        t.to_dtype(DType::F64).unwrap().to_scalar::<f64>().unwrap()
    }

    #[test]
    fn dual_softmax_focal_on_hand_computed_pairs() {
        let dev = Device::Cpu;
        // Orthonormal matching pairs, tau = 1: P_ii = (e / (e + 1))^2 = 0.534447.
        let eye = Tensor::new(&[[1f32, 0.0], [0.0, 1.0]], &dev).unwrap();
        let loss = scalar(&dual_softmax_focal_loss_ops(&eye, &eye, 1.0).unwrap());
        assert!((loss - 0.0339482).abs() < 1e-6, "{loss}");
        // Unequal pairs (norms removed first), tau = 0.5: S = [[1.6, 0], [1.92, 1.6]].
        let a = Tensor::new(&[[2f32, 0.0], [0.6, 0.8]], &dev).unwrap();
        let b = Tensor::new(&[[0.8f32, 0.6], [0.0, 3.0]], &dev).unwrap();
        let loss = scalar(&dual_softmax_focal_loss_ops(&a, &b, 2.0).unwrap());
        assert!((loss - 0.1108811).abs() < 1e-6, "{loss}");
        let loss = scalar(&dual_softmax_focal_loss_cpu(&a, &b, 2.0).unwrap());
        assert!((loss - 0.1108811).abs() < 1e-6, "{loss}");
    }

    #[test]
    fn matchability_on_hand_computed_cells() {
        let dev = Device::Cpu;
        // BCE = -ln 0.9 and -ln 0.8; lambda = 0.9 and 0.8.
        let pred = Tensor::new(&[0.9f32, 0.2], &dev).unwrap();
        let target = Tensor::new(&[1f32, 0.0], &dev).unwrap();
        let loss = scalar(&matchability_loss(&pred, &target).unwrap());
        assert!((loss - 0.00124742).abs() < 1e-7, "{loss}");
    }

    #[test]
    fn bilinear_samples_and_gradient_reaches_the_map() {
        let dev = Device::Cpu;
        // One channel [[0, 1], [2, 3]] and a second one doubled.
        let map = Var::new(&[[[[0f32, 1.0], [2.0, 3.0]], [[0.0, 2.0], [4.0, 6.0]]]], &dev).unwrap();
        let s = descriptors_at_points(map.as_tensor(), &[[0.5, 0.5], [1.0, 0.0], [0.25, 1.0]]).unwrap();
        let v = s.to_vec2::<f32>().unwrap();
        assert_eq!(v, vec![vec![1.5, 3.0], vec![1.0, 2.0], vec![2.25, 4.5]]);
        let grads = s.sum_all().unwrap().backward().unwrap();
        let g = grads.get(map.as_tensor()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Each point's weights sum to 1 per channel: total 3 per channel.
        assert!((g[..4].iter().sum::<f32>() - 3.0).abs() < 1e-6);
        let cells = descriptors_at_cells(map.as_tensor(), &[3, 0]).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(cells, vec![vec![3.0, 6.0], vec![0.0, 0.0]]);
    }

    #[test]
    fn spread_keeps_at_most_n_evenly() {
        let m: Vec<CellMatch> = (0..10).map(|i| CellMatch { cell_a: i, point_b: [0.0, 0.0] }).collect();
        let kept: Vec<usize> = spread(&m, 4).iter().map(|c| c.cell_a).collect();
        assert_eq!(kept, vec![0, 2, 5, 7]);
        assert_eq!(spread(&m, 20).len(), 10);
    }
}
