//! Depthwise 2-D convolution (ConvNeXt's 7x7, `groups = channels`).
//!
//! candle lowers a grouped convolution to one small GEMM per group, which
//! runs at well under 1 GFLOP/s; here every plane is a sum of shifted,
//! scaled input rows (a vectorisable axpy), one plane per rayon task.
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::{cpu_f32, use_cpu_kernels};

/// `x`: `[N, C, H, W]`, `weight`: `[C, 1, K, K]`, `bias`: `[C]`, stride 1,
/// zero padding `pad`. Output `[N, C, H + 2 pad - K + 1, ...]`.
pub fn depthwise_conv2d(x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    if use_cpu_kernels(x.device()) {
        depthwise_conv2d_cpu(x, weight, bias, pad)
    } else {
        depthwise_conv2d_ops(x, weight, bias, pad)
    }
}

/// The same function from candle ops (any device, differentiable).
pub fn depthwise_conv2d_ops(x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    let c = x.dim(1)?;
    x.conv2d(weight, pad, 1, 1, c)?.broadcast_add(&bias.reshape((1, c, 1, 1))?)
}

fn depthwise_conv2d_cpu(x: &Tensor, weight: &Tensor, bias: &Tensor, pad: usize) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4()?;
    let k = weight.dim(3)?;
    let (oh, ow) = (h + 2 * pad + 1 - k, w + 2 * pad + 1 - k);
    let input = cpu_f32(x)?;
    let weights = cpu_f32(weight)?;
    let biases = cpu_f32(bias)?;
    let mut out = vec![0f32; n * c * oh * ow];
    out.par_chunks_mut(oh * ow).enumerate().for_each(|(plane, dst)| {
        let ch = plane % c;
        let src = &input[plane * h * w..(plane + 1) * h * w];
        let taps = &weights[ch * k * k..(ch + 1) * k * k];
        dst.fill(biases[ch]);
        convolve_plane(src, (h, w), taps, k, pad, dst, (oh, ow));
    });
    Tensor::from_vec(out, (n, c, oh, ow), x.device())
}

/// Accumulate one plane: for each tap, add the shifted input rows, scaled.
fn convolve_plane(src: &[f32], (h, w): (usize, usize), taps: &[f32], k: usize, pad: usize, dst: &mut [f32], (oh, ow): (usize, usize)) {
    for oy in 0..oh {
        let row = &mut dst[oy * ow..(oy + 1) * ow];
        for ky in 0..k {
            let iy = oy + ky;
            if iy < pad || iy - pad >= h {
                continue;
            }
            let src_row = &src[(iy - pad) * w..(iy - pad + 1) * w];
            for kx in 0..k {
                let tap = taps[ky * k + kx];
                // Output column ox reads input column ox + kx - pad.
                let ox_start = pad.saturating_sub(kx);
                let ox_end = (w + pad).saturating_sub(kx).min(ow);
                if ox_start >= ox_end {
                    continue;
                }
                let ix_start = ox_start + kx - pad;
                let s = &src_row[ix_start..ix_start + (ox_end - ox_start)];
                for (d, v) in row[ox_start..ox_end].iter_mut().zip(s) {
                    *d += tap * v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;

    #[test]
    fn kernel_matches_candle_grouped_conv() -> Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 5, 13, 9), &dev)?;
        let w = Tensor::randn(0f32, 1.0, (5, 1, 7, 7), &dev)?;
        let b = Tensor::randn(0f32, 1.0, 5, &dev)?;
        let fast = depthwise_conv2d_cpu(&x, &w, &b, 3)?;
        let slow = depthwise_conv2d_ops(&x, &w, &b, 3)?;
        let diff = (fast - slow)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-4, "max difference {diff}");
        Ok(())
    }
}
