//! Compiling hot loops for the CPU at hand.
//!
//! The default x86-64 target only promises SSE2, so a kernel wrapped in
//! [`multiversion!`] is compiled a second and third time with AVX-512 and
//! AVX2 enabled and picked at run time. Every variant performs the same
//! operations in the same order, so results do not depend on the CPU.

/// Compiles `fn $name` for the portable target and, on x86-64, for AVX-512
/// and AVX2 (+FMA), and dispatches to the best one the CPU supports.
macro_rules! multiversion {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn portable($($arg: $ty),*) $(-> $ret)? $body

            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,fma")]
                fn avx512($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) $(-> $ret)? { portable($($arg),*) }

                if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU supports the features the variant was compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: as above.
                    return unsafe { avx2($($arg),*) };
                }
            }
            portable($($arg),*)
        }
    };
}
pub(crate) use multiversion;

/// `exp(x)` with a relative error of a few ulp, for `x <= 88`.
///
/// Cephes' single-precision scheme: `x = n ln2 + r` with `|r| <= ln2 / 2`,
/// a degree-6 polynomial for `exp(r)`, and `2^n` assembled in the exponent
/// bits; plain arithmetic, so that loops calling it vectorise. Arguments
/// below -87.3 return about 1e-38 instead of a denormal.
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
    p = p * r + 5e-1;
    let exp_r = p * r * r + r + 1.0;
    let n_int = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    exp_r * f32::from_bits(((n_int + 127) << 23) as u32)
}

/// `sum(f(v))` over 16 lanes, then across them: a fixed order that
/// vectorises (a single running float sum is a serial chain that the
/// compiler may not reorder).
#[inline(always)]
pub fn lane_sum(values: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut lanes = [0f32; 16];
    let chunks = values.chunks_exact(16);
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for chunk in chunks {
        lanes.iter_mut().zip(chunk).for_each(|(l, &v)| *l += f(v));
    }
    lanes.iter().sum::<f32>() + tail
}

/// `sum(a_i b_i)` over 8 lanes, then across them in pairs: short vectors
/// (a deformable-attention head's 8 channels) in one vector multiply,
/// where a single running sum is a serial chain of additions.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    let (chunks_a, chunks_b) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail = chunks_a.remainder().iter().zip(chunks_b.remainder()).fold(0f32, |t, (x, y)| x.mul_add(*y, t));
    for (x, y) in chunks_a.zip(chunks_b) {
        for ((lane, x), y) in lanes.iter_mut().zip(x).zip(y) {
            *lane = x.mul_add(*y, *lane);
        }
    }
    let [a0, a1, a2, a3, a4, a5, a6, a7] = lanes;
    ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7)) + tail
}

/// `a_i b_i` summed into lane `i % 8`: [`dot`]'s first step, for
/// [`row_sums8`] to finish many at once.
#[inline(always)]
pub fn lane_products8<const B: usize>(a: &[f32; B], b: &[f32; B]) -> [f32; 8] {
    let mut lanes = [0f32; 8];
    for (chunk_a, chunk_b) in a.chunks(8).zip(b.chunks(8)) {
        for ((lane, x), y) in lanes.iter_mut().zip(chunk_a).zip(chunk_b) {
            *lane = x.mul_add(*y, *lane);
        }
    }
    lanes
}

/// Each row's sum of its eight lanes, into `sums` (one a row), as
/// `((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))`: the order of AVX's
/// horizontal additions, which sum eight rows in seven instructions where
/// the compiler's reduction of a row at a time took some twenty.
pub fn row_sums8(rows: &[[f32; 8]], sums: &mut [f32]) {
    assert_eq!(rows.len(), sums.len(), "row_sums8: a sum a row");
    let (groups, tail) = rows.split_at(rows.len() / 8 * 8);
    let (group_sums, tail_sums) = sums.split_at_mut(groups.len());
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        for (group, out) in groups.chunks_exact(8).zip(group_sums.chunks_exact_mut(8)) {
            // SAFETY: the CPU has AVX, checked above.
            out.copy_from_slice(&unsafe { eight_row_sums_avx(group.try_into().expect("eight rows")) });
        }
        tail.iter().zip(tail_sums).for_each(|(row, sum)| *sum = row_sum8(row));
        return;
    }
    groups.iter().chain(tail).zip(group_sums.iter_mut().chain(tail_sums)).for_each(|(row, sum)| *sum = row_sum8(row));
}

