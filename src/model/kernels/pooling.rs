//! Max pooling with a stride equal to its window (the keypoint branch's 2x2
//! and 4x4 downsampling), output rows in parallel, with a backward pass
//! that gives each window's gradient to its first maximum, as PyTorch's
//! does. candle's op runs on the calling thread alone, and its backward
//! pass scales each window's gradient by the share of the window's values
//! that equal the maximum (1/k^2 for a single maximum).
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor, D};
use rayon::prelude::*;

use super::{contiguous_f32, with_cpu_slice};
use crate::buffers::{par_overwrite, par_zeros};
use crate::model::Compute;

/// `x.max_pool2d(k)`: windows of `k x k`, stride `k`, no padding, the last
/// rows and columns that do not fill a window dropped; differentiable.
pub fn max_pool2d(compute: Compute, x: &Tensor, k: usize) -> Result<Tensor> {
    if k == 0 {
        candle_core::bail!("max pooling: a window of 0");
    }
    if compute.kernels_on(x.device()) {
        x.contiguous()?.apply_op1(MaxPool { k })
    } else {
        max_pool2d_ops(x, k)
    }
}

/// The tensor-ops twin: each window as a last axis, and the sum of its
/// values weighted by the one-hot mask of its first maximum, so that the
/// gradient goes where PyTorch's does (candle's `max` would give it to
/// every value that ties).
pub fn max_pool2d_ops(x: &Tensor, k: usize) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let (oh, ow) = (h / k, w / k);
    let windows = x.narrow(2, 0, oh * k)?.narrow(3, 0, ow * k)?.reshape((n, c, oh, k, ow, k))?;
    let windows = windows.permute((0, 1, 2, 4, 3, 5))?.reshape((n, c, oh, ow, k * k))?;
    let first = windows.argmax_keepdim(D::Minus1)?;
    let positions = Tensor::arange(0u32, (k * k) as u32, x.device())?;
    let one_hot = positions.broadcast_as(windows.shape())?.eq(&first.broadcast_as(windows.shape())?)?.to_dtype(x.dtype())?;
    (windows * one_hot)?.sum(D::Minus1)
}

struct MaxPool {
    k: usize,
}

impl MaxPool {
    /// `(h, w)` of the input and `(oh, ow)` of the output.
    fn sizes(&self, shape: &Shape) -> Result<((usize, usize), (usize, usize))> {
        let (_, _, h, w) = shape.dims4()?;
        Ok(((h, w), (h / self.k, w / self.k)))
    }
}

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "max-pool"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let xs = contiguous_f32(storage, layout)?;
        let ((h, w), (oh, ow)) = self.sizes(layout.shape())?;
        let (n, c, _, _) = layout.shape().dims4()?;
        let k = self.k;
        let out = par_overwrite(n * c * oh * ow, ow.max(1), |row, out| {
            let (plane, y) = (row / oh, row % oh);
            out.fill(f32::NEG_INFINITY);
            for line in xs[(plane * h + y * k) * w..][..k * w].chunks_exact(w) {
                for (o, window) in out.iter_mut().zip(line.chunks_exact(k)) {
                    *o = window.iter().fold(*o, |m, &v| m.max(v));
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n, c, oh, ow))))
    }

    fn bwd(&self, x: &Tensor, out: &Tensor, grad_out: &Tensor) -> Result<Option<Tensor>> {
        let ((h, w), (oh, ow)) = self.sizes(x.shape())?;
        let k = self.k;
        let mut grad = par_zeros(x.elem_count());
        with_cpu_slice(x, |xs| {
            with_cpu_slice(out, |maxima| {
                with_cpu_slice(grad_out, |g| {
                    // A plane's gradient takes only its own windows' gradients.
                    grad.par_chunks_mut(h * w).enumerate().for_each(|(plane, dst)| {
                        let src = &xs[plane * h * w..][..h * w];
                        for y in 0..oh {
                            for x in 0..ow {
                                let at = (plane * oh + y) * ow + x;
                                let mut window = (0..k * k).map(|t| (y * k + t / k) * w + x * k + t % k);
                                if let Some(i) = window.find(|&i| src[i] == maxima[at]) {
                                    dst[i] += g[at];
                                }
                            }
                        }
                    });
                })
            })
        })???;
        Ok(Some(Tensor::from_vec(grad, x.shape(), x.device())?))
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn matches_candles_max_pool() -> Result<()> {
        // Sizes that leave rows and columns out of the last windows.
        let x = seeded_normal(0.0, 1.0, (2, 3, 17, 22), 101)?;
        for k in [2, 4] {
            let (ours, twin, candle) = (max_pool2d(Compute::default(), &x, k)?, max_pool2d_ops(&x, k)?, x.max_pool2d(k)?);
            assert_eq!(ours.dims(), candle.dims());
            for other in [twin, candle] {
                let diff = (&ours - other)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert_eq!(diff, 0.0, "k {k}");
            }
        }
        Ok(())
    }

    #[test]
    fn max_pool_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Values rounded to a coarse grid, so that many windows tie.
        let x = Var::from_tensor(&(seeded_normal(0.0, 1.0, (2, 3, 17, 22), 102)? * 2.0)?.round()?.clamp(-1f32, 1f32)?)?;
        for k in [2, 4] {
            let (fast, reference) = (max_pool2d(Compute::default(), &x, k)?, max_pool2d_ops(&x, k)?);
            assert_same_gradients(&weighted_sum(&fast, 103)?, &weighted_sum(&reference, 103)?, &[&x], 0.0)?;
        }
        Ok(())
    }

    #[test]
    fn a_window_of_ties_gives_its_gradient_to_its_first_maximum() -> Result<()> {
        // ReLU outputs tie at zero: PyTorch's max pooling picks the window's first index.
        let x = Var::from_tensor(&Tensor::zeros((1, 1, 4, 6), candle_core::DType::F32, &candle_core::Device::Cpu)?)?;
        let grads = max_pool2d(Compute::default(), &x, 2)?.sum_all()?.backward()?;
        let grad: Vec<Vec<f32>> = grads.get(&x).expect("gradient").squeeze(0)?.squeeze(0)?.to_vec2()?;
        for (y, row) in grad.iter().enumerate() {
            for (x, &g) in row.iter().enumerate() {
                assert_eq!(g, if y % 2 == 0 && x % 2 == 0 { 1.0 } else { 0.0 }, "at ({y}, {x})");
            }
        }
        Ok(())
    }
}
