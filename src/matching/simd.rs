//! Vectorisable row kernels for the two softmax passes.
//!
//! The matcher spends, besides the GEMM, its time in a few loops over
//! contiguous rows of the score matrix: maxima, sums of exponentials and the
//! log-probability of the dual softmax. They are written so that LLVM
//! vectorises them: sixteen independent lanes for every reduction (a float sum
//! or max with one accumulator is a serial dependency chain that the compiler
//! may not reorder) and an exponential built from plain arithmetic instead of
//! a libm call.
//!
//! Each kernel is compiled for AVX-512 and AVX2 as well and picked at run
//! time (`crate::simd::multiversion!`). Every variant performs the same operations in
//! the same order per lane, so all of them return bit-identical results: the
//! matches do not depend on the CPU the program runs on.

use crate::simd::{exp, lane_max, lane_sum, max, multiversion};

/// Lanes of every reduction: one AVX-512 register of f32.
const LANES: usize = 16;

#[inline(always)]
fn reduce_max(lanes: [f32; LANES], tail: &[f32]) -> f32 {
    tail.iter().fold(lanes.into_iter().fold(f32::NEG_INFINITY, max), |m, &x| max(m, x))
}

multiversion! {
    /// The largest value of a non-empty row.
    pub fn row_max(row: &[f32]) -> f32 {
        lane_max(row)
    }
}

multiversion! {
    /// `sum_j exp(row_j - shift)`.
    pub fn sum_exp(row: &[f32], shift: f32) -> f32 {
        lane_sum(row, |x| exp(x - shift))
    }
}

multiversion! {
    /// `acc_j = max(acc_j, row_j)`.
    pub fn max_into(acc: &mut [f32], row: &[f32]) {
        for (a, &x) in acc.iter_mut().zip(row) {
            *a = max(*a, x);
        }
    }
}

multiversion! {
    /// `acc_j += exp(row_j - shift_j)`.
    pub fn add_exp_into(acc: &mut [f32], row: &[f32], shift: &[f32]) {
        for ((a, &x), &s) in acc.iter_mut().zip(row).zip(shift) {
            *a += exp(x - s);
        }
    }
}

multiversion! {
    /// `acc_j += exp(row_j - shift)`; returns `sum_j exp(row_j - shift)`.
    pub fn add_exp_into_row_sum(acc: &mut [f32], row: &[f32], shift: f32) -> f32 {
        let mut lanes = [0.0f32; LANES];
        let mut accs = acc.chunks_exact_mut(LANES);
        let mut rows = row.chunks_exact(LANES);
        for (a, r) in (&mut accs).zip(&mut rows) {
            for k in 0..LANES {
                let e = exp(r[k] - shift);
                a[k] += e;
                lanes[k] += e;
            }
        }
        let mut tail_sum = 0.0f32;
        for (a, &x) in accs.into_remainder().iter_mut().zip(rows.remainder()) {
            let e = exp(x - shift);
            *a += e;
            tail_sum += e;
        }
        lanes.iter().sum::<f32>() + tail_sum
    }
}

multiversion! {
    /// Merges partial log-sum-exps `(max_b, sum_b)` into `(max_a, sum_a)`, per
    /// column: both become relative to the larger maximum.
    pub fn merge_log_sum_exp(max_a: &mut [f32], sum_a: &mut [f32], max_b: &[f32], sum_b: &[f32]) {
        for (((ma, sa), &mb), &sb) in max_a.iter_mut().zip(sum_a.iter_mut()).zip(max_b).zip(sum_b) {
            let m = max(*ma, mb);
            *sa = *sa * exp(*ma - m) + sb * exp(mb - m);
            *ma = m;
        }
    }
}

