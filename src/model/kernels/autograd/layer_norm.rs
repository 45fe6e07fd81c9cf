//! LayerNorm over the last dimension with its backward pass, row by row:
//! with `x^ = (x - mean) / sigma` and `h = dY * weight`,
//! `dX = (h - mean(h) - x^ mean(h x^)) / sigma`, `dweight = sum dY x^`,
//! `dbias = sum dY`.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, D};
use rayon::prelude::*;

use super::{like_inputs, sum_in_order, ThreeGradients, REDUCTION_ROWS};
use crate::model::kernels::layer_norm::NormWeights;
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{lane_sum, multiversion};

/// `x` `[..., d]`, `weight` and `bias` `[d]`; PyTorch's conventions
/// (biased variance, `eps` inside the square root); differentiable in all three.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    if weight.dims1()? != x.dim(D::Minus1)? || bias.dims1()? != weight.dims1()? {
        candle_core::bail!("layer norm: input {:?} does not fit weight {:?} and bias {:?}", x.shape(), weight.shape(), bias.shape());
    }
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, LayerNorm { eps })
}

struct LayerNorm {
    eps: f32,
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let norm = NormWeights { weight: contiguous_f32(s2, l2)?, bias: contiguous_f32(s3, l3)?, eps: self.eps };
        Ok((CpuStorage::F32(norm.par_rows(contiguous_f32(s1, l1)?, None)), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, bias: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let [grad_x, grad_weight, grad_bias] =
            with_cpu_slice(x, |xs| with_cpu_slice(weight, |w| with_cpu_slice(grad_out, |g| backward(xs, w, self.eps, g))))???;
        like_inputs([(grad_x, x), (grad_weight, weight), (grad_bias, bias)])
    }
}

/// The backward pass of the norm of the rows of `x` (rows of
/// `weight.len()` values) for `grad_out`: the gradients of the input, the
/// weight and the bias.
pub(crate) fn backward(x: &[f32], weight: &[f32], eps: f32, grad_out: &[f32]) -> [Vec<f32>; 3] {
    let d = weight.len();
    let mut grad_x = vec![0f32; x.len()];
    let partials: Vec<Vec<f32>> = grad_x
        .par_chunks_mut(REDUCTION_ROWS * d)
        .zip(x.par_chunks(REDUCTION_ROWS * d).zip(grad_out.par_chunks(REDUCTION_ROWS * d)))
        .map(|(dx, (x, g))| {
            // The weight's gradient, then the bias's.
            let mut sums = vec![0f32; 2 * d];
            backward_rows(x, g, weight, eps, dx, &mut sums);
            sums
        })
        .collect();
    let mut sums = sum_in_order(partials, 2 * d);
    let grad_bias = sums.split_off(d);
    [grad_x, sums, grad_bias]
}

multiversion! {
    /// The input's gradient of the rows `x` into `dx`, and their shares of
    /// the weight's and the bias's gradients added to `sums` (`[2, d]`).
    fn backward_rows(x: &[f32], g: &[f32], weight: &[f32], eps: f32, dx: &mut [f32], sums: &mut [f32]) {
        let d = weight.len();
        let (d_weight, d_bias) = sums.split_at_mut(d);
        for ((x, g), dx) in x.chunks_exact(d).zip(g.chunks_exact(d)).zip(dx.chunks_exact_mut(d)) {
            let mean = lane_sum(x, |v| v) / d as f32;
            let inv = 1.0 / (lane_sum(x, |v| (v - mean) * (v - mean)) / d as f32 + eps).sqrt();
            // dx holds h = g * weight, then the gradient.
            dx.iter_mut().zip(g).zip(weight).for_each(|((h, g), w)| *h = g * w);
            let mean_h = lane_sum(dx, |h| h) / d as f32;
            let mean_hx = dx.iter().zip(x).fold(0f32, |s, (h, v)| h.mul_add((v - mean) * inv, s)) / d as f32;
            for (((h, v), g), (dw, db)) in dx.iter_mut().zip(x).zip(g).zip(d_weight.iter_mut().zip(d_bias.iter_mut())) {
                let xhat = (v - mean) * inv;
                *h = (*h - mean_h - xhat * mean_hx) * inv;
                *dw = g.mul_add(xhat, *dw);
                *db += g;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn layer_norm_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // 600 rows: two reduction chunks and a partial one.
        let x = Var::from_tensor(&seeded_normal(0.5, 2.0, (2, 300, 40), 31)?)?;
        let w = Var::from_tensor(&seeded_normal(1.0, 0.2, 40, 32)?)?;
        let b = Var::from_tensor(&seeded_normal(0.0, 0.2, 40, 33)?)?;
        let fast = layer_norm(&x, &w, &b, 1e-5)?;
        let reference = candle_nn::ops::layer_norm_slow(&x, &w, &b, 1e-5)?;
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 34)?, &weighted_sum(&reference, 34)?, &[&x, &w, &b], 1e-4)
    }
}
