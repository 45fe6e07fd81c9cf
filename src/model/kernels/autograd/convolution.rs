//! A dense 2-D convolution (NCHW, square kernel, one group) with its
//! backward pass. Stride-1 convolutions with few channels (the keypoint
//! branch's) run it as direct passes, as their forward: `dX` is the
//! convolution of `dY` with the kernel flipped and its channels swapped,
//! `dW` a column-wise sum of `dY`'s rows times the input rows each tap
//! reads. The others run it on
//! the forward's tiles of im2col patches: per tile, `dW += dY_tile .
//! patches^T` and `dpatches = W^T . dY_tile`, which col2im adds back onto
//! the input pixels each patch value came from.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{activation, like_input, sum_in_order, ThreeGradients};
use crate::buffers::par_zeros;
use crate::gemm::{sgemm_a_transposed, Gemm};
use crate::model::kernels::convolution::{convolve, direct, im2col, row_taps, Geometry, DIRECT_MAX_OUTPUTS};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{self, multiversion};

/// `x` `[n, c_in, h, w]`, `weight` `[c_out, c_in, k, k]`, `bias` `[c_out]`;
/// returns `[n, c_out, h_out, w_out]`, through a ReLU with `relu`,
/// differentiable in all three. The forward's products run on `gemm`.
pub fn conv2d(gemm: Gemm, x: &Tensor, weight: &Tensor, bias: &Tensor, (stride, padding): (usize, usize), relu: bool) -> Result<Tensor> {
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, Convolution { gemm, stride, padding, relu })
}

struct Convolution {
    gemm: Gemm,
    stride: usize,
    padding: usize,
    relu: bool,
}

impl CustomOp3 for Convolution {
    fn name(&self) -> &'static str {
        "conv2d"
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
        let s = Geometry::of(l1.shape(), l2.shape(), self.stride, self.padding)?;
        let (n, c_out) = (l1.shape().dims()[0], l2.shape().dims()[0]);
        if l3.shape().dims1()? != c_out {
            candle_core::bail!("conv2d: bias {:?} does not fit weight {:?}", l3.shape(), l2.shape());
        }
        let out = convolve(self.gemm, contiguous_f32(s1, l1)?, contiguous_f32(s2, l2)?, contiguous_f32(s3, l3)?, n, c_out, &s, self.relu);
        Ok((CpuStorage::F32(out), Shape::from((n, c_out, s.h_out, s.w_out))))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, bias: &Tensor, out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let s = Geometry::of(x.shape(), weight.shape(), self.stride, self.padding)?;
        let c_out = weight.dim(0)?;
        // Through the ReLU first.
        let grad_out = if self.relu {
            with_cpu_slice(out, |ys| {
                with_cpu_slice(grad_out, |g| {
                    let mut g = g.to_vec();
                    activation::relu_backward_in_place(ys, &mut g);
                    Tensor::from_vec(g, out.shape(), out.device())
                })
            })???
        } else {
            grad_out.clone()
        };
        // The image a network starts from needs no gradient.
        let input_gradient = x.track_op();
        let grads = with_cpu_slice(x, |xs| {
            with_cpu_slice(weight, |ws| with_cpu_slice(&grad_out, |g| backward(self.gemm, xs, ws, g, c_out, &s, input_gradient)))
        })???;
        Ok((grads.x.map(|g| like_input(g, x)).transpose()?, Some(like_input(grads.weight, weight)?), Some(like_input(grads.bias, bias)?)))
    }
}

/// The gradients of a convolution's three inputs, in their layouts (the
/// input's only where it is asked for).
struct Gradients {
    x: Option<Vec<f32>>,
    weight: Vec<f32>,
    bias: Vec<f32>,
}

/// Floats of one tile's patches in the backward pass: a quarter of the
/// forward's tiles, so that even a 256 px map splits into enough tiles for
/// every thread, each tile's products on its own.
const BACKWARD_TILE_FLOATS: usize = 1 << 18;

fn backward(gemm: Gemm, xs: &[f32], weight: &[f32], g: &[f32], c_out: usize, s: &Geometry, input_gradient: bool) -> Gradients {
    if s.stride == 1 && s.padding < s.k && c_out.max(s.c_in) <= DIRECT_MAX_OUTPUTS {
        direct_backward(xs, weight, g, c_out, s, input_gradient)
    } else {
        tiled_backward(gemm, xs, weight, g, c_out, s, input_gradient)
    }
}

/// The direct backward pass of a stride-1 convolution: im2col would copy
/// every input pixel `k * k` times for products of only 8-16 rows.
fn direct_backward(xs: &[f32], weight: &[f32], g: &[f32], c_out: usize, s: &Geometry, input_gradient: bool) -> Gradients {
    let n = xs.len() / (s.c_in * s.h * s.w);
    // Output pixel (y, x) read input pixel (y + ky - p, x + kx - p): the
    // input's gradient is `dY` convolved with padding `k - 1 - p`.
    let transposed =
        Geometry { c_in: c_out, h: s.h_out, w: s.w_out, k: s.k, stride: 1, padding: s.k - 1 - s.padding, h_out: s.h, w_out: s.w };
    let x = input_gradient
        .then(|| direct(g, &flipped_transposed(weight, c_out, s.c_in, s.k), &vec![0f32; s.c_in], n, s.c_in, &transposed, false));
    Gradients { x, weight: weight_gradient(xs, g, n, c_out, s), bias: bias_gradient(g, c_out, s.h_out * s.w_out) }
}