multiversion! {
    /// `out_j = (row_j - row_lse) + (row_j - col_lse_j)`, the log of the dual
    /// softmax probability, and `col_max_j = max(col_max_j, out_j)`; returns
    /// the row's maximum of `out`.
    pub fn log_dual_softmax(
        out: &mut [f32],
        col_max: &mut [f32],
        row: &[f32],
        row_lse: f32,
        col_lse: &[f32],
    ) -> f32 {
        let mut lanes = [f32::NEG_INFINITY; LANES];
        let mut outs = out.chunks_exact_mut(LANES);
        let mut maxs = col_max.chunks_exact_mut(LANES);
        let mut rows = row.chunks_exact(LANES);
        let mut cols = col_lse.chunks_exact(LANES);
        for (((o, m), r), c) in (&mut outs).zip(&mut maxs).zip(&mut rows).zip(&mut cols) {
            for k in 0..LANES {
                o[k] = (r[k] - row_lse) + (r[k] - c[k]);
                lanes[k] = max(lanes[k], o[k]);
                m[k] = max(m[k], o[k]);
            }
        }
        let tail = outs.into_remainder();
        let tail_max = maxs.into_remainder();
        for (((o, m), &s), &c) in tail.iter_mut().zip(tail_max).zip(rows.remainder()).zip(cols.remainder()) {
            *o = (s - row_lse) + (s - c);
            *m = max(*m, *o);
        }
        reduce_max(lanes, tail)
    }
}

multiversion! {
    /// Appends to `found` the indices of the values of `row` equal to `value`.
    pub fn find_equal(row: &[f32], value: f32, found: &mut Vec<usize>) {
        // Testing a whole chunk at once is a vector compare; the rare chunk
        // with a hit is then searched element by element.
        for (c, chunk) in row.chunks(LANES).enumerate() {
            if chunk.iter().fold(false, |hit, &x| hit | (x == value)) {
                let hits = chunk.iter().enumerate().filter(|&(_, &x)| x == value);
                found.extend(hits.map(|(k, _)| c * LANES + k));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_agree_with_scalar_definitions() {
        let row: Vec<f32> = (0..37).map(|k| ((k * 7919) % 101) as f32 / 10.0 - 5.0).collect();
        let scalar_max = row.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        assert_eq!(row_max(&row), scalar_max);

        let expected: f64 = row.iter().map(|&x| ((x - 2.0) as f64).exp()).sum();
        assert!((sum_exp(&row, 2.0) as f64 - expected).abs() < 1e-5 * expected);

        let col_lse: Vec<f32> = (0..37).map(|k| k as f32 * 0.1).collect();
        let mut out = vec![0.0; 37];
        let mut col_max = vec![0.0; 37];
        let m = log_dual_softmax(&mut out, &mut col_max, &row, 1.5, &col_lse);
        for (((&o, &cm), &s), &c) in out.iter().zip(&col_max).zip(&row).zip(&col_lse) {
            assert_eq!(o, (s - 1.5) + (s - c));
            assert_eq!(cm, o.max(0.0));
        }
        assert_eq!(m, out.iter().cloned().fold(f32::NEG_INFINITY, f32::max));

        let mut acc = vec![1.0f32; 37];
        let total = add_exp_into_row_sum(&mut acc, &row, 2.0);
        assert!((total as f64 - expected).abs() < 1e-5 * expected);
        for (&a, &x) in acc.iter().zip(&row) {
            assert!((a - 1.0 - (x - 2.0).exp()).abs() < 1e-6 * a);
        }

        let mut found = Vec::new();
        find_equal(&row, row[3], &mut found);
        let expected: Vec<usize> = (0..row.len()).filter(|&k| row[k] == row[3]).collect();
        assert_eq!(found, expected);
    }

    #[test]
    fn merged_log_sum_exp_equals_the_direct_one() {
        let a: Vec<f32> = vec![1.0, -3.0, 0.5];
        let b: Vec<f32> = vec![4.0, -2.0, 0.25];
        let (mut max_a, mut sum_a) = (a.clone(), vec![1.0; 3]);
        merge_log_sum_exp(&mut max_a, &mut sum_a, &b, &[1.0; 3]);
        for k in 0..3 {
            let direct = ((a[k] as f64).exp() + (b[k] as f64).exp()).ln();
            let merged = max_a[k] as f64 + (sum_a[k] as f64).ln();
            assert!((direct - merged).abs() < 1e-6);
        }
    }
}
