//! The dual-softmax mutual nearest neighbour matcher of RDD.
//!
//! As the reference `DualSoftmaxMatcher`: `S = inv_temperature * d0 . d1^T`,
//! `P = softmax(S, dim=-2) * softmax(S, dim=-1)`, and a match is every
//! `(i, j)` where `P_ij` is the maximum of row `i` and of column `j` and
//! `P_ij >= threshold`. Two passes over `S` ([`softmax`](super::softmax),
//! then [`mutual`](super::mutual)) replace the `n0 x n1` matrix `P`; `S`
//! itself is kept whole only when it fits the memory budget.

use super::error::MatchError;
use super::mutual::mutual_maxima;
use super::similarity::{Descriptors, SimilarityBlocks};
use super::softmax::{SoftmaxNormalisers, CHUNK_ROWS};
use crate::model::feature_model::{MatchingDefaults, REFERENCE_MATCHING};

/// Default memory for the similarity matrix: 128 MiB, so that 4096 x 4096
/// keypoints (64 MiB) take the single-GEMM path.
pub const DEFAULT_MEMORY_BUDGET_BYTES: usize = 128 << 20;

/// A match between keypoint `i` of the first image and `j` of the second.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub i: u32,
    pub j: u32,
    /// The dual-softmax probability `P_ij`.
    pub confidence: f32,
}

/// Dual-softmax mutual nearest neighbours, with the reference's defaults.
#[derive(Clone, Debug)]
pub struct DualSoftmaxMatcher {
    /// Multiplies the cosine similarities before both softmaxes (reference: 20).
    pub inv_temperature: f32,
    /// Smallest probability a match may have (reference: 0.01).
    pub threshold: f32,
    /// Bytes the similarity matrix may take; larger problems go by row
    /// blocks. Each thread that matches keeps a buffer of up to this size
    /// between calls.
    pub memory_budget_bytes: usize,
}

impl Default for DualSoftmaxMatcher {
    fn default() -> Self {
        let MatchingDefaults { inv_temperature, threshold } = REFERENCE_MATCHING;
        Self { inv_temperature, threshold, memory_budget_bytes: DEFAULT_MEMORY_BUDGET_BYTES }
    }
}

impl DualSoftmaxMatcher {
    /// Matches `n0` descriptors `d0` against `n1` descriptors `d1`, both
    /// row-major with `dim` values a row (unit rows, as RDD produces).
    /// Returns the matches in row-major order of `(i, j)`, as `torch.nonzero`.
    pub fn match_descriptors(&self, d0: &[f32], n0: usize, d1: &[f32], n1: usize, dim: usize) -> Result<Vec<Match>, MatchError> {
        if !self.inv_temperature.is_finite() {
            return Err(MatchError::InverseTemperature(self.inv_temperature));
        }
        let d0 = checked_descriptors(0, d0, n0, dim)?;
        let d1 = checked_descriptors(1, d1, n1, dim)?;
        if n0 == 0 || n1 == 0 {
            return Ok(Vec::new());
        }
        let mut blocks = SimilarityBlocks::new(d0, d1, self.inv_temperature, self.block_rows(n0, n1));
        let normalisers = SoftmaxNormalisers::compute(&mut blocks, n0, n1);
        let maxima = mutual_maxima(&mut blocks, &normalisers.rows.values(), &normalisers.cols.values());
        let matches = maxima.into_iter().map(|m| Match {
            i: m.i,
            j: m.j,
            confidence: normalisers.cols.softmax(m.j as usize, m.similarity) * normalisers.rows.softmax(m.i as usize, m.similarity),
        });
        Ok(matches.filter(|m| m.confidence >= self.threshold).collect())
    }

    /// Rows of `S` a block may hold within the budget: all of them when `S`
    /// fits, otherwise a multiple of the chunk size (at least one chunk).
    fn block_rows(&self, n0: usize, n1: usize) -> usize {
        let row_bytes = n1 * std::mem::size_of::<f32>();
        let fitting = self.memory_budget_bytes / row_bytes;
        if fitting >= n0 {
            n0
        } else {
            (fitting / CHUNK_ROWS).max(1) * CHUNK_ROWS
        }
    }
}