/// `W'[ci, co, ky, kx] = W[co, ci, k - 1 - ky, k - 1 - kx]`.
fn flipped_transposed(weight: &[f32], c_out: usize, c_in: usize, k: usize) -> Vec<f32> {
    let kk = k * k;
    let mut out = vec![0f32; weight.len()];
    for (co, kernels) in weight.chunks_exact(c_in * kk).enumerate() {
        for (ci, kernel) in kernels.chunks_exact(kk).enumerate() {
            out[(ci * c_out + co) * kk..][..kk].iter_mut().zip(kernel.iter().rev()).for_each(|(o, &w)| *o = w);
        }
    }
    out
}

/// `dW[co, ci, ky, kx]`: the sum over the output pixels of `dY[co, y, x]
/// X[ci, y + ky - p, x + kx - p]`. Output channels in parallel; each sums
/// column by column over its rows in order (element-wise, as the forward's
/// rows), then across the columns.
fn weight_gradient(xs: &[f32], g: &[f32], n: usize, c_out: usize, s: &Geometry) -> Vec<f32> {
    let (plane, image_len) = (s.h_out * s.w_out, s.c_in * s.h * s.w);
    let per_channel: Vec<Vec<f32>> = (0..c_out)
        .into_par_iter()
        .map(|co| {
            let mut columns = vec![0f32; s.taps() * s.w_out];
            for image in 0..n {
                let g_plane = &g[(image * c_out + co) * plane..][..plane];
                for (y, g_row) in g_plane.chunks_exact(s.w_out).enumerate() {
                    weight_row(&xs[image * image_len..][..image_len], g_row, s, y, &mut columns);
                }
            }
            columns.chunks_exact(s.w_out).map(|tap| simd::lane_sum(tap, |v| v)).collect()
        })
        .collect();
    per_channel.concat()
}

multiversion! {
    /// Adds output row `y` of one output channel to its per-column sums of
    /// `dW` (`columns`, `w_out` a tap): for every input channel and tap,
    /// `g_row` times the input row the tap reads.
    fn weight_row(image: &[f32], g_row: &[f32], s: &Geometry, y: usize, columns: &mut [f32]) {
        row_taps(image, s, y, |tap, reached, src| {
            let sums = &mut columns[tap * s.w_out..][reached.clone()];
            for ((sum, &g), &v) in sums.iter_mut().zip(&g_row[reached]).zip(src) {
                *sum = g.mul_add(v, *sum);
            }
        });
    }
}

/// The backward pass on im2col tiles.
fn tiled_backward(gemm: Gemm, xs: &[f32], weight: &[f32], g: &[f32], c_out: usize, s: &Geometry, input_gradient: bool) -> Gradients {
    let (taps, plane, image_len) = (s.taps(), s.h_out * s.w_out, s.c_in * s.h * s.w);
    let rows_per_tile = (BACKWARD_TILE_FLOATS / (taps * s.w_out).max(1)).clamp(1, s.h_out.max(1));
    let tiles: Vec<usize> = (0..s.h_out).step_by(rows_per_tile).collect();
    let mut grad_x = if input_gradient { par_zeros(xs.len()) } else { Vec::new() };
    let mut weight_shares = Vec::with_capacity(tiles.len() * xs.len() / image_len.max(1));
    for (i, (image, g_image)) in xs.chunks_exact(image_len).zip(g.chunks_exact(c_out * plane)).enumerate() {
        // Each tile's share of dW and its patches' gradients, tiles in parallel.
        let per_tile: Vec<(Vec<f32>, Vec<f32>)> = tiles
            .par_iter()
            .map(|&y0| {
                let rows = rows_per_tile.min(s.h_out - y0);
                let cols = rows * s.w_out;
                let mut grad_tile = vec![0f32; c_out * cols];
                for (c, row) in grad_tile.chunks_exact_mut(cols).enumerate() {
                    row.copy_from_slice(&g_image[c * plane + y0 * s.w_out..][..cols]);
                }
                let mut patches = vec![0f32; taps * cols];
                im2col(image, s, y0, rows, &mut patches);
                // Added to zeros: the product that AMX accumulates.
                let mut share = vec![0f32; c_out * taps];
                gemm.sgemm(c_out, taps, cols, &grad_tile, &patches, true, &mut share, 1.0, 1.0);
                if input_gradient {
                    sgemm_a_transposed(taps, cols, c_out, weight, &grad_tile, &mut patches, 0.0);
                }
                (share, patches)
            })
            .collect();
        // Tile by tile, in order: the input rows that two tiles read take their sums in one order.
        for (&y0, (share, grad_patches)) in tiles.iter().zip(per_tile) {
            if input_gradient {
                col2im(&grad_patches, s, y0, rows_per_tile.min(s.h_out - y0), &mut grad_x[i * image_len..][..image_len]);
            }
            weight_shares.push(share);
        }
    }
    let x = input_gradient.then_some(grad_x);
    Gradients { x, weight: sum_in_order(weight_shares, c_out * taps), bias: bias_gradient(g, c_out, plane) }
}

