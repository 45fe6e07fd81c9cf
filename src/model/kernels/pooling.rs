//! Max pooling with a stride equal to its window (the keypoint branch's 2x2
//! and 4x4 downsampling), output rows in parallel: candle's op runs on the
//! calling thread alone.
use candle_core::{Result, Tensor};

use super::with_cpu_slice;
use crate::buffers::par_overwrite;
use crate::model::Compute;

/// `x.max_pool2d(k)`: windows of `k x k`, stride `k`, no padding, the last
/// rows and columns that do not fill a window dropped.
pub fn max_pool2d(compute: Compute, x: &Tensor, k: usize) -> Result<Tensor> {
    if !compute.forward_kernels(&[x]) || k == 0 {
        return x.max_pool2d(k);
    }
    let (n, c, h, w) = x.dims4()?;
    let (oh, ow) = (h / k, w / k);
    let out = with_cpu_slice(x, |xs| {
        par_overwrite(n * c * oh * ow, ow, |row, out| {
            let (plane, y) = (row / oh, row % oh);
            out.fill(f32::NEG_INFINITY);
            for line in xs[(plane * h + y * k) * w..][..k * w].chunks_exact(w) {
                for (o, window) in out.iter_mut().zip(line.chunks_exact(k)) {
                    *o = window.iter().fold(*o, |m, &v| m.max(v));
                }
            }
        })
    })?;
    Tensor::from_vec(out, (n, c, oh, ow), x.device())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::seeded_normal;

    #[test]
    fn matches_candles_max_pool() -> Result<()> {
        // Sizes that leave rows and columns out of the last windows.
        let x = seeded_normal(0.0, 1.0, (2, 3, 17, 22), 101)?;
        for k in [2, 4] {
            let (ours, candle) = (max_pool2d(Compute::default(), &x, k)?, x.max_pool2d(k)?);
            assert_eq!(ours.dims(), candle.dims());
            let diff = (ours - candle)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert_eq!(diff, 0.0, "k {k}");
        }
        Ok(())
    }
}
