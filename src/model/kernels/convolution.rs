//! Dense 2-D convolution on NCHW maps as tiles of im2col plus one GEMM:
//! candle 0.11's CPU conv2d runs far below the GEMM's rate, and the keypoint
//! branch runs its 3x3 convolutions at full resolution.
//!
//! A tile of output rows is built as `patches` `[c_in * k * k, rows * W_out]`
//! (one shifted copy of the input per channel and kernel tap, zero padded),
//! and `out_tile [c_out, rows * W_out] = weight [c_out, c_in * k * k] . patches
//! + bias`; a tile's rows are contiguous in every output channel plane.
use candle_core::{Device, Result, Tensor};
use rayon::prelude::*;

use super::activation::relu_serial;
use super::with_cpu_slice;
use crate::buffers::{par_init, par_overwrite, par_zeros};
use crate::gemm::Gemm;
use crate::model::Compute;
use crate::simd::multiversion;

/// Geometry of one convolution.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Geometry {
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub stride: usize,
    pub padding: usize,
    pub h_out: usize,
    pub w_out: usize,
}

impl Geometry {
    /// The geometry of `x` `[n, c_in, h, w]` under `weight` `[c_out, c_in,
    /// k, k]` (square, one group) with `stride` and zero `padding`.
    pub(crate) fn of(x: &candle_core::Shape, weight: &candle_core::Shape, stride: usize, padding: usize) -> Result<Self> {
        let (n, c_in, h, w) = x.dims4()?;
        let (c_out, c_in_w, k, k2) = weight.dims4()?;
        if c_in != c_in_w || k != k2 || stride == 0 || h + 2 * padding < k || w + 2 * padding < k {
            candle_core::bail!(
                "conv2d: input [{n}, {c_in}, {h}, {w}] does not fit weight [{c_out}, {c_in_w}, {k}, {k2}] with stride {stride}, padding {padding}"
            );
        }
        let (h_out, w_out) = ((h + 2 * padding - k) / stride + 1, (w + 2 * padding - k) / stride + 1);
        Ok(Self { c_in, h, w, k, stride, padding, h_out, w_out })
    }

    /// Values of a patch: one per input channel and tap.
    pub(crate) fn taps(&self) -> usize {
        self.c_in * self.k * self.k
    }

    /// Output rows of a tile whose patches fill about [`TILE_FLOATS`].
    pub(crate) fn rows_per_tile(&self) -> usize {
        (TILE_FLOATS / (self.taps() * self.w_out).max(1)).clamp(1, self.h_out)
    }
}

/// Floats of one tile's patches (4 MiB): large enough for an efficient
/// GEMM, small enough to stay in cache.
const TILE_FLOATS: usize = 1 << 20;

/// `x` `[n, c_in, h, w]`, `weight` `[c_out, c_in, k, k]`, `bias` `[c_out]`;
/// square kernel, one group, no dilation; with `relu`, the ReLU applied to
/// each row of the output while it is in cache (a pass of its own over the
/// map, on one thread, in candle). `None` when the CPU kernel does not
/// apply (another device or kernel path, or an input that needs a gradient).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_nchw(
    compute: Compute,
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
    relu: bool,
) -> Result<Option<Tensor>> {
    if !compute.forward_kernels(&[x, weight, bias]) || weight.dim(2)? != weight.dim(3)? {
        return Ok(None);
    }
    let s = Geometry::of(x.shape(), weight.shape(), stride, padding)?;
    let (n, c_out) = (x.dim(0)?, weight.dim(0)?);
    let out = with_cpu_slice(x, |xs| {
        with_cpu_slice(weight, |ws| with_cpu_slice(bias, |bs| convolve(compute.gemm, xs, ws, bs, n, c_out, &s, relu)))
    })???;
    Ok(Some(Tensor::from_vec(out, (n, c_out, s.h_out, s.w_out), &Device::Cpu)?))
}

/// The convolution of the `n` images `x` onto `bias`, through a ReLU with `relu`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn convolve(gemm: Gemm, x: &[f32], weight: &[f32], bias: &[f32], n: usize, c_out: usize, s: &Geometry, relu: bool) -> Vec<f32> {
    let taps = s.taps();
    let plane = s.h_out * s.w_out;
    if s.k == 1 && s.stride == 1 && s.padding == 0 {
        return pointwise(gemm, x, weight, bias, n, c_out, s.c_in, plane, relu);
    }
    if s.stride == 1 && c_out <= DIRECT_MAX_OUTPUTS {
        return direct(x, weight, bias, n, c_out, s, relu);
    }
    let rows_per_tile = s.rows_per_tile();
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
            gemm.sgemm(c_out, cols, taps, weight, &patches[..taps * cols], false, &mut tile[..c_out * cols], 1.0, 1.0);
            for (c, row) in tile[..c_out * cols].chunks_exact(cols).enumerate() {
                let out = &mut out[c * plane + y0 * s.w_out..][..cols];
                out.copy_from_slice(row);
                if relu {
                    relu_serial(out);
                }
            }
        }
    }
    out
}

