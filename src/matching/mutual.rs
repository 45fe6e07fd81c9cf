//! Second pass: entries that are the maximum of their row and of their column.
//!
//! With the normalisers of the first pass the dual softmax is, in logs,
//! `log P_ij = (S_ij - lse_row_i) + (S_ij - lse_col_j)`, so that no `n0 x n1`
//! probability matrix is needed: each row's maximum and the entries equal to
//! it are found while the row is in cache, and the column maxima are carried
//! along. The log is monotone, so the row and column maxima of `log P` sit
//! where those of `P` do. Like the reference's `P == P.max(...)`, ties keep
//! every tied entry: the same float is compared with both maxima.

use rayon::prelude::*;

use super::simd;
use super::similarity::SimilarityBlocks;
use super::softmax::CHUNK_ROWS;

/// An entry that is the maximum of its row and of its column of `log P`.
#[derive(Clone, Copy, Debug)]
pub struct MutualMaximum {
    pub i: u32,
    pub j: u32,
    /// `S_ij`, from which the probability is computed.
    pub similarity: f32,
    log_p: f32,
}

/// All mutual maxima of `log P`, in row-major order.
pub fn mutual_maxima(blocks: &mut SimilarityBlocks, row_lse: &[f32], col_lse: &[f32]) -> Vec<MutualMaximum> {
    let n1 = col_lse.len();
    let mut col_max = vec![f32::NEG_INFINITY; n1];
    let mut row_maxima = Vec::new();
    blocks.for_each_block(|first_row, block| {
        let chunks: Vec<(Vec<MutualMaximum>, Vec<f32>)> = block
            .par_chunks(CHUNK_ROWS * n1)
            .enumerate()
            .map(|(c, chunk)| {
                let first = first_row + c * CHUNK_ROWS;
                row_maxima_of_chunk(chunk, first, &row_lse[first..], col_lse)
            })
            .collect();
        for (maxima, chunk_col_max) in chunks {
            row_maxima.extend(maxima);
            simd::max_into(&mut col_max, &chunk_col_max);
        }
    });
    row_maxima.retain(|m| m.log_p == col_max[m.j as usize]);
    row_maxima
}

/// The row maxima of a run of rows starting at `first_row`, and the run's
/// column maxima of `log P`.
fn row_maxima_of_chunk(chunk: &[f32], first_row: usize, row_lse: &[f32], col_lse: &[f32]) -> (Vec<MutualMaximum>, Vec<f32>) {
    let n1 = col_lse.len();
    let mut log_p = vec![0.0f32; n1];
    let mut col_max = vec![f32::NEG_INFINITY; n1];
    let mut maxima = Vec::new();
    let mut ties = Vec::new();
    for (r, row) in chunk.chunks_exact(n1).enumerate() {
        let row_max = simd::log_dual_softmax(&mut log_p, &mut col_max, row, row_lse[r], col_lse);
        ties.clear();
        simd::find_equal(&log_p, row_max, &mut ties);
        maxima.extend(ties.iter().map(|&j| MutualMaximum { i: (first_row + r) as u32, j: j as u32, similarity: row[j], log_p: row_max }));
    }
    (maxima, col_max)
}
