//! Matrix transposes on CPU, in parallel: the layout changes between the
//! backbone's channels-last maps, the encoder's token rows and NCHW, which
//! candle's strided copy does on the calling thread alone.
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use std::mem::MaybeUninit;

use super::with_cpu_slice;
use crate::model::Compute;

/// Columns of the input each parallel task writes as rows of the output.
const STRIP: usize = 16;

/// A 2-D tensor's transpose, contiguous.
pub fn transposed(compute: Compute, x: &Tensor) -> Result<Tensor> {
    if !compute.forward_kernels(&[x]) {
        return x.t()?.contiguous();
    }
    let (rows, cols) = x.dims2()?;
    let out = with_cpu_slice(x, |xs| transpose(xs, rows, cols))?;
    Tensor::from_vec(out, (cols, rows), x.device())
}

/// `x` `[rows, cols]` as `[cols, rows]`.
pub(crate) fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * cols);
    transpose_into(x, rows, cols, None, &mut out.spare_capacity_mut()[..rows * cols]);
    // SAFETY: `transpose_into` wrote all `rows * cols` values.
    unsafe { out.set_len(rows * cols) };
    out
}

/// `x` `[rows, cols]` as `[cols, rows]` into `out`, plus `add` (`rows`
/// values) on every output row; each task reads a strip of 16 columns (one
/// cache line of each row) and writes 16 output rows.
fn transpose_into(x: &[f32], rows: usize, cols: usize, add: Option<&[f32]>, out: &mut [MaybeUninit<f32>]) {
    if rows == 0 {
        return;
    }
    assert!(x.len() == rows * cols && out.len() == rows * cols && add.is_none_or(|a| a.len() == rows), "transpose: sizes");
    out.par_chunks_mut(rows * STRIP).enumerate().for_each(|(strip, dst)| {
        let first = strip * STRIP;
        // 8 x 8 blocks by vector shuffles where the CPU has AVX; the values
        // one at a time (scalar loads and strided stores) took 0.04-0.06 s
        // for each of the five 44-58 MB transposes of a 1024 px run.
        #[cfg(target_arch = "x86_64")]
        let blocked = if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: AVX is present; the blocks lie inside `x` and `dst`.
            unsafe { avx::blocks(x, rows, cols, first, add, dst) }
        } else {
            (0, 0)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let blocked = (0, 0);
        scalar_rest(x, rows, cols, first, add, dst, blocked);
    });
}