/// A 1x1 convolution: its patches are the image itself, so each image is
/// one GEMM `[c_out, c_in] . [c_in, H * W]` onto the bias, with no copy.
#[allow(clippy::too_many_arguments)]
fn pointwise(
    gemm: Gemm,
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    n: usize,
    c_out: usize,
    c_in: usize,
    plane: usize,
    relu: bool,
) -> Vec<f32> {
    let mut out = par_init(n * c_out * plane, plane, |i, row| {
        row.iter_mut().for_each(|v| {
            v.write(bias[i % c_out]);
        })
    });
    for (image, out) in x.chunks_exact(c_in * plane).zip(out.chunks_exact_mut(c_out * plane)) {
        gemm.sgemm(c_out, plane, c_in, weight, image, false, out, 1.0, 1.0);
    }
    if relu {
        out.par_chunks_mut(plane).for_each(relu_serial);
    }
    out
}

/// Output channels up to which a stride-1 convolution runs [`direct`]ly.
pub(crate) const DIRECT_MAX_OUTPUTS: usize = 32;

/// A stride-1 convolution with few output channels (the keypoint branch's
/// 3x3 blocks at full and half resolution: 3-16 channels in, 8-16 out),
/// computed as shifted row updates. im2col would copy every input pixel
/// `k * k` times for a product of only 8-16 rows, and took 0.2 s there.
pub(crate) fn direct(x: &[f32], weight: &[f32], bias: &[f32], n: usize, c_out: usize, s: &Geometry, relu: bool) -> Vec<f32> {
    let plane = s.h_out * s.w_out;
    let image_len = s.c_in * s.h * s.w;
    let taps = s.c_in * s.k * s.k;
    par_overwrite(n * c_out * plane, s.w_out, |row, out| {
        let (image, c, y) = (row / (c_out * s.h_out), row / s.h_out % c_out, row % s.h_out);
        out.fill(bias[c]);
        direct_row(&x[image * image_len..][..image_len], &weight[c * taps..][..taps], s, y, out);
        if relu {
            relu_serial(out);
        }
    })
}

multiversion! {
    /// Output row `y` of one output channel: for every input channel and
    /// tap, the input row shifted by the tap, times its weight, added to
    /// `out` (which holds the bias); columns off the input read zero.
    fn direct_row(image: &[f32], weight: &[f32], s: &Geometry, y: usize, out: &mut [f32]) {
        row_taps(image, s, y, |tap, columns, src| {
            let tap = weight[tap];
            for (o, &v) in out[columns].iter_mut().zip(src) {
                *o = tap.mul_add(v, *o);
            }
        });
    }
}

/// The taps that output row `y` of a stride-1 convolution reads: for every
/// input channel and tap on an input row, `f(tap, columns, src)` with the
/// tap's index `(c * k + ky) * k + kx`, the output columns it reaches and
/// the input values they read (output column `x` reads input column
/// `x + kx - padding`); columns off the input read zero, so they are left out.
#[inline(always)]
pub(crate) fn row_taps(image: &[f32], s: &Geometry, y: usize, mut f: impl FnMut(usize, std::ops::Range<usize>, &[f32])) {
    let (k, pad) = (s.k, s.padding);
    for ci in 0..s.c_in {
        for ky in 0..k {
            let Some(iy) = (y + ky).checked_sub(pad).filter(|&iy| iy < s.h) else { continue };
            let src = &image[(ci * s.h + iy) * s.w..][..s.w];
            for kx in 0..k {
                let first = pad.saturating_sub(kx);
                let end = (s.w + pad).saturating_sub(kx).min(s.w_out);
                if first < end {
                    f((ci * k + ky) * k + kx, first..end, &src[first + kx - pad..end + kx - pad]);
                }
            }
        }
    }
}

/// Pixels a task of [`reduce_relu_score`] computes.
pub(crate) const SCORE_CHUNK: usize = 1024;

/// `head . relu(reducer . x)` at every pixel: a 1x1 convolution,
/// ReLU, and a 1x1 convolution to one channel, both without bias (the
/// keypoint head's share of one reduced map). `x` `[n, c_in, h, w]`,
/// `reducer` `[c_mid, c_in, 1, 1]`, `head` `[1, c_mid, 1, 1]`; returns
/// `[n, 1, h, w]`, or `None` where the CPU kernel does not apply.
///
/// The `c_mid`-channel map between the two exists a chunk at a time: at
/// full resolution it is 44 MB, and the three passes over it (candle's
/// matmul, ReLU, the head) took 0.08 s.
///
/// One op computes it, forward-only or tracked for a gradient:
/// [`autograd::reduced_score`](super::autograd::reduced_score).
pub fn reduce_relu_score(compute: Compute, x: &Tensor, reducer: &Tensor, head: &Tensor) -> Result<Option<Tensor>> {
    if !compute.kernels_on(x.device()) {
        return Ok(None);
    }
    super::autograd::reduced_score::reduce_relu_score(x, reducer, head).map(Some)
}

