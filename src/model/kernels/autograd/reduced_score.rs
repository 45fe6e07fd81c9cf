//! The keypoint head's share of one reduced map, `head . relu(reducer .
//! x)` at every pixel, as one op with its backward pass: a chunk of pixels
//! at a time, the reduced channels recomputed rather than kept (at full
//! resolution they are 16 channels of the whole map).
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{like_inputs, sum_in_order, ThreeGradients};
use crate::model::kernels::convolution::{score_planes, SCORE_CHUNK};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};
use crate::simd::{dot, multiversion};

/// `x` `[n, c_in, h, w]`, `reducer` `[c_mid, c_in, 1, 1]`, `head` `[1,
/// c_mid, 1, 1]`; returns `[n, 1, h, w]`, differentiable in all three.
pub fn reduce_relu_score(x: &Tensor, reducer: &Tensor, head: &Tensor) -> Result<Tensor> {
    let (c_in, c_mid) = (x.dim(1)?, reducer.dim(0)?);
    if reducer.elem_count() != c_mid * c_in || head.elem_count() != c_mid {
        candle_core::bail!("reduced score: input {:?} does not fit reducer {:?} and head {:?}", x.shape(), reducer.shape(), head.shape());
    }
    x.contiguous()?.apply_op3(&reducer.contiguous()?, &head.contiguous()?, ReducedScore)
}

struct ReducedScore;

impl CustomOp3 for ReducedScore {
    fn name(&self) -> &'static str {
        "reduced-score"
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
        let (n, _, h, w) = l1.shape().dims4()?;
        let out = score_planes(contiguous_f32(s1, l1)?, h * w, contiguous_f32(s2, l2)?, contiguous_f32(s3, l3)?);
        Ok((CpuStorage::F32(out), Shape::from((n, 1, h, w))))
    }

    fn bwd(&self, x: &Tensor, reducer: &Tensor, head: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let (n, c_in, h, w) = x.dims4()?;
        let (plane, c_mid) = (h * w, head.elem_count());
        let chunks = plane.div_ceil(SCORE_CHUNK);
        let shares: Vec<ChunkGradients> = with_cpu_slice(x, |xs| {
            with_cpu_slice(reducer, |rs| {
                with_cpu_slice(head, |hs| {
                    with_cpu_slice(grad_out, |g| {
                        (0..n * chunks)
                            .into_par_iter()
                            .map(|task| {
                                let (image, p) = (task / chunks, task % chunks * SCORE_CHUNK);
                                let len = SCORE_CHUNK.min(plane - p);
                                let pixels = Pixels { image: &xs[image * c_in * plane..][..c_in * plane], plane, p, len };
                                chunk_backward(&pixels, rs, hs, &g[image * plane + p..][..len])
                            })
                            .collect()
                    })
                })
            })
        })????;
        let mut grad_x = vec![0f32; x.elem_count()];
        let (mut reducer_shares, mut head_shares) = (Vec::with_capacity(shares.len()), Vec::with_capacity(shares.len()));
        for (task, share) in shares.into_iter().enumerate() {
            let (image, p) = (task / chunks, task % chunks * SCORE_CHUNK);
            let len = share.x.len() / c_in;
            for (ci, values) in share.x.chunks_exact(len).enumerate() {
                grad_x[(image * c_in + ci) * plane + p..][..len].copy_from_slice(values);
            }
            reducer_shares.push(share.reducer);
            head_shares.push(share.head);
        }
        let grad_reducer = sum_in_order(reducer_shares, c_mid * c_in);
        like_inputs([(grad_x, x), (grad_reducer, reducer), (sum_in_order(head_shares, c_mid), head)])
    }
}

/// A chunk's gradients: of its pixels of `x` (`[c_in, len]`), and its
/// shares of the reducer's and the head's.
struct ChunkGradients {
    x: Vec<f32>,
    reducer: Vec<f32>,
    head: Vec<f32>,
}

/// Pixels `p..p + len` of one image (`c_in` planes of `plane` pixels).
struct Pixels<'a> {
    image: &'a [f32],
    plane: usize,
    p: usize,
    len: usize,
}

impl Pixels<'_> {
    #[inline(always)]
    fn input(&self, ci: usize) -> &[f32] {
        &self.image[ci * self.plane + self.p..][..self.len]
    }
}

multiversion! {
    /// With `z = reducer . x` and `s = head . relu(z)`: `dhead = sum relu(z) ds`,
    /// `dz = head ds` where `z > 0`, `dreducer = sum dz x`, `dx = reducer^T dz`.
    fn chunk_backward(pixels: &Pixels, reducer: &[f32], head: &[f32], g: &[f32]) -> ChunkGradients {
        let c_in = reducer.len() / head.len();
        let len = pixels.len;
        let mut grads = ChunkGradients { x: vec![0f32; c_in * len], reducer: vec![0f32; reducer.len()], head: vec![0f32; head.len()] };
        let mut z = vec![0f32; len];
        for (m, (weights, &h)) in reducer.chunks_exact(c_in).zip(head).enumerate() {
            z.fill(0.0);
            for (ci, &wt) in weights.iter().enumerate() {
                z.iter_mut().zip(pixels.input(ci)).for_each(|(z, &v)| *z = wt.mul_add(v, *z));
            }
            z.iter_mut().for_each(|z| *z = z.max(0.0));
            grads.head[m] = dot(&z, g);
            // z becomes dz.
            z.iter_mut().zip(g).for_each(|(z, g)| *z = if *z > 0.0 { h * g } else { 0.0 });
            for (ci, &wt) in weights.iter().enumerate() {
                grads.reducer[m * c_in + ci] = dot(&z, pixels.input(ci));
                let dx = &mut grads.x[ci * len..][..len];
                dx.iter_mut().zip(&z).for_each(|(d, dz)| *d = wt.mul_add(*dz, *d));
            }
        }
        grads
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::seeded_normal;

    #[test]
    fn reduced_score_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Two images of 1500 pixels: chunks that end inside a plane.
        let x = Var::from_tensor(&seeded_normal(0.0, 1.0, (2, 5, 30, 50), 81)?)?;
        let reducer = Var::from_tensor(&seeded_normal(0.0, 0.5, (4, 5, 1, 1), 82)?)?;
        let head = Var::from_tensor(&seeded_normal(0.0, 0.5, (1, 4, 1, 1), 83)?)?;
        let fast = reduce_relu_score(&x, &reducer, &head)?;
        let reference = x.conv2d(&reducer, 0, 1, 1, 1)?.relu()?.conv2d(&head, 0, 1, 1, 1)?;
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 84)?, &weighted_sum(&reference, 84)?, &[&x, &reducer, &head], 1e-4)
    }
}
