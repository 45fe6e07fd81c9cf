//! Stage 1's descriptor loss on the CPU kernels: the dual-softmax focal
//! loss of [`super::losses::dual_softmax_focal_loss_ops`] as one op. Its
//! forward pass makes the `N x N` cosines with one product and their row
//! and column sums with one pass ([`DualSoftmax`]); its backward pass is
//! one pass over the cosines for their gradient and two products, where
//! candle's graph made, kept and read back a dozen `N x N` matrices.
//!
//! With `S = t C` (`C` the cosines of the unit rows, `t` the inverse
//! temperature) and `log P_ii = 2 S_ii - lse_row_i(S) - lse_col_i(S)`, the
//! loss's gradient `g_i` with respect to each `log P_ii` gives
//! `dL/dC_kl = t (2 g_k [k = l] - E_kl (g_k / row_k + g_l / col_l))`,
//! where `E_kl = exp(t (C_kl - 1))` and `row`, `col` are its sums.
use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::dual_softmax::DualSoftmax;
use super::losses::{FOCAL_ALPHA, FOCAL_GAMMA};
use crate::buffers::par_zeros;
use crate::gemm::{sgemm_a_transposed, sgemm_fp32};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{self, multiversion};

/// The mean focal loss of the dual-softmax's diagonal: row `i` of `desc_a`
/// (`[N, D]`, not normalised) corresponds to row `i` of `desc_b`; a
/// scalar, differentiable in both.
pub fn dual_softmax_focal_loss_cpu(desc_a: &Tensor, desc_b: &Tensor, inverse_temperature: f64) -> Result<Tensor> {
    let op = DualSoftmaxFocal { inverse_temperature: inverse_temperature as f32, saved: Mutex::new(None) };
    desc_a.contiguous()?.apply_op2(&desc_b.contiguous()?, op)
}

struct DualSoftmaxFocal {
    inverse_temperature: f32,
    /// What the backward pass reads, kept by the forward pass.
    saved: Mutex<Option<Saved>>,
}

/// The forward pass's intermediates.
struct Saved {
    unit_a: UnitRows,
    unit_b: UnitRows,
    cosines: Vec<f32>,
    row_sums: Vec<f32>,
    col_sums: Vec<f32>,
    /// `log P_ii`.
    log_p: Vec<f32>,
}

/// Rows divided by their norms `sqrt(|x|^2 + 1e-12)`, as `l2_normalize_rows`.
struct UnitRows {
    rows: Vec<f32>,
    norms: Vec<f32>,
    width: usize,
}

impl UnitRows {
    fn of(x: &[f32], width: usize) -> Self {
        let norms: Vec<f32> = x.chunks_exact(width).map(|r| (simd::dot(r, r) + 1e-12).sqrt()).collect();
        let rows = x.chunks_exact(width).zip(&norms).flat_map(|(r, n)| r.iter().map(move |v| v / n)).collect();
        Self { rows, norms, width }
    }

    /// The gradient of the unnormalised rows from `grad` of the unit ones:
    /// `(grad - u (u . grad)) / norm` a row.
    fn backward(&self, grad: &[f32]) -> Vec<f32> {
        let w = self.width;
        let mut out = vec![0f32; grad.len()];
        for (((out, g), u), n) in out.chunks_exact_mut(w).zip(grad.chunks_exact(w)).zip(self.rows.chunks_exact(w)).zip(&self.norms) {
            let along = simd::dot(u, g);
            out.iter_mut().zip(g).zip(u).for_each(|((o, g), u)| *o = (g - u * along) / n);
        }
        out
    }
}

/// `alpha (1 - p)^gamma (-log p)` of `log p`.
fn focal(log_p: f32) -> f32 {
    let p = log_p.exp();
    FOCAL_ALPHA as f32 * (1.0 - p).powi(FOCAL_GAMMA) * -log_p
}

/// The derivative of [`focal`] with respect to `log p`:
/// `alpha (gamma p log p (1 - p)^(gamma - 1) - (1 - p)^gamma)`.
fn focal_derivative(log_p: f32) -> f32 {
    let p = log_p.exp();
    let gamma = FOCAL_GAMMA as f32;
    FOCAL_ALPHA as f32 * (gamma * p * log_p * (1.0 - p).powi(FOCAL_GAMMA - 1) - (1.0 - p).powi(FOCAL_GAMMA))
}