/// `dL/db`: each channel's sum over the pixels of every image, the images
/// added in order.
fn bias_gradient(g: &[f32], c_out: usize, plane: usize) -> Vec<f32> {
    let per_image = g.par_chunks(c_out * plane).map(|image| image.chunks_exact(plane).map(|p| p.iter().sum()).collect()).collect();
    sum_in_order(per_image, c_out)
}

/// Adds the gradients of tile `y0..y0 + rows`'s patches (as [`im2col`]
/// lays them out) onto the input pixels they were read from; the taps
/// that read padding add nothing. Channels in parallel: a channel's taps
/// write only to its own plane.
fn col2im(patches: &[f32], s: &Geometry, y0: usize, rows: usize, grad_image: &mut [f32]) {
    let (kk, cols) = (s.k * s.k, rows * s.w_out);
    grad_image.par_chunks_mut(s.h * s.w).zip(patches.par_chunks(kk * cols)).for_each(|(channel, taps)| {
        for (tap, values) in taps.chunks_exact(cols).enumerate() {
            let (ky, kx) = (tap / s.k, tap % s.k);
            for (r, row) in values.chunks_exact(s.w_out).enumerate() {
                let Some(iy) = ((y0 + r) * s.stride + ky).checked_sub(s.padding).filter(|&iy| iy < s.h) else { continue };
                let dst = &mut channel[iy * s.w..(iy + 1) * s.w];
                for (ox, v) in row.iter().enumerate() {
                    if let Some(ix) = (ox * s.stride + kx).checked_sub(s.padding).filter(|&ix| ix < s.w) {
                        dst[ix] += v;
                    }
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn conv2d_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // (c_in, c_out, h, w, k, stride, padding): the keypoint branch's 3x3,
        // a 1x1 and a 5x5 with less padding than k / 2 on the direct pass;
        // the descriptor branch's strided 3x3 and a 3x3 with more outputs
        // than the direct pass takes on im2col tiles, the latter on an
        // 80 x 100 map of two tiles, the last one short; odd sizes. Strided
        // sizes leave no remainder: candle's backward (conv_transpose2d
        // without output padding) returns a narrower input gradient otherwise.
        for (c_in, c_out, h, w, k, stride, padding) in [
            (3, 8, 17, 23, 3, 1, 1),
            (7, 5, 9, 11, 1, 1, 0),
            (4, 6, 8, 9, 5, 1, 1),
            (8, 4, 80, 100, 3, 1, 1),
            (5, 12, 11, 13, 3, 2, 1),
            (4, 40, 80, 100, 3, 1, 1),
        ] {
            let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (2, c_in, h, w), 21)?)?;
            let weight = Var::from_tensor(&seeded_normal(0.0, 0.3, (c_out, c_in, k, k), 22)?)?;
            let bias = Var::from_tensor(&seeded_normal(0.0, 1.0, c_out, 23)?)?;
            for relu in [false, true] {
                let fast = conv2d(Gemm::default(), &x, &weight, &bias, (stride, padding), relu)?;
                let reference = x.conv2d(&weight, padding, stride, 1, 1)?.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?;
                let reference = if relu { reference.relu()? } else { reference };
                assert_eq!(fast.dims(), reference.dims());
                assert_same_gradients(&weighted_sum(&fast, 24)?, &weighted_sum(&reference, 24)?, &[&x, &weight, &bias], 1e-4)?;
            }
        }
        Ok(())
    }

    #[test]
    fn an_input_without_a_graph_gets_no_gradient() -> Result<()> {
        // The direct pass and the im2col tiles.
        for c_out in [8, 40] {
            let image = seeded_normal(0.0, 1.0, (1, 3, 20, 24), 25)?;
            let weight = Var::from_tensor(&seeded_normal(0.0, 0.3, (c_out, 3, 3, 3), 26)?)?;
            let bias = Var::from_tensor(&seeded_normal(0.0, 1.0, c_out, 27)?)?;
            let fast = conv2d(Gemm::default(), &image, &weight, &bias, (1, 1), true)?;
            let reference = image.conv2d(&weight, 1, 1, 1, 1)?.broadcast_add(&bias.reshape((1, c_out, 1, 1))?)?.relu()?;
            let loss = weighted_sum(&fast, 28)?;
            assert!(loss.backward()?.get(&image).is_none());
            assert_same_gradients(&loss, &weighted_sum(&reference, 28)?, &[&weight, &bias], 1e-4)?;
        }
        Ok(())
    }
}
