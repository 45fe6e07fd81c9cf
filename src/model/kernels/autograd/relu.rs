//! ReLU with its backward pass in one pass over the output: candle
//! differentiates its `relu` through a zeroed tensor, a comparison, a
//! conversion and a product over the whole map.
use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use crate::model::kernels::activation::relu_serial;
use crate::model::kernels::{contiguous_f32, with_cpu_slice};

/// Values a parallel task of the element-wise passes covers.
const CHUNK: usize = 1 << 14;

/// `max(x, 0)` element-wise, differentiable; the gradient at 0 is 0, as PyTorch's.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(Relu)
}

struct Relu;

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut out = contiguous_f32(storage, layout)?.to_vec();
        out.par_chunks_mut(CHUNK).for_each(relu_serial);
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, out: &Tensor, grad_out: &Tensor) -> Result<Option<Tensor>> {
        let grad = with_cpu_slice(out, |ys| {
            with_cpu_slice(grad_out, |g| {
                let mut grad = g.to_vec();
                backward_in_place(ys, &mut grad);
                grad
            })
        })??;
        Ok(Some(Tensor::from_vec(grad, out.shape(), out.device())?))
    }
}

/// Turns `grad`, the gradient of the ReLU's output `out`, into that of its input.
pub(crate) fn backward_in_place(out: &[f32], grad: &mut [f32]) {
    grad.par_chunks_mut(CHUNK).zip(out.par_chunks(CHUNK)).for_each(|(g, y)| {
        g.iter_mut().zip(y).for_each(|(g, &y)| *g = if y > 0.0 { *g } else { 0.0 });
    });
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn relu_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Normal values: none is exactly 0, where candle's gradient (1) and PyTorch's (0) differ.
        let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (40_000,), 51)?)?;
        let (fast, reference) = (relu(&x)?, x.relu()?);
        assert_eq!((&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?, 0.0);
        assert_same_gradients(&weighted_sum(&fast, 52)?, &weighted_sum(&reference, 52)?, &[&x], 0.0)
    }
}