/// The values of the strip outside its first `blocked.0` input rows x
/// `blocked.1` columns, one at a time.
fn scalar_rest(
    x: &[f32],
    rows: usize,
    cols: usize,
    first: usize,
    add: Option<&[f32]>,
    dst: &mut [MaybeUninit<f32>],
    (done_rows, done_cols): (usize, usize),
) {
    let width = dst.len() / rows;
    for (i, row) in x.chunks_exact(cols).enumerate() {
        let skip = if i < done_rows { done_cols } else { 0 };
        let row = row[first..first + width].iter().enumerate().skip(skip);
        // Without `add`, values are copied as they are (adding 0 would turn -0 into +0).
        match add {
            Some(a) => row.for_each(|(j, &v)| {
                dst[j * rows + i].write(v + a[i]);
            }),
            None => row.for_each(|(j, &v)| {
                dst[j * rows + i].write(v);
            }),
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx {
    use std::arch::x86_64::*;
    use std::mem::MaybeUninit;

    /// The strip's whole 8 x 8 blocks (columns `first..` of `x`, written
    /// as rows of `dst`); returns how many input rows and columns they cover.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn blocks(
        x: &[f32],
        rows: usize,
        cols: usize,
        first: usize,
        add: Option<&[f32]>,
        dst: &mut [MaybeUninit<f32>],
    ) -> (usize, usize) {
        let width = dst.len() / rows;
        let (block_rows, block_cols) = (rows / 8 * 8, width / 8 * 8);
        let dst = dst.as_mut_ptr().cast::<f32>();
        for i in (0..block_rows).step_by(8) {
            let bias = add.map(|a| _mm256_loadu_ps(a[i..i + 8].as_ptr()));
            for j in (0..block_cols).step_by(8) {
                block(x[i * cols + first + j..].as_ptr(), cols, dst.add(j * rows + i), rows, bias);
            }
        }
        (block_rows, block_cols)
    }

    /// Transposes the 8 x 8 block at `src` (rows `src_stride` apart) to
    /// `dst` (rows `dst_stride` apart), plus `bias` on every output row.
    #[target_feature(enable = "avx")]
    unsafe fn block(src: *const f32, src_stride: usize, dst: *mut f32, dst_stride: usize, bias: Option<__m256>) {
        let r: [__m256; 8] = std::array::from_fn(|k| _mm256_loadu_ps(src.add(k * src_stride)));
        // Pairs of rows interleaved, then quadruples, then the 128-bit halves.
        let t: [__m256; 8] = std::array::from_fn(|k| {
            let (a, b) = (r[k / 4 * 4 + k % 4 / 2 * 2], r[k / 4 * 4 + k % 4 / 2 * 2 + 1]);
            if k % 2 == 0 {
                _mm256_unpacklo_ps(a, b)
            } else {
                _mm256_unpackhi_ps(a, b)
            }
        });
        let u: [__m256; 8] = std::array::from_fn(|k| {
            let (lo, hi) = (t[k / 4 * 4 + k % 4 / 2], t[k / 4 * 4 + k % 4 / 2 + 2]);
            if k % 2 == 0 {
                _mm256_shuffle_ps::<0x44>(lo, hi)
            } else {
                _mm256_shuffle_ps::<0xEE>(lo, hi)
            }
        });
        for k in 0..8 {
            let (a, b) = (u[k % 4], u[k % 4 + 4]);
            let column = if k < 4 { _mm256_permute2f128_ps::<0x20>(a, b) } else { _mm256_permute2f128_ps::<0x31>(a, b) };
            let column = match bias {
                Some(bias) => _mm256_add_ps(column, bias),
                None => column,
            };
            _mm256_storeu_ps(dst.add(k * dst_stride), column);
        }
    }
}

/// Maps `[1, d, H_l, W_l]` as one matrix of token rows `[Σ H_l W_l, d]`,
/// level after level, with row `l` of `level_rows` (`[levels, d]`) added
/// to the tokens of level `l` when given (the encoder's input and its
/// position encoding plus level embedding).
///
/// Written in place, level by level: transposing each, adding, and
/// concatenating with candle ran two of the three passes on one thread.
pub fn tokens_of_levels(compute: Compute, levels: &[Tensor], level_rows: Option<&Tensor>) -> Result<Tensor> {
    let mut inputs: Vec<&Tensor> = levels.iter().collect();
    inputs.extend(level_rows);
    if !compute.forward_kernels(&inputs) {
        return tokens_of_levels_ops(levels, level_rows);
    }
    let d = levels.first().map_or(Ok(0), |l| l.dim(1))?;
    let sizes = levels
        .iter()
        .map(|l| match l.dims4()? {
            (1, c, h, w) if c == d => Ok(h * w),
            dims => candle_core::bail!("tokens_of_levels: a level of shape {dims:?} among levels of {d} channels"),
        })
        .collect::<Result<Vec<_>>>()?;
    let total: usize = sizes.iter().sum();
    let rows = level_rows.map(|r| with_cpu_slice(r, |r| r.to_vec())).transpose()?;
    let mut out = Vec::with_capacity(total * d);
    let mut start = 0;
    for (l, (level, &size)) in levels.iter().zip(&sizes).enumerate() {
        let add = rows.as_ref().map(|r| &r[l * d..(l + 1) * d]);
        let dst = &mut out.spare_capacity_mut()[start * d..(start + size) * d];
        with_cpu_slice(level, |xs| transpose_into(xs, d, size, add, dst))?;
        start += size;
    }
    // SAFETY: every level's transpose wrote its `size * d` values.
    unsafe { out.set_len(total * d) };
    Tensor::from_vec(out, (total, d), &candle_core::Device::Cpu)
}

/// [`tokens_of_levels`] in candle tensor ops (other devices, training).
fn tokens_of_levels_ops(levels: &[Tensor], level_rows: Option<&Tensor>) -> Result<Tensor> {
    let tokens = levels
        .iter()
        .enumerate()
        .map(|(l, t)| {
            let t = t.squeeze(0)?.flatten_from(1)?.t()?;
            match level_rows {
                Some(rows) => t.broadcast_add(&rows.get(l)?),
                None => Ok(t),
            }
        })
        .collect::<Result<Vec<_>>>()?;
    Tensor::cat(&tokens, 0)?.contiguous()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::seeded_normal;

    #[test]
    fn tokens_of_levels_matches_the_tensor_ops() -> Result<()> {
        // 13 channels: whole 8 x 8 blocks and a remainder of rows.
        let levels = [seeded_normal(0.0, 1.0, (1, 13, 7, 9), 101)?, seeded_normal(0.0, 1.0, (1, 13, 3, 2), 102)?];
        let rows = seeded_normal(0.0, 1.0, (2, 13), 103)?;
        for add in [None, Some(&rows)] {
            let (fast, slow) = (tokens_of_levels(Compute::default(), &levels, add)?, tokens_of_levels_ops(&levels, add)?);
            assert_eq!(fast.dims(), &[69, 13]);
            let diff = (fast - slow)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert_eq!(diff, 0.0);
        }
        Ok(())
    }

    #[test]
    fn matches_candles_transpose() -> Result<()> {
        for (r, c) in [(37, 50), (1, 5), (64, 16), (5, 1), (8, 8), (17, 9)] {
            let x = seeded_normal(0.0, 1.0, (r, c), 104)?;
            let diff = (transposed(Compute::default(), &x)? - x.t()?)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert_eq!(diff, 0.0, "{r}x{c}");
        }
        Ok(())
    }
}
