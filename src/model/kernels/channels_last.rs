//! Channels-last (NHWC) convolutions for ConvNeXt, whose blocks are
//! per-pixel linear layers: keeping `[1, H, W, C]` end to end avoids a
//! transpose around every block. A `k x k` stride-`k` convolution (stem,
//! downsampling) is a patch gather plus one GEMM; the depthwise 7x7 runs
//! over contiguous channel vectors.
use candle_core::{Result, Tensor};

use super::{autograd, with_cpu_slice};
use crate::buffers::par_overwrite;
use crate::gemm::{Gemm, LinearWeights};
use crate::model::Compute;
use crate::simd::multiversion;

/// `x`: `[1, H, W, C]`; `weight`: `[O, C, k, k]`, `bias`: `[O]`; stride `k`,
/// no padding. Returns `[1, H/k, W/k, O]`.
pub fn patch_conv_nhwc(compute: Compute, x: &Tensor, weight: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    if compute.forward_kernels(&[x, weight, bias]) {
        patch_conv_nhwc_cpu(compute.gemm, x, weight, bias, k)
    } else if compute.kernels_on(x.device()) {
        patch_conv_nhwc_trainable(compute.gemm, x, weight, bias, k)
    } else {
        patch_conv_nhwc_ops(x, weight, bias, k)
    }
}

/// The same as a patch gather (candle's copy, whose backward is the
/// scatter) and the differentiable [`linear`](autograd::linear::linear).
fn patch_conv_nhwc_trainable(gemm: Gemm, x: &Tensor, weight: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    let (n, h, w, c) = x.dims4()?;
    let (o, (oh, ow)) = (weight.dim(0)?, (h / k, w / k));
    // Patch order (c, ky, kx), as the weight's [O, C, k, k] layout.
    let patches = x
        .narrow(1, 0, oh * k)?
        .narrow(2, 0, ow * k)?
        .reshape((n * oh, k, ow, k, c))?
        .permute((0, 2, 4, 1, 3))?
        .reshape((n * oh * ow, c * k * k))?;
    autograd::linear::linear(gemm, &patches, &weight.reshape((o, c * k * k))?, bias)?.reshape((n, oh, ow, o))
}

/// The same from candle ops (any device, differentiable).
pub fn patch_conv_nhwc_ops(x: &Tensor, weight: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    let y = x.permute((0, 3, 1, 2))?.conv2d(weight, 0, k, 1, 1)?;
    y.broadcast_add(&bias.reshape((1, (), 1, 1))?)?.permute((0, 2, 3, 1))?.contiguous()
}

fn patch_conv_nhwc_cpu(gemm: Gemm, x: &Tensor, weight: &Tensor, bias: &Tensor, k: usize) -> Result<Tensor> {
    let (_, h, w, c) = x.dims4()?;
    let o = weight.dim(0)?;
    let (oh, ow) = (h / k, w / k);
    let patches = with_cpu_slice(x, |xs| gather_patches(xs, (h, w, c), k))?;
    // Patch order (c, ky, kx) matches the weight's [O, C, k, k] layout.
    let out =
        with_cpu_slice(weight, |weight| with_cpu_slice(bias, |bias| gemm.linear(&patches, LinearWeights { weight, bias }, &|_| {})))??;
    Tensor::from_vec(out, (1, oh, ow, o), x.device())
}

/// Rows of `(c, ky, kx)` values, one per output pixel.
fn gather_patches(xs: &[f32], (h, w, c): (usize, usize, usize), k: usize) -> Vec<f32> {
    let (oh, ow) = (h / k, w / k);
    let len = c * k * k;
    par_overwrite(oh * ow * len, ow * len, |oy, row| {
        for ox in 0..ow {
            let patch = &mut row[ox * len..(ox + 1) * len];
            for ky in 0..k {
                for kx in 0..k {
                    let px = &xs[((oy * k + ky) * w + ox * k + kx) * c..][..c];
                    for (ch, v) in px.iter().enumerate() {
                        patch[ch * k * k + ky * k + kx] = *v;
                    }
                }
            }
        }
    })
}

