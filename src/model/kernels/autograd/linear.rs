//! A linear layer, `y = x . W^T + b` over rows, with its backward pass as
//! three products of the inference GEMM: `dX = dY . W`, `dW = dY^T . X`,
//! `db` the column sums of `dY`.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::{column_sums, like_inputs, ThreeGradients};
use crate::buffers::par_zeros;
use crate::gemm::{sgemm_a_transposed, Gemm, LinearWeights};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};

/// `x` `[rows, c_in]`, `weight` `[c_out, c_in]`, `bias` `[c_out]`; returns
/// `[rows, c_out]`, differentiable in all three; the products run on `gemm`.
pub fn linear(gemm: Gemm, x: &Tensor, weight: &Tensor, bias: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, Linear { gemm })
}

struct Linear {
    gemm: Gemm,
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "linear"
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
        let (rows, c_in) = l1.shape().dims2()?;
        let (c_out, c_in_w) = l2.shape().dims2()?;
        if c_in != c_in_w || l3.shape().dims1()? != c_out {
            candle_core::bail!("linear: input {:?} does not fit weight {:?} and bias {:?}", l1.shape(), l2.shape(), l3.shape());
        }
        let layer = LinearWeights { weight: contiguous_f32(s2, l2)?, bias: contiguous_f32(s3, l3)? };
        let out = self.gemm.linear(contiguous_f32(s1, l1)?, layer, &|_| {});
        Ok((CpuStorage::F32(out), Shape::from((rows, c_out))))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, bias: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let c_out = weight.dim(0)?;
        let mut grad_x = par_zeros(x.elem_count());
        let (grad_weight, grad_bias) = with_cpu_slice(grad_out, |g| {
            with_cpu_slice(weight, |w| with_cpu_slice(x, |xs| backward_into(self.gemm, xs, (w, c_out), g, &mut grad_x, false)))
        })????;
        like_inputs([(grad_x, x), (grad_weight, weight), (grad_bias, bias)])
    }
}

/// The backward pass of a linear layer on the rows of `x` (`weight`
/// `[c_out, c_in]`, `grad_out` `[rows, c_out]`): `dY . W` added into
/// `grad_x` with `accumulate`, written over it without; returns the
/// weight's and the bias's gradients.
pub(crate) fn backward_into(
    gemm: Gemm,
    x: &[f32],
    (weight, c_out): (&[f32], usize),
    grad_out: &[f32],
    grad_x: &mut [f32],
    accumulate: bool,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let c_in = weight.len() / c_out.max(1);
    let rows = x.len() / c_in.max(1);
    if c_out * c_in != weight.len() || rows * c_in != x.len() || rows * c_out != grad_out.len() || grad_x.len() != x.len() {
        candle_core::bail!("linear backward: input of {} values, weight of {}, gradient of {}", x.len(), weight.len(), grad_out.len());
    }
    gemm.sgemm(rows, c_in, c_out, grad_out, weight, false, grad_x, 1.0, if accumulate { 1.0 } else { 0.0 });
    let mut grad_weight = vec![0f32; c_out * c_in];
    sgemm_a_transposed(c_out, c_in, rows, grad_out, x, &mut grad_weight, 0.0);
    Ok((grad_weight, column_sums(grad_out, c_out)))
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn linear_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // 700 rows: several reduction chunks and a partial one.
        let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (700, 24), 1)?)?;
        let w = Var::from_tensor(&seeded_normal(0.0, 0.2, (40, 24), 2)?)?;
        let b = Var::from_tensor(&seeded_normal(0.0, 1.0, 40, 3)?)?;
        let gemm = Gemm::default();
        let fast = linear(gemm, &x, &w, &b)?;
        let reference = x.matmul(&w.t()?)?.broadcast_add(&b)?;
        // The forward product may run on AMX (bf16x3): its error bound.
        let magnitude = x.abs()?.matmul(&w.abs()?.t()?)?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff <= 2.0 * gemm.dot_error_bound(24) * magnitude, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 4)?, &weighted_sum(&reference, 4)?, &[&x, &w, &b], 1e-4)
    }
}
