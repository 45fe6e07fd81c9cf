//! First pass: the normalisers of both softmaxes of `S`.
//!
//! `softmax(S, dim=-1)[i, j] = exp(S_ij - m_i) / Z_i` with the row maximum
//! `m_i` and `Z_i = sum_j exp(S_ij - m_i)`, and likewise over the columns.
//! Rows are complete in every block, so their statistics are direct; the
//! statistics of a column are merged chunk by chunk (the log-sum-exp of a
//! union is the log-sum-exp of the parts' log-sum-exps).
//!
//! Chunks are fixed runs of `CHUNK_ROWS` rows counted from row 0, merged in
//! row order: the result does not depend on the number of threads nor on the
//! block size, so the whole and the blocked matcher agree bit for bit.

use rayon::prelude::*;

use super::simd;
use super::similarity::SimilarityBlocks;

/// Rows of `S` one task processes; block sizes are multiples of it.
pub const CHUNK_ROWS: usize = 32;

/// Running `(max, sum exp(x - max))` of several sets of numbers at once.
#[derive(Clone, Debug)]
pub struct LogSumExp {
    pub max: Vec<f32>,
    pub sum: Vec<f32>,
}

impl LogSumExp {
    /// `count` empty sets.
    fn empty(count: usize) -> Self {
        Self {
            max: vec![f32::NEG_INFINITY; count],
            sum: vec![0.0; count],
        }
    }

    /// Adds the numbers of `other`, set by set.
    fn merge(&mut self, other: &LogSumExp) {
        simd::merge_log_sum_exp(&mut self.max, &mut self.sum, &other.max, &other.sum);
    }

    /// `log(sum exp(x))` of every set.
    pub fn values(&self) -> Vec<f32> {
        self.max
            .iter()
            .zip(&self.sum)
            .map(|(&m, &z)| m + z.ln())
            .collect()
    }

    /// `exp(x - lse)` of a value `x` of set `k`, computed as torch's softmax
    /// does: the exponential relative to the maximum, over the sum.
    pub fn softmax(&self, k: usize, x: f32) -> f32 {
        (x - self.max[k]).exp() / self.sum[k]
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
        let mut rows = LogSumExp {
            max: Vec::with_capacity(n0),
            sum: Vec::with_capacity(n0),
        };
        let mut cols = LogSumExp::empty(n1);
        blocks.for_each_block(|_, block| {
            let chunks: Vec<(LogSumExp, LogSumExp)> = block
                .par_chunks(CHUNK_ROWS * n1)
                .map(|chunk| chunk_statistics(chunk, n1))
                .collect();
            for (chunk_rows, chunk_cols) in &chunks {
                rows.max.extend_from_slice(&chunk_rows.max);
                rows.sum.extend_from_slice(&chunk_rows.sum);
                cols.merge(chunk_cols);
            }
        });
        Self { rows, cols }
    }
}

/// Row statistics and partial column statistics of a run of complete rows.
fn chunk_statistics(chunk: &[f32], n1: usize) -> (LogSumExp, LogSumExp) {
    let mut rows = LogSumExp {
        max: Vec::new(),
        sum: Vec::new(),
    };
    let mut cols = LogSumExp::empty(n1);
    for row in chunk.chunks_exact(n1) {
        let m = simd::row_max(row);
        rows.max.push(m);
        rows.sum.push(simd::sum_exp(row, m));
        simd::max_into(&mut cols.max, row);
    }
    for row in chunk.chunks_exact(n1) {
        simd::add_exp_into(&mut cols.sum, row, &cols.max);
    }
    (rows, cols)
}
