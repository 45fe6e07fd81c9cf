//! Bilinear resize with its backward pass: each output value's gradient
//! goes back to its four source values with their interpolation weights,
//! along y into a `[h_in, w]` plane, then along x. Off the CPU kernels the
//! resize is two products with interpolation matrices, whose gradients
//! candle computes as two more products and their accumulations.
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::buffers::par_zeros;
use crate::model::kernels::resize::{linear_taps, resize_planes, LinearTap};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};

/// `x` `[n, c, h_in, w_in]` resized to `[n, c, h, w]` as
/// `upsample_bilinear2d`; differentiable.
pub fn resize_bilinear(x: &Tensor, h: usize, w: usize, align_corners: bool) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Resize { h, w, align_corners })
}

struct Resize {
    h: usize,
    w: usize,
    align_corners: bool,
}

impl CustomOp1 for Resize {
    fn name(&self) -> &'static str {
        "resize-bilinear"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h_in, w_in) = layout.shape().dims4()?;
        let out = resize_planes(contiguous_f32(storage, layout)?, (h_in, w_in), (self.h, self.w), self.align_corners);
        Ok((CpuStorage::F32(out), Shape::from((n, c, self.h, self.w))))
    }

    fn bwd(&self, x: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<Option<Tensor>> {
        let (_, _, h_in, w_in) = x.dims4()?;
        let rows = linear_taps(h_in, self.h, self.align_corners);
        let cols = linear_taps(w_in, self.w, self.align_corners);
        let mut grad = par_zeros(x.elem_count());
        with_cpu_slice(grad_out, |g| {
            grad.par_chunks_mut(h_in * w_in)
                .zip(g.par_chunks(self.h * self.w))
                .for_each(|(dst, g)| plane_backward(g, &rows, &cols, w_in, dst));
        })?;
        Ok(Some(Tensor::from_vec(grad, x.shape(), x.device())?))
    }
}

/// One plane's gradient `dst` (`[h_in, w_in]`, zeros) from the output's `g`.
fn plane_backward(g: &[f32], rows: &[LinearTap], cols: &[LinearTap], w_in: usize, dst: &mut [f32]) {
    let w = cols.len();
    let h_in = dst.len() / w_in;
    let mut along_y = vec![0f32; h_in * w];
    for (g_row, row) in g.chunks_exact(w).zip(rows) {
        for (r, weight) in [(row.first, 1.0 - row.t), (row.second, row.t)] {
            along_y[r * w..(r + 1) * w].iter_mut().zip(g_row).for_each(|(a, g)| *a += g * weight);
        }
    }
    for (dst_row, line) in dst.chunks_exact_mut(w_in).zip(along_y.chunks_exact(w)) {
        for (v, col) in line.iter().zip(cols) {
            dst_row[col.first] += v * (1.0 - col.t);
            dst_row[col.second] += v * col.t;
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::layers::resize_bilinear_ops;
    use crate::model::weights::seeded_normal;

    #[test]
    fn resize_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Up, down, the same size and mixed, both corner conventions.
        let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (2, 3, 7, 10), 61)?)?;
        for (h, w) in [(14, 20), (5, 8), (7, 10), (21, 3)] {
            for align in [false, true] {
                let (fast, reference) = (resize_bilinear(&x, h, w, align)?, resize_bilinear_ops(&x, h, w, align)?);
                let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-5, "{h}x{w} align_corners={align}: forward differs by {diff}");
                assert_same_gradients(&weighted_sum(&fast, 62)?, &weighted_sum(&reference, 62)?, &[&x], 1e-5)?;
            }
        }
        Ok(())
    }
}
