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
//! The default x86-64 target only promises SSE2, so each kernel is compiled a
//! second and third time with AVX-512 and AVX2 enabled and picked at run time.
//! Every variant performs the same operations in the same order per lane, so
//! all of them return bit-identical results: the matches do not depend on the
//! CPU the program runs on.

/// Lanes of every reduction: one AVX-512 register of f32.
const LANES: usize = 16;

/// Compiles `$name` for the portable target and, on x86-64, for AVX-512 and
/// AVX2, and dispatches to the best one the CPU supports.
macro_rules! multiversion {
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn portable($($arg: $ty),*) $(-> $ret)? $body

            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }

                if std::arch::is_x86_feature_detected!("avx512f") {
                    // SAFETY: the CPU supports the features the variant was compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            portable($($arg),*)
        }
    };
}

/// `exp(x)` with a relative error of a few ulp, for `x <= 88`.
///
/// Cephes' single-precision scheme: `x = n ln2 + r` with `|r| <= ln2 / 2`, a
/// degree-6 polynomial for `exp(r)`, and `2^n` assembled in the exponent bits.
/// Arguments below -87.3 return `exp(-87.3)` (about 1e-38) instead of a
/// denormal: the kernels only add such terms to sums of at least 1.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // Adding 1.5 * 2^23 rounds to an integer and leaves it in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = if x < -87.3 { -87.3 } else { x };
    let shifted = x * std::f32::consts::LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.000_000_1e-1;
    let exp_r = p * r * r + r + 1.0;
    let n_int = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    exp_r * f32::from_bits(((n_int + 127) << 23) as u32)
}

#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

#[inline(always)]
fn reduce_max(lanes: [f32; LANES], tail: &[f32]) -> f32 {
    tail.iter()
        .fold(lanes.into_iter().fold(f32::NEG_INFINITY, max), |m, &x| {
            max(m, x)
        })
}

multiversion! {
    /// The largest value of a non-empty row.
    pub fn row_max(row: &[f32]) -> f32 {
        let mut lanes = [f32::NEG_INFINITY; LANES];
        let chunks = row.chunks_exact(LANES);
        let tail = chunks.remainder();
        for chunk in chunks {
            for (lane, &x) in lanes.iter_mut().zip(chunk) {
                *lane = max(*lane, x);
            }
        }
        reduce_max(lanes, tail)
    }
}

multiversion! {
    /// `sum_j exp(row_j - shift)`.
    pub fn sum_exp(row: &[f32], shift: f32) -> f32 {
        let mut lanes = [0.0f32; LANES];
        let chunks = row.chunks_exact(LANES);
        let tail = chunks.remainder();
        for chunk in chunks {
            for (lane, &x) in lanes.iter_mut().zip(chunk) {
                *lane += exp(x - shift);
            }
        }
        let tail_sum: f32 = tail.iter().map(|&x| exp(x - shift)).sum();
        lanes.iter().sum::<f32>() + tail_sum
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
    fn exp_is_accurate_over_the_range_the_softmax_uses() {
        let mut worst = 0.0f64;
        for k in 0..=200_000 {
            let x = -87.0 + 87.0 * k as f32 / 200_000.0;
            let rel = ((exp(x) as f64 - (x as f64).exp()) / (x as f64).exp()).abs();
            worst = worst.max(rel);
        }
        assert!(
            worst < 4.0 * f32::EPSILON as f64,
            "worst relative error {worst}"
        );
    }

    #[test]
    fn kernels_agree_with_scalar_definitions() {
        let row: Vec<f32> = (0..37)
            .map(|k| ((k * 7919) % 101) as f32 / 10.0 - 5.0)
            .collect();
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