/// [`reduce_relu_score`] of the images in `xs` (planes of `plane` pixels,
/// as many a image as `reducer` has inputs): one value a pixel.
pub(crate) fn score_planes(xs: &[f32], plane: usize, reducer: &[f32], head: &[f32]) -> Vec<f32> {
    let c_in = reducer.len() / head.len();
    let n = xs.len() / (c_in * plane);
    par_overwrite(n * plane, SCORE_CHUNK, |task, out| {
        // A chunk may straddle images: one run of pixels per image.
        let (mut at, mut rest) = (task * SCORE_CHUNK, out);
        while !rest.is_empty() {
            let (image, p) = (at / plane, at % plane);
            let (run, tail) = rest.split_at_mut((plane - p).min(rest.len()));
            score_pixels(&xs[image * c_in * plane..][..c_in * plane], plane, p, reducer, head, run);
            at += run.len();
            rest = tail;
        }
    })
}

multiversion! {
    /// [`reduce_relu_score`] for pixels `p..p + out.len()` of one image
    /// (`c_in` planes of `plane` pixels), one reduced channel at a time.
    fn score_pixels(image: &[f32], plane: usize, p: usize, reducer: &[f32], head: &[f32], out: &mut [f32]) {
        let c_in = image.len() / plane;
        let mut reduced = [0f32; SCORE_CHUNK];
        let reduced = &mut reduced[..out.len()];
        out.fill(0.0);
        for (weights, &h) in reducer.chunks_exact(c_in).zip(head) {
            reduced.fill(0.0);
            for (ci, &wt) in weights.iter().enumerate() {
                let src = &image[ci * plane + p..][..reduced.len()];
                reduced.iter_mut().zip(src).for_each(|(r, &v)| *r = wt.mul_add(v, *r));
            }
            out.iter_mut().zip(reduced.iter()).for_each(|(o, &r)| *o = h.mul_add(r.max(0.0), *o));
        }
    }
}

/// The patches of output rows `y0..y0 + rows`: row `(c, ky, kx)` holds the
/// input pixels that tap `(ky, kx)` of channel `c` reads, zero outside.
pub(crate) fn im2col(image: &[f32], s: &Geometry, y0: usize, rows: usize, patches: &mut [f32]) {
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
    use crate::model::weights::seeded_normal;

    #[test]
    fn reduce_relu_score_is_two_convolutions_and_a_relu() -> Result<()> {
        // 3 x 700 pixels: chunks straddle the images.
        let (n, c_in, c_mid, h, w) = (3, 5, 7, 20, 35);
        let x = seeded_normal(0.0, 1.0, (n, c_in, h, w), 101)?;
        let reducer = seeded_normal(0.0, 1.0, (c_mid, c_in, 1, 1), 102)?;
        let head = seeded_normal(0.0, 1.0, (1, c_mid, 1, 1), 103)?;
        let ours = reduce_relu_score(Compute::default(), &x, &reducer, &head)?.expect("the CPU kernel applies");
        let candle = x.conv2d(&reducer, 0, 1, 1, 1)?.relu()?.conv2d(&head, 0, 1, 1, 1)?;
        assert_eq!(ours.dims(), candle.dims());
        let diff = (ours - candle)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-4, "max difference {diff}");
        Ok(())
    }

    #[test]
    fn agrees_with_candles_conv2d() -> Result<()> {
        // (c_in, c_out, h, w, k, stride, padding): the keypoint branch's 3x3
        // (direct), a 3x3 with 40 outputs (im2col), a 5x5 with less padding than k / 2,
        // ResNet's 7x7 stride-2 stem, a 1x1 and a strided 1x1, odd sizes.
        for (c_in, c_out, h, w, k, stride, padding) in [
            (3, 8, 17, 23, 3, 1, 1),
            (5, 40, 9, 10, 3, 1, 1),
            (4, 6, 8, 9, 5, 1, 1),
            (7, 5, 9, 11, 1, 1, 0),
            (8, 16, 9, 12, 3, 1, 1),
            (3, 5, 21, 18, 7, 2, 3),
            (6, 4, 11, 13, 1, 2, 0),
            (4, 3, 5, 6, 3, 2, 1),
        ] {
            let x = seeded_normal(0.0, 1.0, (2, c_in, h, w), 104)?;
            let weight = seeded_normal(0.0, 1.0, (c_out, c_in, k, k), 105)?;
            let bias = seeded_normal(0.0, 1.0, c_out, 106)?;
            let candle = x.conv2d(&weight, padding, stride, 1, 1)?.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?;
            for (relu, candle) in [(false, candle.clone()), (true, candle.relu()?)] {
                let ours = conv2d_nchw(Compute::default(), &x, &weight, &bias, stride, padding, relu)?.expect("the CPU kernel applies");
                assert_eq!(ours.dims(), candle.dims());
                let diff = (ours - candle)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-4, "k {k} stride {stride} relu {relu}: max difference {diff}");
            }
        }
        Ok(())
    }
}
