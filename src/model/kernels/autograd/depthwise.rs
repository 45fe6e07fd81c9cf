//! ConvNeXt's depthwise convolution (NHWC, stride 1, same size) with its
//! backward pass: the input's gradient is the same convolution of `dY`
//! with the kernel turned by 180 degrees, the weight's the correlation of
//! `dY` with the shifted inputs, channel by channel.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{column_sums, like_inputs, sum_in_order, ThreeGradients};
use crate::model::kernels::channels_last::{depthwise_convolve, depthwise_taps};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::multiversion;

/// `x` `[N, H, W, C]`, `weight` `[C, 1, K, K]`, `bias` `[C]`, zero padding
/// `pad` with `2 pad + 1 = K`; returns `[N, H, W, C]`, differentiable in all three.
pub fn depthwise_conv(x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, Depthwise { pad })
}

struct Depthwise {
    pad: usize,
}

/// Sizes of one call: images `[n, h, w, c]`, kernel `k x k`.
#[derive(Clone, Copy)]
struct Dims {
    h: usize,
    w: usize,
    c: usize,
    k: usize,
}

impl Depthwise {
    fn dims(&self, x: &Shape, weight: &Shape, bias: &Shape) -> Result<Dims> {
        let (_, h, w, c) = x.dims4()?;
        let (c_w, one, k, k2) = weight.dims4()?;
        if c_w != c || one != 1 || k != k2 || 2 * self.pad + 1 != k || bias.dims1()? != c {
            candle_core::bail!("depthwise convolution: input {x:?} does not fit weight {weight:?}, bias {bias:?} and padding {}", self.pad);
        }
        Ok(Dims { h, w, c, k })
    }
}

impl CustomOp3 for Depthwise {
    fn name(&self) -> &'static str {
        "depthwise-convolution"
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
        let d = self.dims(l1.shape(), l2.shape(), l3.shape())?;
        let taps = depthwise_taps(contiguous_f32(s2, l2)?, d.c, d.k);
        let out = depthwise_convolve(contiguous_f32(s1, l1)?, (d.h, d.w, d.c), &taps, d.k, self.pad, contiguous_f32(s3, l3)?);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, bias: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let d = self.dims(x.shape(), weight.shape(), bias.shape())?;
        let (grad_x, grad_weight, grad_bias) = with_cpu_slice(grad_out, |g| {
            let turned = with_cpu_slice(weight, |w| turned_taps(w, d))?;
            let grad_x = depthwise_convolve(g, (d.h, d.w, d.c), &turned, d.k, d.k - 1 - self.pad, &vec![0f32; d.c]);
            let grad_weight = with_cpu_slice(x, |xs| weight_gradient(xs, g, d, self.pad))?;
            Ok::<_, candle_core::Error>((grad_x, grad_weight, column_sums(g, d.c)))
        })??;
        like_inputs([(grad_x, x), (grad_weight, weight), (grad_bias, bias)])
    }
}

/// The taps of the kernel turned by 180 degrees: tap `(ky, kx)` of the
/// result is `(k-1-ky, k-1-kx)` of `weight`.
fn turned_taps(weight: &[f32], d: Dims) -> Vec<f32> {
    let taps = depthwise_taps(weight, d.c, d.k);
    let mut turned = vec![0f32; taps.len()];
    for (i, tap) in taps.chunks_exact(d.c).enumerate() {
        let j = d.k * d.k - 1 - i;
        turned[j * d.c..(j + 1) * d.c].copy_from_slice(tap);
    }
    turned
}

/// `dL/dW` `[C, 1, K, K]`: every output row's correlations, summed in
/// row order.
fn weight_gradient(xs: &[f32], g: &[f32], d: Dims, pad: usize) -> Vec<f32> {
    let (image, row) = (d.h * d.w * d.c, d.w * d.c);
    let partials: Vec<Vec<f32>> = g
        .par_chunks(row)
        .enumerate()
        .map(|(r, g_row)| {
            let mut taps = vec![0f32; d.k * d.k * d.c];
            correlate_row(&xs[r / d.h * image..][..image], g_row, d, pad, r % d.h, &mut taps);
            taps
        })
        .collect();
    let taps = sum_in_order(partials, d.k * d.k * d.c);
    let mut grad = vec![0f32; taps.len()];
    for (i, tap) in taps.chunks_exact(d.c).enumerate() {
        for (ch, v) in tap.iter().enumerate() {
            grad[ch * d.k * d.k + i] = *v;
        }
    }
    grad
}

multiversion! {
    /// Adds to `taps` (`[K][K][C]`) the products of output row `y`'s
    /// gradients `g_row` with the inputs each tap reads for them.
    fn correlate_row(xs: &[f32], g_row: &[f32], d: Dims, pad: usize, y: usize, taps: &mut [f32]) {
        let Dims { h, w, c, k } = d;
        for (x, g) in g_row.chunks_exact(c).enumerate() {
            for ky in 0..k {
                let Some(iy) = (y + ky).checked_sub(pad).filter(|&iy| iy < h) else { continue };
                for kx in 0..k {
                    let Some(ix) = (x + kx).checked_sub(pad).filter(|&ix| ix < w) else { continue };
                    let input = &xs[(iy * w + ix) * c..][..c];
                    let tap = &mut taps[(ky * k + kx) * c..][..c];
                    for ((t, v), gv) in tap.iter_mut().zip(input).zip(g) {
                        *t = v.mul_add(*gv, *t);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::gemm::Gemm;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::kernels::channels_last::depthwise_conv_nhwc_ops;
    use crate::model::weights::seeded_normal;

    #[test]
    fn depthwise_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Two images smaller than the kernel's reach in one direction, so
        // that the padding's edges are exercised on every side.
        let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (2, 9, 5, 6), 11)?)?;
        let w = Var::from_tensor(&seeded_normal(0.0, 0.3, (6, 1, 7, 7), 12)?)?;
        let b = Var::from_tensor(&seeded_normal(0.0, 1.0, 6, 13)?)?;
        let fast = depthwise_conv(&x, &w, &b, 3)?;
        let reference = depthwise_conv_nhwc_ops(&x, &w, &b, 3)?;
        // Both sum 49 products and the bias in fp32, in different orders.
        let magnitude = depthwise_conv_nhwc_ops(&x.abs()?, &w.abs()?, &b.abs()?, 3)?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff <= 2.0 * Gemm::fp32().dot_error_bound(50) * magnitude, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 14)?, &weighted_sum(&reference, 14)?, &[&x, &w, &b], 1e-4)
    }
}