/// One row's sum in [`row_sums8`]' order.
#[inline(always)]
fn row_sum8(r: &[f32; 8]) -> f32 {
    ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
}

/// [`row_sums8`] of eight rows: two rounds of `vhaddps` sum pairs and then
/// quadruples of lanes within each 128-bit half, and one addition adds the
/// halves.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn eight_row_sums_avx(rows: &[[f32; 8]; 8]) -> [f32; 8] {
    use std::arch::x86_64::*;
    // SAFETY: each row is eight floats, the 32 bytes an unaligned load reads.
    let r = rows.map(|row| unsafe { _mm256_loadu_ps(row.as_ptr()) });
    let (r01, r23) = (_mm256_hadd_ps(r[0], r[1]), _mm256_hadd_ps(r[2], r[3]));
    let (r45, r67) = (_mm256_hadd_ps(r[4], r[5]), _mm256_hadd_ps(r[6], r[7]));
    // Lane i of each half: row i's lanes 0-3 (low half) or 4-7 (high half).
    let (r0123, r4567) = (_mm256_hadd_ps(r01, r23), _mm256_hadd_ps(r45, r67));
    let low = _mm256_permute2f128_ps::<0x20>(r0123, r4567);
    let high = _mm256_permute2f128_ps::<0x31>(r0123, r4567);
    let mut sums = [0f32; 8];
    // SAFETY: `sums` has the eight floats the store writes.
    unsafe { _mm256_storeu_ps(sums.as_mut_ptr(), _mm256_add_ps(low, high)) };
    sums
}

/// The larger of `a` and `b`, `a` unless `b > a` (one `vmaxps`, unlike
/// `f32::max`, whose NaN rule does not vectorise).
#[inline(always)]
pub fn max(a: f32, b: f32) -> f32 {
    if b > a {
        b
    } else {
        a
    }
}

/// The largest of `values` (negative infinity for none), over 16 lanes
/// then across them, so that it vectorises as [`lane_sum`] does.
#[inline(always)]
pub fn lane_max(values: &[f32]) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; 16];
    let chunks = values.chunks_exact(16);
    let tail = chunks.remainder().iter().fold(f32::NEG_INFINITY, |m, &v| max(m, v));
    for chunk in chunks {
        lanes.iter_mut().zip(chunk).for_each(|(l, &v)| *l = max(*l, v));
    }
    lanes.iter().fold(tail, |m, &v| max(m, v))
}

/// Asks for the cache lines of `data` ahead of their use, where the
/// hardware prefetcher cannot guess the pattern (a no-op elsewhere).
#[inline(always)]
pub fn prefetch(data: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in data.chunks(16) {
        // SAFETY: a prefetch never faults; the address is inside `data`.
        unsafe { std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(line.as_ptr().cast()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate() {
        for i in -800..=800 {
            let x = i as f32 * 0.1;
            let rel = ((exp(x) as f64 - (x as f64).exp()) / (x as f64).exp()).abs();
            assert!(rel < 1e-6, "exp({x}) rel error {rel}");
        }
    }

    #[test]
    fn row_sums_add_each_rows_lanes_in_the_documented_order() {
        // Lanes of mixed magnitude, so that another order of addition
        // would round differently; 19 rows: two groups of eight and a tail.
        let rows: Vec<[f32; 8]> =
            (0..19).map(|r| std::array::from_fn(|i| ((r * 8 + i) as f32 * 0.37).sin() * 10f32.powi((i % 4) as i32 * 2 - 3))).collect();
        let mut sums = vec![0f32; rows.len()];
        row_sums8(&rows, &mut sums);
        for (row, sum) in rows.iter().zip(&sums) {
            assert_eq!(sum.to_bits(), row_sum8(row).to_bits(), "row {row:?}");
        }
    }
}
