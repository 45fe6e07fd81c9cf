//! The exact (erf) GELU with its derivative, `Phi(x) + x phi(x)`, in one
//! pass: candle differentiates its `gelu_erf` through a graph of erf,
//! exp and products over the whole map.
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::model::kernels::activation::{erf, gelu_erf_serial};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{self, multiversion};

/// Values a parallel task of the element-wise passes covers.
const CHUNK: usize = 1 << 14;

/// `x * Phi(x)` element-wise, differentiable.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Gelu)
}

struct Gelu;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "gelu-erf"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut out = contiguous_f32(storage, layout)?.to_vec();
        out.par_chunks_mut(CHUNK).for_each(gelu_erf_serial);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<Option<Tensor>> {
        let grad = with_cpu_slice(x, |xs| {
            with_cpu_slice(grad_out, |g| {
                let mut grad = g.to_vec();
                backward_in_place(xs, &mut grad);
                grad
            })
        })??;
        Ok(Some(Tensor::from_vec(grad, x.shape(), x.device())?))
    }
}

/// Turns `grad`, the gradient of `gelu(x)`, into that of `x`.
pub(crate) fn backward_in_place(x: &[f32], grad: &mut [f32]) {
    grad.par_chunks_mut(CHUNK).zip(x.par_chunks(CHUNK)).for_each(|(g, x)| scale_by_derivative(x, g));
}

multiversion! {
    /// `g *= Phi(x) + x phi(x)`.
    fn scale_by_derivative(x: &[f32], g: &mut [f32]) {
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
    fn gelu_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Values out to +-9: the erf's clamp and exp's small arguments.
        let x = Var::from_tensor(&seeded_normal(0.0, 3.0, (40_000,), 41)?)?;
        let (fast, reference) = (gelu_erf(&x)?, x.gelu_erf()?);
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 42)?, &weighted_sum(&reference, 42)?, &[&x], 1e-4)
    }
}