/// Checks the shape and the finiteness of one image's descriptors.
fn checked_descriptors(image: usize, data: &[f32], count: usize, dim: usize) -> Result<Descriptors<'_>, MatchError> {
    let shape_error = || MatchError::Shape { image, len: data.len(), count, dim };
    if count.checked_mul(dim).ok_or_else(shape_error)? != data.len() || (dim == 0 && count > 0) {
        return Err(shape_error());
    }
    if u32::try_from(count).is_err() {
        return Err(MatchError::TooMany { image, count });
    }
    if let Some(row) = data.chunks_exact(dim.max(1)).position(|r| r.iter().any(|x| !x.is_finite())) {
        return Err(MatchError::NonFinite { image, row });
    }
    Ok(Descriptors { data, count, dim })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// `count` random unit rows of `dim` values.
    fn unit_rows(rng: &mut ChaCha8Rng, count: usize, dim: usize) -> Vec<f32> {
        let mut data: Vec<f32> = (0..count * dim).map(|_| rng.random::<f32>() - 0.5).collect();
        for row in data.chunks_exact_mut(dim) {
            let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
            row.iter_mut().for_each(|x| *x /= norm);
        }
        data
    }

    /// The reference's definition, literally, in f64 with the whole `P`.
    fn brute_force(d0: &[f32], d1: &[f32], dim: usize, m: &DualSoftmaxMatcher) -> Vec<(u32, u32)> {
        let (n0, n1) = (d0.len() / dim, d1.len() / dim);
        let s: Vec<f64> = (0..n0 * n1)
            .map(|k| {
                let (a, b) = (&d0[k / n1 * dim..][..dim], &d1[k % n1 * dim..][..dim]);
                m.inv_temperature as f64 * a.iter().zip(b).map(|(x, y)| (x * y) as f64).sum::<f64>()
            })
            .collect();
        let softmax_sum = |idx: &mut dyn Iterator<Item = usize>| -> f64 { idx.map(|k| s[k].exp()).sum() };
        let row_z: Vec<f64> = (0..n0).map(|i| softmax_sum(&mut (0..n1).map(|j| i * n1 + j))).collect();
        let col_z: Vec<f64> = (0..n1).map(|j| softmax_sum(&mut (0..n0).map(|i| i * n1 + j))).collect();
        let p = |i: usize, j: usize| s[i * n1 + j].exp().powi(2) / (row_z[i] * col_z[j]);
        let mut out = Vec::new();
        for i in 0..n0 {
            for j in 0..n1 {
                let v = p(i, j);
                let row_max = (0..n1).all(|jj| p(i, jj) <= v);
                let col_max = (0..n0).all(|ii| p(ii, j) <= v);
                if row_max && col_max && v >= m.threshold as f64 {
                    out.push((i as u32, j as u32));
                }
            }
        }
        out
    }

    fn pairs(matches: &[Match]) -> Vec<(u32, u32)> {
        matches.iter().map(|m| (m.i, m.j)).collect()
    }

    #[test]
    fn agrees_with_the_definition_on_noisy_copies() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let dim = 32;
        let d0 = unit_rows(&mut rng, 150, dim);
        // The first 100 rows of d1 are noisy copies of d0's, the rest distractors.
        let mut d1: Vec<f32> = d0[..100 * dim].iter().map(|x| x + 0.05 * (rng.random::<f32>() - 0.5)).collect();
        d1.extend(unit_rows(&mut rng, 70, dim));
        let matcher = DualSoftmaxMatcher::default();
        let ours = matcher.match_descriptors(&d0, 150, &d1, 170, dim).unwrap();
        assert_eq!(pairs(&ours), brute_force(&d0, &d1, dim, &matcher));
        assert!(ours.len() >= 90, "only {} matches", ours.len());
    }

    #[test]
    fn agrees_with_the_definition_at_a_high_inverse_temperature() {
        // 2 * 60 is beyond the common-shift range: the maxima-shifted sums.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (d0, d1) = (unit_rows(&mut rng, 120, 8), unit_rows(&mut rng, 90, 8));
        let matcher = DualSoftmaxMatcher { inv_temperature: 60.0, ..Default::default() };
        let ours = matcher.match_descriptors(&d0, 120, &d1, 90, 8).unwrap();
        assert_eq!(pairs(&ours), brute_force(&d0, &d1, 8, &matcher));
        assert!(ours.len() >= 20, "only {} matches", ours.len());
    }

    #[test]
    fn blocked_path_equals_whole_path_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let dim = 64;
        let d0 = unit_rows(&mut rng, 700, dim);
        let d1 = unit_rows(&mut rng, 650, dim);
        let whole = DualSoftmaxMatcher { threshold: 0.0, ..Default::default() };
        let blocked = DualSoftmaxMatcher { memory_budget_bytes: 70 * 650 * 4, ..whole.clone() };
        assert_eq!(blocked.block_rows(700, 650), 64);
        let a = whole.match_descriptors(&d0, 700, &d1, 650, dim).unwrap();
        let b = blocked.match_descriptors(&d0, 700, &d1, 650, dim).unwrap();
        assert!(!a.is_empty());
        assert_eq!(a, b);
    }

    #[test]
    fn duplicated_descriptors_keep_every_tie() {
        // Rows 1 and 2 of d1 are the same vector, d0's row 0: P[0, 1] and
        // P[0, 2] tie for the maximum of row 0 and each tops its column.
        let d0 = [1.0, 0.0, 0.0, 1.0];
        let d1 = [0.0, 1.0, 1.0, 0.0, 1.0, 0.0];
        let matches = DualSoftmaxMatcher::default().match_descriptors(&d0, 2, &d1, 3, 2).unwrap();
        assert_eq!(pairs(&matches), vec![(0, 1), (0, 2), (1, 0)]);
        assert_eq!(matches[0].confidence, matches[1].confidence);
    }

    #[test]
    fn threshold_removes_weak_mutual_maxima() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (d0, d1) = (unit_rows(&mut rng, 50, 16), unit_rows(&mut rng, 50, 16));
        let all = DualSoftmaxMatcher { threshold: 0.0, ..Default::default() };
        let strict = DualSoftmaxMatcher { threshold: 0.2, ..all.clone() };
        let loose = all.match_descriptors(&d0, 50, &d1, 50, 16).unwrap();
        let kept = strict.match_descriptors(&d0, 50, &d1, 50, 16).unwrap();
        let expected: Vec<Match> = loose.iter().copied().filter(|m| m.confidence >= 0.2).collect();
        assert!(kept.len() < loose.len());
        assert_eq!(kept, expected);
    }

    #[test]
    fn empty_images_have_no_matches() {
        let m = DualSoftmaxMatcher::default();
        assert!(m.match_descriptors(&[], 0, &[1.0, 0.0], 1, 2).unwrap().is_empty());
        assert!(m.match_descriptors(&[1.0, 0.0], 1, &[], 0, 2).unwrap().is_empty());
    }

    #[test]
    fn malformed_inputs_are_errors() {
        let m = DualSoftmaxMatcher::default();
        let shape = m.match_descriptors(&[1.0, 0.0, 0.0], 2, &[1.0, 0.0], 1, 2).unwrap_err();
        assert!(matches!(shape, MatchError::Shape { image: 0, len: 3, .. }), "{shape}");
        let nan = m.match_descriptors(&[1.0, 0.0], 1, &[0.0, 1.0, f32::NAN, 0.0], 2, 2).unwrap_err();
        assert!(matches!(nan, MatchError::NonFinite { image: 1, row: 1 }), "{nan}");
        let hot = DualSoftmaxMatcher { inv_temperature: f32::INFINITY, ..m };
        assert!(hot.match_descriptors(&[1.0], 1, &[1.0], 1, 1).is_err());
    }
}
