//! Matrix transposes on CPU, in parallel: the layout changes between the
//! backbone's channels-last maps, the encoder's token rows and NCHW, which
//! candle's strided copy does on the calling thread alone.
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use std::mem::MaybeUninit;

use super::{use_cpu_kernels, with_cpu_slice};

/// Columns of the input each parallel task writes as rows of the output.
const STRIP: usize = 16;

/// A 2-D tensor's transpose, contiguous.
pub fn transposed(x: &Tensor) -> Result<Tensor> {
    if !use_cpu_kernels(&[x]) {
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
    out.par_chunks_mut(rows * STRIP).enumerate().for_each(|(strip, dst)| {
        let first = strip * STRIP;
        let width = dst.len() / rows;
        for (i, row) in x.chunks_exact(cols).enumerate() {
            let row = row[first..first + width].iter().enumerate();
            // Without `add`, values are copied as they are (adding 0 would turn -0 into +0).
            match add {
                Some(a) => row.for_each(|(j, &v)| { dst[j * rows + i].write(v + a[i]); }),
                None => row.for_each(|(j, &v)| { dst[j * rows + i].write(v); }),
            }
        }
    });
}

/// Maps `[1, d, H_l, W_l]` as one matrix of token rows `[Σ H_l W_l, d]`,
/// level after level, with row `l` of `level_rows` (`[levels, d]`) added
/// to the tokens of level `l` when given (the encoder's input and its
/// position encoding plus level embedding).
///
/// Written in place, level by level: transposing each, adding, and
/// concatenating with candle ran two of the three passes on one thread.
pub fn tokens_of_levels(levels: &[Tensor], level_rows: Option<&Tensor>) -> Result<Tensor> {
    let mut inputs: Vec<&Tensor> = levels.iter().collect();
    inputs.extend(level_rows);
    if !use_cpu_kernels(&inputs) {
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
    use candle_core::Device;

    #[test]
    fn tokens_of_levels_matches_the_tensor_ops() -> Result<()> {
        let dev = Device::Cpu;
        let levels = [Tensor::randn(0f32, 1.0, (1, 5, 7, 9), &dev)?, Tensor::randn(0f32, 1.0, (1, 5, 3, 2), &dev)?];
        let rows = Tensor::randn(0f32, 1.0, (2, 5), &dev)?;
        for add in [None, Some(&rows)] {
            let (fast, slow) = (tokens_of_levels(&levels, add)?, tokens_of_levels_ops(&levels, add)?);
            assert_eq!(fast.dims(), &[69, 5]);
            let diff = (fast - slow)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert_eq!(diff, 0.0);
        }
        Ok(())
    }

    #[test]
    fn matches_candles_transpose() -> Result<()> {
        for (r, c) in [(37, 50), (1, 5), (64, 16), (5, 1)] {
            let x = Tensor::randn(0f32, 1.0, (r, c), &Device::Cpu)?;
            let diff = (transposed(&x)? - x.t()?)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert_eq!(diff, 0.0, "{r}x{c}");
        }
        Ok(())
    }
}
