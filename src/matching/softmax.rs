//! First pass: the normalisers of both softmaxes of `S`.
//!
//! `softmax(S, dim=-1)[i, j] = exp(S_ij - a_i) / Z_i` with
//! `Z_i = sum_j exp(S_ij - a_i)` for any shift `a_i`, and likewise over the
//! columns; the shift only keeps the exponentials in range. Torch shifts by
//! the maximum. Here, when every `|S_ij|` is at most `B` with `2B` within
//! the exponent range of f32 (unit descriptors and the default inverse
//! temperature: `B = 20`), one common shift `B` serves every row and every
//! column, so that one exponential per entry feeds both sums. Otherwise the
//! shifts are the row and column maxima, as torch's.
//!
//! Rows are complete in every block, so their sums are direct; the sums of a
//! column are merged chunk by chunk (the log-sum-exp of a union is the
//! log-sum-exp of the parts' log-sum-exps). Chunks are fixed runs of
//! `CHUNK_ROWS` rows counted from row 0, merged in row order: the result does
//! not depend on the number of threads nor on the block size, so the whole
//! and the blocked matcher agree bit for bit.

use rayon::prelude::*;

use super::simd;
use super::similarity::SimilarityBlocks;

/// Rows of `S` one task processes; block sizes are multiples of it.
pub const CHUNK_ROWS: usize = 32;

/// Widest range of `S` for a common shift: `exp(-80)` is still a normal f32.
const COMMON_SHIFT_RANGE: f32 = 80.0;

/// `(shift, sum exp(x - shift))` of several sets of numbers at once.
#[derive(Clone, Debug)]
pub struct LogSumExp {
    pub shift: Vec<f32>,
    pub sum: Vec<f32>,
}

impl LogSumExp {
    /// `count` empty sets with a common shift.
    fn empty(count: usize, shift: f32) -> Self {
        Self { shift: vec![shift; count], sum: vec![0.0; count] }
    }

    /// Adds the numbers of `other`, set by set.
    fn merge(&mut self, other: &LogSumExp) {
        simd::merge_log_sum_exp(&mut self.shift, &mut self.sum, &other.shift, &other.sum);
    }

    /// `log(sum exp(x))` of every set.
    pub fn values(&self) -> Vec<f32> {
        self.shift.iter().zip(&self.sum).map(|(&a, &z)| a + z.ln()).collect()
    }

    /// `exp(x - lse)` of a value `x` of set `k`: the softmax probability of
    /// `x`, computed as torch's softmax does, the shifted exponential over
    /// the sum.
    pub fn softmax(&self, k: usize, x: f32) -> f32 {
        (x - self.shift[k]).exp() / self.sum[k]
    }
}

/// The normalisers of the row softmax (`dim=-1`) and the column softmax (`dim=-2`).
pub struct SoftmaxNormalisers {
    pub rows: LogSumExp,
    pub cols: LogSumExp,
}

impl SoftmaxNormalisers {
    /// One pass over `S` (`n0` x `n1`).
    pub fn compute(blocks: &mut SimilarityBlocks, n0: usize, n1: usize) -> Self {
        let bound = blocks.magnitude_bound();
        let common_shift = (2.0 * bound <= COMMON_SHIFT_RANGE).then_some(bound);
        let mut rows = LogSumExp { shift: Vec::with_capacity(n0), sum: Vec::with_capacity(n0) };
        let mut cols = LogSumExp::empty(n1, common_shift.unwrap_or(f32::NEG_INFINITY));
        blocks.for_each_block(|_, block| {
            let chunks: Vec<(LogSumExp, LogSumExp)> = block
                .par_chunks(CHUNK_ROWS * n1)
                .map(|chunk| match common_shift {
                    Some(shift) => common_shift_sums(chunk, n1, shift),
                    None => maxima_shifted_sums(chunk, n1),
                })
                .collect();
            for (chunk_rows, chunk_cols) in &chunks {
                rows.shift.extend_from_slice(&chunk_rows.shift);
                rows.sum.extend_from_slice(&chunk_rows.sum);
                cols.merge(chunk_cols);
            }
        });
        Self { rows, cols }
    }
}

/// Row sums and partial column sums of a run of complete rows, all shifted by `shift`.
fn common_shift_sums(chunk: &[f32], n1: usize, shift: f32) -> (LogSumExp, LogSumExp) {
    let mut cols = LogSumExp::empty(n1, shift);
    let row_sums: Vec<f32> = chunk.chunks_exact(n1).map(|row| simd::add_exp_into_row_sum(&mut cols.sum, row, shift)).collect();
    let rows = LogSumExp { shift: vec![shift; row_sums.len()], sum: row_sums };
    (rows, cols)
}

/// Row sums and partial column sums of a run of complete rows, shifted by
/// the row maxima and by the run's column maxima.
fn maxima_shifted_sums(chunk: &[f32], n1: usize) -> (LogSumExp, LogSumExp) {
    let mut rows = LogSumExp { shift: Vec::new(), sum: Vec::new() };
    let mut cols = LogSumExp::empty(n1, f32::NEG_INFINITY);
    for row in chunk.chunks_exact(n1) {
        let m = simd::row_max(row);
        rows.shift.push(m);
        rows.sum.push(simd::sum_exp(row, m));
        simd::max_into(&mut cols.shift, row);
    }
    for row in chunk.chunks_exact(n1) {
        simd::add_exp_into(&mut cols.sum, row, &cols.shift);
    }
    (rows, cols)
}