/// Depthwise `K x K` convolution, stride 1, zero padding `pad`, on `[1, H,
/// W, C]`; `weight` `[C, 1, K, K]`, `bias` `[C]`.
///
/// Candle lowers a grouped convolution to one small GEMM per group, which
/// leaves the vector units idle; on CPU each output pixel sums 49 scaled
/// channel vectors instead, in one op that training differentiates too.
pub fn depthwise_conv_nhwc(compute: Compute, x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    if compute.kernels_on(x.device()) {
        autograd::depthwise::depthwise_conv(x, weight, bias, pad)
    } else {
        depthwise_conv_nhwc_ops(x, weight, bias, pad)
    }
}

/// The same from candle ops (a grouped convolution; any device, differentiable).
pub fn depthwise_conv_nhwc_ops(x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    let c = x.dim(3)?;
    let y = x.permute((0, 3, 1, 2))?.conv2d(weight, pad, 1, 1, c)?;
    y.broadcast_add(&bias.reshape((1, c, 1, 1))?)?.permute((0, 2, 3, 1))?.contiguous()
}

/// A depthwise weight `[C, 1, K, K]` as taps `[K][K][C]`, so that each tap
/// is a contiguous channel vector.
pub(crate) fn depthwise_taps(weight: &[f32], c: usize, k: usize) -> Vec<f32> {
    let mut taps = vec![0f32; k * k * c];
    for ch in 0..c {
        for i in 0..k * k {
            taps[i * c + ch] = weight[ch * k * k + i];
        }
    }
    taps
}

/// The depthwise convolution (stride 1, zero padding `pad`, output the
/// input's size) of the images `xs` (`[N, H, W, C]`) with `taps`
/// ([`depthwise_taps`]) plus `biases`.
pub(crate) fn depthwise_convolve(
    xs: &[f32],
    (h, w, c): (usize, usize, usize),
    taps: &[f32],
    k: usize,
    pad: usize,
    biases: &[f32],
) -> Vec<f32> {
    let image = h * w * c;
    par_overwrite(xs.len(), w * c, |r, row| depthwise_row(&xs[r / h * image..][..image], (h, w, c), taps, k, pad, biases, r % h, row))
}

multiversion! {
    /// One output row of the depthwise convolution.
    #[allow(clippy::too_many_arguments)]
    fn depthwise_row(xs: &[f32], dims: (usize, usize, usize), taps: &[f32], k: usize, pad: usize, biases: &[f32], y: usize, row: &mut [f32]) {
        let (h, w, c) = dims;
        for (x, px) in row.chunks_exact_mut(c).enumerate() {
            px.copy_from_slice(biases);
            for ky in 0..k {
                let Some(iy) = (y + ky).checked_sub(pad).filter(|&iy| iy < h) else { continue };
                for kx in 0..k {
                    let Some(ix) = (x + kx).checked_sub(pad).filter(|&ix| ix < w) else { continue };
                    let input = &xs[(iy * w + ix) * c..][..c];
                    let tap = &taps[(ky * k + kx) * c..][..c];
                    for ((o, v), t) in px.iter_mut().zip(input).zip(tap) {
                        *o = t.mul_add(*v, *o);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {

    use super::*;
    use crate::model::weights::seeded_normal;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
    }

    #[test]
    fn kernels_match_candle_convolutions() -> Result<()> {
        let x = seeded_normal(0.0, 1.0, (1, 12, 8, 5), 101)?;
        let w = seeded_normal(0.0, 1.0, (7, 5, 2, 2), 102)?;
        let b = seeded_normal(0.0, 1.0, 7, 103)?;
        let dw = seeded_normal(0.0, 1.0, (5, 1, 7, 7), 104)?;
        let db = seeded_normal(0.0, 1.0, 5, 105)?;
        // 20 products into 7 outputs: the patch convolution is one linear
        // layer, whose products may run on AMX (n = 7 keeps it fp32 here).
        let fast = (patch_conv_nhwc_cpu(Gemm::default(), &x, &w, &b, 2)?, autograd::depthwise::depthwise_conv(&x, &dw, &db, 3)?);
        let slow = (patch_conv_nhwc_ops(&x, &w, &b, 2)?, depthwise_conv_nhwc_ops(&x, &dw, &db, 3)?);
        assert!(max_diff(&fast.0, &slow.0) < 1e-4);
        assert!(max_diff(&fast.1, &slow.1) < 1e-4);
        Ok(())
    }
}
