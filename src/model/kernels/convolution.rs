//! Dense 2-D convolution on NCHW maps as tiles of im2col plus one GEMM:
//! candle 0.11's CPU conv2d reaches about 20 GFLOP/s on a 3x3 convolution,
//! and the keypoint branch runs its 3x3 convolutions at full resolution.
//!
//! A tile of output rows is built as `patches` `[c_in * k * k, rows * W_out]`
//! (one shifted copy of the input per channel and kernel tap, zero padded),
//! and `out_tile [c_out, rows * W_out] = weight [c_out, c_in * k * k] . patches
//! + bias`; a tile's rows are contiguous in every output channel plane.
use candle_core::{Device, Result, Tensor};
use rayon::prelude::*;

use super::{par_init, par_zeros, use_cpu_kernels, with_cpu_slice};
use crate::gemm::sgemm;

/// Geometry of one convolution.
#[derive(Debug, Clone, Copy)]
struct Shape {
    c_in: usize,
    h: usize,
    w: usize,
    k: usize,
    stride: usize,
    padding: usize,
    h_out: usize,
    w_out: usize,
}

/// Floats of one tile's patches (4 MiB): large enough for an efficient
/// GEMM, small enough to stay in cache.
const TILE_FLOATS: usize = 1 << 20;

/// `x` `[n, c_in, h, w]`, `weight` `[c_out, c_in, k, k]`, `bias` `[c_out]`;
/// square kernel, one group, no dilation. `None` when the CPU kernel does not
/// apply (another device, or an input that needs a gradient).
pub fn conv2d_nchw(x: &Tensor, weight: &Tensor, bias: &Tensor, stride: usize, padding: usize) -> Result<Option<Tensor>> {
    let (c_out, c_in_w, k, k2) = weight.dims4()?;
    if !use_cpu_kernels(&[x, weight, bias]) || k != k2 {
        return Ok(None);
    }
    let (n, c_in, h, w) = x.dims4()?;
    if c_in != c_in_w || h + 2 * padding < k || w + 2 * padding < k {
        candle_core::bail!("conv2d: input [{n}, {c_in}, {h}, {w}] does not fit weight [{c_out}, {c_in_w}, {k}, {k}] with padding {padding}");
    }
    let s = Shape { c_in, h, w, k, stride, padding, h_out: (h + 2 * padding - k) / stride + 1, w_out: (w + 2 * padding - k) / stride + 1 };
    let out = with_cpu_slice(x, |xs| {
        with_cpu_slice(weight, |ws| with_cpu_slice(bias, |bs| convolve(xs, ws, bs, n, c_out, &s)))
    })???;
    Ok(Some(Tensor::from_vec(out, (n, c_out, s.h_out, s.w_out), &Device::Cpu)?))
}

fn convolve(x: &[f32], weight: &[f32], bias: &[f32], n: usize, c_out: usize, s: &Shape) -> Vec<f32> {
    let taps = s.c_in * s.k * s.k;
    let plane = s.h_out * s.w_out;
    if s.k == 1 && s.stride == 1 && s.padding == 0 {
        return pointwise(x, weight, bias, n, c_out, s.c_in, plane);
    }
    let rows_per_tile = (TILE_FLOATS / (taps * s.w_out).max(1)).clamp(1, s.h_out);
    let mut out = par_zeros(n * c_out * plane);
    let mut patches = vec![0f32; taps * rows_per_tile * s.w_out];
    let mut tile = vec![0f32; c_out * rows_per_tile * s.w_out];
    for (image, out) in x.chunks_exact(s.c_in * s.h * s.w).zip(out.chunks_exact_mut(c_out * plane)) {
        for y0 in (0..s.h_out).step_by(rows_per_tile) {
            let rows = rows_per_tile.min(s.h_out - y0);
            let cols = rows * s.w_out;
            im2col(image, s, y0, rows, &mut patches[..taps * cols]);
            for (c, row) in tile[..c_out * cols].chunks_exact_mut(cols).enumerate() {
                row.fill(bias[c]);
            }
            sgemm(c_out, cols, taps, weight, &patches[..taps * cols], false, &mut tile[..c_out * cols], 1.0, 1.0);
            for (c, row) in tile[..c_out * cols].chunks_exact(cols).enumerate() {
                out[c * plane + y0 * s.w_out..][..cols].copy_from_slice(row);
            }
        }
    }
    out
}

/// A 1x1 convolution: its patches are the image itself, so each image is
/// one GEMM `[c_out, c_in] . [c_in, H * W]` onto the bias, with no copy.
fn pointwise(x: &[f32], weight: &[f32], bias: &[f32], n: usize, c_out: usize, c_in: usize, plane: usize) -> Vec<f32> {
    let mut out = par_init(n * c_out * plane, plane, |i, row| row.iter_mut().for_each(|v| { v.write(bias[i % c_out]); }));
    for (image, out) in x.chunks_exact(c_in * plane).zip(out.chunks_exact_mut(c_out * plane)) {
        sgemm(c_out, plane, c_in, weight, image, false, out, 1.0, 1.0);
    }
    out
}

/// The patches of output rows `y0..y0 + rows`: row `(c, ky, kx)` holds the
/// input pixels that tap `(ky, kx)` of channel `c` reads, zero outside.
fn im2col(image: &[f32], s: &Shape, y0: usize, rows: usize, patches: &mut [f32]) {
    let cols = rows * s.w_out;
    patches.par_chunks_mut(cols).enumerate().for_each(|(tap, dst)| {
        let (c, ky, kx) = (tap / (s.k * s.k), tap / s.k % s.k, tap % s.k);
        let channel = &image[c * s.h * s.w..(c + 1) * s.h * s.w];
        for (r, dst_row) in dst.chunks_exact_mut(s.w_out).enumerate() {
            let iy = ((y0 + r) * s.stride + ky) as isize - s.padding as isize;
            if iy < 0 || iy >= s.h as isize {
                dst_row.fill(0.0);
                continue;
            }
            let src = &channel[iy as usize * s.w..(iy as usize + 1) * s.w];
            for (ox, d) in dst_row.iter_mut().enumerate() {
                let ix = (ox * s.stride + kx) as isize - s.padding as isize;
                *d = if ix < 0 || ix >= s.w as isize { 0.0 } else { src[ix as usize] };
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_candles_conv2d() -> Result<()> {
        let dev = Device::Cpu;
        // (c_in, c_out, h, w, k, stride, padding): the keypoint branch's 3x3,
        // ResNet's 7x7 stride-2 stem, a 1x1 and a strided 1x1, odd sizes.
        for (c_in, c_out, h, w, k, stride, padding) in [(3, 8, 17, 23, 3, 1, 1), (7, 5, 9, 11, 1, 1, 0), (8, 16, 9, 12, 3, 1, 1), (3, 5, 21, 18, 7, 2, 3), (6, 4, 11, 13, 1, 2, 0), (4, 3, 5, 6, 3, 2, 1)] {
            let x = Tensor::randn(0f32, 1.0, (2, c_in, h, w), &dev)?;
            let weight = Tensor::randn(0f32, 1.0, (c_out, c_in, k, k), &dev)?;
            let bias = Tensor::randn(0f32, 1.0, c_out, &dev)?;
            let ours = conv2d_nchw(&x, &weight, &bias, stride, padding)?.expect("the CPU kernel applies");
            let candle = x.conv2d(&weight, padding, stride, 1, 1)?.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?;
            assert_eq!(ours.dims(), candle.dims());
            let diff = (ours - candle)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff < 1e-4, "k {k} stride {stride}: max difference {diff}");
        }
        Ok(())
    }
}
