//! Matrix transposes on CPU, in parallel: the layout changes between the
//! backbone's channels-last maps, the encoder's token rows and NCHW, which
//! candle's strided copy does on the calling thread alone.
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::{par_zeros, use_cpu_kernels, with_cpu_slice};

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

/// `x` `[rows, cols]` as `[cols, rows]`; each task reads a strip of 16
/// columns (one cache line of each row) and writes 16 output rows.
fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = par_zeros(rows * cols);
    if rows == 0 {
        return out;
    }
    out.par_chunks_mut(rows * STRIP).enumerate().for_each(|(strip, dst)| {
        let first = strip * STRIP;
        let width = dst.len() / rows;
        for (i, row) in x.chunks_exact(cols).enumerate() {
            for (j, &v) in row[first..first + width].iter().enumerate() {
                dst[j * rows + i] = v;
            }
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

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
