//! The dual-softmax of `t * cosine` over a `rows x cols` matrix of cosines
//! of unit vectors, kept as its row and column sums of `exp(t (cosine - 1))`:
//! a cosine is at most 1, so no sum overflows and no maximum is needed,
//! and one pass over the matrix makes both sums. Stage 1's descriptor loss
//! and stage 2's reliability read it.
use rayon::prelude::*;

use crate::simd::{self, multiversion};

/// The row and column sums of one matrix of cosines.
pub(crate) struct DualSoftmax<'a> {
    pub cosines: &'a [f32],
    pub cols: usize,
    pub inverse_temperature: f32,
    pub row_sums: Vec<f32>,
    pub col_sums: Vec<f32>,
}

/// Columns a thread sums at a time (their sums stay in cache).
const COLUMN_BLOCK: usize = 512;

impl<'a> DualSoftmax<'a> {
    /// The sums of `cosines` (row-major, `cols` a row) at `inverse_temperature`.
    /// Each row's sum adds its column blocks in order, so the result does
    /// not depend on how the blocks are scheduled.
    pub fn of_cosines(cosines: &'a [f32], cols: usize, inverse_temperature: f32) -> Self {
        let rows = cosines.len() / cols;
        let blocks: Vec<(Vec<f32>, Vec<f32>)> = (0..cols.div_ceil(COLUMN_BLOCK))
            .into_par_iter()
            .map(|b| {
                let (first, width) = (b * COLUMN_BLOCK, COLUMN_BLOCK.min(cols - b * COLUMN_BLOCK));
                let (mut row_sums, mut col_sums) = (vec![0f32; rows], vec![0f32; width]);
                for (row, sum) in cosines.chunks_exact(cols).zip(&mut row_sums) {
                    *sum = add_exponentials(&row[first..first + width], &mut col_sums, inverse_temperature);
                }
                (row_sums, col_sums)
            })
            .collect();
        let mut row_sums = vec![0f32; rows];
        let mut col_sums = Vec::with_capacity(cols);
        for (rs, cs) in blocks {
            row_sums.iter_mut().zip(rs).for_each(|(s, r)| *s += r);
            col_sums.extend(cs);
        }
        Self { cosines, cols, inverse_temperature, row_sums, col_sums }
    }

    /// `ln P` of row `i`, column `j`: `2 t (cosine - 1) - ln row_i - ln col_j`.
    pub fn log_at(&self, i: usize, j: usize) -> f32 {
        let shifted = self.inverse_temperature * (self.cosines[i * self.cols + j] - 1.0);
        2.0 * shifted - self.row_sums[i].ln() - self.col_sums[j].ln()
    }

    /// `P` of row `i`, column `j`.
    pub fn at(&self, i: usize, j: usize) -> f32 {
        self.log_at(i, j).exp()
    }
}

multiversion! {
    /// Adds `exp(t (cosine - 1))` of each of `row` to its column's sum in
    /// `col_sums`; returns their sum (16 lanes, so that the loop vectorises).
    fn add_exponentials(row: &[f32], col_sums: &mut [f32], t: f32) -> f32 {
        let add = |sum: &mut f32, c: f32| {
            let e = simd::exp(t * (c - 1.0));
            *sum += e;
            e
        };
        let (mut chunks, mut sums) = (row.chunks_exact(16), col_sums.chunks_exact_mut(16));
        let mut lanes = [0f32; 16];
        for (chunk, sums) in (&mut chunks).zip(&mut sums) {
            for ((lane, sum), &c) in lanes.iter_mut().zip(sums).zip(chunk) {
                *lane += add(sum, c);
            }
        }
        let tail: f32 = chunks.remainder().iter().zip(sums.into_remainder()).map(|(&c, sum)| add(sum, c)).sum();
        lanes.iter().sum::<f32>() + tail
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::losses::l2_normalize_rows;

    #[test]
    fn the_one_pass_sums_are_the_definitions() {
        // 37 rows against 600 columns (two column blocks), cosines of seeded random unit vectors.
        let (rows, cols, t) = (37, 600, 20f32);
        let unit = |n, seed| l2_normalize_rows(&crate::model::weights::seeded_normal(0.0, 1.0, (n, 8), seed).unwrap()).unwrap();
        let cosines = unit(rows, 5).matmul(&unit(cols, 6).t().unwrap()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let p = DualSoftmax::of_cosines(&cosines, cols, t);
        let e: Vec<f64> = cosines.iter().map(|&c| (t as f64 * c as f64).exp()).collect();
        let row: Vec<f64> = e.chunks(cols).map(|r| r.iter().sum()).collect();
        let col: Vec<f64> = (0..cols).map(|j| (0..rows).map(|i| e[i * cols + j]).sum()).collect();
        for i in 0..rows {
            for j in 0..cols {
                let want = e[i * cols + j] / row[i] * e[i * cols + j] / col[j];
                // f32 logits of up to 20 (an ulp is 2e-6) and f32 sums of up to 600 terms.
                let got = p.at(i, j) as f64;
                assert!((got - want).abs() <= 2e-5 * want + 1e-12, "P[{i}, {j}] = {got}, want {want}");
            }
        }
    }
}
