//! ReLU and the exact (erf) GELU with their backward passes, each one pass
//! over the map: candle differentiates its `relu` through a zeroed tensor,
//! a comparison, a conversion and a product, and its `gelu_erf` through a
//! graph of erf, exp and products.
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::model::config::Activation;
use crate::model::kernels::activation::{erf, gelu_erf_serial, relu_serial};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{self, multiversion};

/// Values a parallel task of the element-wise passes covers.
const CHUNK: usize = 1 << 14;

/// `max(x, 0)` element-wise, differentiable; the gradient at 0 is 0, as PyTorch's.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Pointwise(Activation::Relu))
}

/// `x * Phi(x)` element-wise, differentiable.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Pointwise(Activation::Gelu))
}

/// `activation` of `values`, in place, in parallel.
pub(crate) fn apply_in_place(activation: Activation, values: &mut [f32]) {
    values.par_chunks_mut(CHUNK).for_each(|c| match activation {
        Activation::Relu => relu_serial(c),
        Activation::Gelu => gelu_erf_serial(c),
    });
}

/// Turns `grad`, the gradient of `activated = activation(x)`, into that of `x`.
pub(crate) fn backward_in_place(activation: Activation, x: &[f32], activated: &[f32], grad: &mut [f32]) {
    match activation {
        Activation::Relu => relu_backward_in_place(activated, grad),
        Activation::Gelu => grad.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(g, x)| scale_by_gelu_derivative(x, g)),
    }
}

/// [`backward_in_place`] of a ReLU, from its output: positive exactly
/// where it passed its input on.
pub(crate) fn relu_backward_in_place(activated: &[f32], grad: &mut [f32]) {
    grad.par_chunks_mut(CHUNK).zip(activated.par_chunks(CHUNK)).for_each(|(g, y)| {
        g.iter_mut().zip(y).for_each(|(g, &y)| *g = if y > 0.0 { *g } else { 0.0 });
    });
}

struct Pointwise(Activation);

impl CustomOp1 for Pointwise {
    fn name(&self) -> &'static str {
        match self.0 {
            Activation::Relu => "relu",
            Activation::Gelu => "gelu-erf",
        }
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut out = contiguous_f32(storage, layout)?.to_vec();
        apply_in_place(self.0, &mut out);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, out: &Tensor, grad_out: &Tensor) -> Result<Option<Tensor>> {
        let grad = with_cpu_slice(x, |xs| {
            with_cpu_slice(out, |ys| {
                with_cpu_slice(grad_out, |g| {
                    let mut grad = g.to_vec();
                    backward_in_place(self.0, xs, ys, &mut grad);
                    grad
                })
            })
        })???;
        Ok(Some(Tensor::from_vec(grad, x.shape(), x.device())?))
    }
}

multiversion! {
    /// `g *= Phi(x) + x phi(x)`.
    fn scale_by_gelu_derivative(x: &[f32], g: &mut [f32]) {
        const INV_SQRT_2PI: f32 = 0.398_942_3;
        for (g, &v) in g.iter_mut().zip(x) {
            let cdf = 0.5 * (1.0 + erf(v * std::f32::consts::FRAC_1_SQRT_2));
            let pdf = INV_SQRT_2PI * simd::exp(-0.5 * v * v);
            *g *= v.mul_add(pdf, cdf);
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
    fn activation_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Values out to +-9: the erf's clamp and exp's small arguments.
        // None is exactly 0, where candle's ReLU gradient (1) and PyTorch's (0) differ.
        let x = Var::from_tensor(&seeded_normal(0.0, 3.0, (40_000,), 41)?)?;
        for (fast, reference) in [(gelu_erf(&x)?, x.gelu_erf()?), (relu(&x)?, x.relu()?)] {
            let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "forward differs by {diff}");
            assert_same_gradients(&weighted_sum(&fast, 42)?, &weighted_sum(&reference, 42)?, &[&x], 1e-4)?;
        }
        Ok(())
    }
}