impl CustomOp2 for DualSoftmaxFocal {
    fn name(&self) -> &'static str {
        "dual-softmax focal loss"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, d) = l1.shape().dims2()?;
        if l2.shape().dims2()? != (n, d) || n == 0 {
            candle_core::bail!(
                "dual-softmax focal loss: descriptors {:?} and {:?} are not the same non-empty shape",
                l1.shape(),
                l2.shape()
            );
        }
        let (unit_a, unit_b) = (UnitRows::of(contiguous_f32(s1, l1)?, d), UnitRows::of(contiguous_f32(s2, l2)?, d));
        let mut cosines = par_zeros(n * n);
        sgemm_fp32(n, n, d, &unit_a.rows, &unit_b.rows, true, &mut cosines, 1.0, 0.0);
        let sums = DualSoftmax::of_cosines(&cosines, n, self.inverse_temperature);
        let log_p: Vec<f32> = (0..n).map(|i| sums.log_at(i, i)).collect();
        let loss = log_p.iter().map(|&l| focal(l)).sum::<f32>() / n as f32;
        let (row_sums, col_sums) = (sums.row_sums, sums.col_sums);
        *self.saved.lock().expect("dual-softmax loss's saved values") = Some(Saved { unit_a, unit_b, cosines, row_sums, col_sums, log_p });
        Ok((CpuStorage::F32(vec![loss]), Shape::from(())))
    }

    fn bwd(&self, a: &Tensor, b: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let saved = self.saved.lock().expect("dual-softmax loss's saved values");
        let Some(saved) = saved.as_ref() else { candle_core::bail!("dual-softmax focal loss: backward pass without a forward pass") };
        let scale = with_cpu_slice(grad_out, |g| g[0])? / saved.log_p.len() as f32;
        let (grad_a, grad_b) = self.backward(saved, scale);
        let like = |data: Vec<f32>, input: &Tensor| Tensor::from_vec(data, input.shape(), input.device()).map(Some);
        Ok((like(grad_a, a)?, like(grad_b, b)?))
    }
}

impl DualSoftmaxFocal {
    /// The gradients of both descriptor sets for `scale` times the sum of
    /// the focal terms.
    fn backward(&self, saved: &Saved, scale: f32) -> (Vec<f32>, Vec<f32>) {
        let (n, d, t) = (saved.log_p.len(), saved.unit_a.width, self.inverse_temperature);
        let g: Vec<f32> = saved.log_p.iter().map(|&l| scale * focal_derivative(l)).collect();
        let per_row: Vec<f32> = g.iter().zip(&saved.row_sums).map(|(g, s)| g / s).collect();
        let per_col: Vec<f32> = g.iter().zip(&saved.col_sums).map(|(g, s)| g / s).collect();
        let mut grad_cosines = par_zeros(n * n);
        grad_cosines.par_chunks_mut(n).zip(saved.cosines.par_chunks(n)).enumerate().for_each(|(k, (out, cosines))| {
            cosine_gradient_row(cosines, out, per_row[k], &per_col, t);
            out[k] += 2.0 * t * g[k];
        });
        let mut grad_unit_a = vec![0f32; n * d];
        sgemm_fp32(n, d, n, &grad_cosines, &saved.unit_b.rows, false, &mut grad_unit_a, 1.0, 0.0);
        let mut grad_unit_b = vec![0f32; n * d];
        sgemm_a_transposed(n, d, n, &grad_cosines, &saved.unit_a.rows, &mut grad_unit_b, 0.0);
        (saved.unit_a.backward(&grad_unit_a), saved.unit_b.backward(&grad_unit_b))
    }
}

multiversion! {
    /// One row `k` of `dL/dC` off the diagonal: `-t E_kl (per_row_k + per_col_l)`.
    fn cosine_gradient_row(cosines: &[f32], out: &mut [f32], per_row: f32, per_col: &[f32], t: f32) {
        for ((o, &c), &v) in out.iter_mut().zip(cosines).zip(per_col) {
            *o = -t * simd::exp(t * (c - 1.0)) * (per_row + v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::kernels::autograd::gradient_check::assert_same_gradients;
    use crate::model::weights::seeded_normal;
    use crate::train::losses::dual_softmax_focal_loss_ops;
    use candle_core::Var;

    /// 300 pairs of 64-d descriptors (no size a multiple of a block),
    /// each `b` row its `a` row plus twice its size of noise (cosines
    /// about 0.45), so that at the training temperature the diagonal's `P`
    /// spreads over (0, 1) rather than sitting at 1, where the loss is the
    /// rounding of `1 - P`; and at a softer temperature.
    #[test]
    fn the_op_matches_autograd_of_the_tensor_ops() {
        let (n, d) = (300, 64);
        let a = Var::from_tensor(&seeded_normal(0.0, 1.0, (n, d), 11).unwrap()).unwrap();
        let noise = seeded_normal(0.0, 2.0, (n, d), 12).unwrap();
        let b = Var::from_tensor(&(a.as_tensor() + noise).unwrap()).unwrap();
        for t in [20.0, 5.0] {
            let fast = dual_softmax_focal_loss_cpu(&a, &b, t).unwrap();
            let reference = dual_softmax_focal_loss_ops(&a, &b, t).unwrap();
            let (f, r) = (fast.to_scalar::<f32>().unwrap(), reference.to_scalar::<f32>().unwrap());
            // log P of logits of up to t in f32 (an ulp of 20 is 2e-6) and
            // logarithms of sums of 300 terms: within 1e-5 of a loss near 1.
            assert!((f - r).abs() <= 1e-5 * r.abs(), "t = {t}: loss {f} against {r}");
            assert_same_gradients(&fast, &reference, &[&a, &b], 1e-4).unwrap();
        }
    }
}
