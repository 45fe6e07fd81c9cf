//! GroupNorm on NCHW with its backward pass, group by group: with
//! `x^ = (x - mean) / sigma` over the group and `h = dY * weight[c]`,
//! `dX = (h - mean(h) - x^ mean(h x^)) / sigma`, `dweight[c] = sum dY x^`,
//! `dbias[c] = sum dY` over the channel. Composed of candle's ops, the norm
//! held seven nodes of the whole map.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};
use rayon::prelude::*;

use super::{like_inputs, ThreeGradients};
use crate::model::kernels::group_norm::{group_norm_planes, group_statistics};
use crate::model::kernels::{contiguous_f32, with_cpu_slice};

/// `nn.GroupNorm(groups, C)` of `x` `[n, C, h, w]` with `weight` and
/// `bias` `[C]`; differentiable in all three.
pub fn group_norm(x: &Tensor, groups: usize, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    let c = x.dim(1)?;
    if groups == 0 || !c.is_multiple_of(groups) || weight.dims1()? != c || bias.dims1()? != c {
        candle_core::bail!("group norm: input {:?}, weight {:?} and bias {:?} in {groups} groups", x.shape(), weight.shape(), bias.shape());
    }
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, GroupNorm { groups, eps })
}

struct GroupNorm {
    groups: usize,
    eps: f32,
}

impl CustomOp3 for GroupNorm {
    fn name(&self) -> &'static str {
        "group-norm"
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
        let (_, _, h, w) = l1.shape().dims4()?;
        let affine = (contiguous_f32(s2, l2)?, contiguous_f32(s3, l3)?);
        let out = group_norm_planes(contiguous_f32(s1, l1)?, h * w, self.groups, affine, self.eps);
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, bias: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let (_, c, h, w) = x.dims4()?;
        let channels = c / self.groups;
        let group_len = channels * h * w;
        let mut grad_x = vec![0f32; x.elem_count()];
        // Each group's input gradient, and its channels' weight and bias gradients.
        let shares: Vec<(Vec<f32>, Vec<f32>)> = with_cpu_slice(x, |xs| {
            with_cpu_slice(weight, |ws| {
                with_cpu_slice(grad_out, |g| {
                    grad_x
                        .par_chunks_mut(group_len)
                        .enumerate()
                        .map(|(i, dx)| {
                            let first = (i % self.groups) * channels;
                            let at = i * group_len;
                            let group = Group { x: &xs[at..at + group_len], g: &g[at..at + group_len], plane: h * w };
                            group.backward(&ws[first..first + channels], self.eps, dx)
                        })
                        .collect()
                })
            })
        })???;
        let (mut grad_weight, mut grad_bias) = (vec![0f32; c], vec![0f32; c]);
        for (i, (dw, db)) in shares.into_iter().enumerate() {
            let first = (i % self.groups) * channels;
            grad_weight[first..first + channels].iter_mut().zip(dw).for_each(|(s, v)| *s += v);
            grad_bias[first..first + channels].iter_mut().zip(db).for_each(|(s, v)| *s += v);
        }
        like_inputs([(grad_x, x), (grad_weight, weight), (grad_bias, bias)])
    }
}

/// One group's input values and output gradient, planes of `plane` values.
struct Group<'a> {
    x: &'a [f32],
    g: &'a [f32],
    plane: usize,
}

impl Group<'_> {
    /// Writes the input's gradient into `dx`; returns the channels'
    /// `sum dY x^` and `sum dY` (their weight and bias gradients).
    fn backward(&self, weight: &[f32], eps: f32, dx: &mut [f32]) -> (Vec<f32>, Vec<f32>) {
        let (mean, inv) = group_statistics(self.x, eps);
        let planes = || self.x.chunks_exact(self.plane).zip(self.g.chunks_exact(self.plane));
        let sums: Vec<(f64, f64)> = planes()
            .map(|(x, g)| {
                let (mut gx, mut gs) = (0f64, 0f64);
                for (x, g) in x.chunks(4096).zip(g.chunks(4096)) {
                    gx += x.iter().zip(g).map(|(x, g)| g * (x - mean) * inv).sum::<f32>() as f64;
                    gs += g.iter().sum::<f32>() as f64;
                }
                (gx, gs)
            })
            .collect();
        let n = self.x.len() as f64;
        let mean_h = (sums.iter().zip(weight).map(|(s, w)| s.1 * *w as f64).sum::<f64>() / n) as f32;
        let mean_hx = (sums.iter().zip(weight).map(|(s, w)| s.0 * *w as f64).sum::<f64>() / n) as f32;
        for (((x, g), dx), w) in planes().zip(dx.chunks_exact_mut(self.plane)).zip(weight) {
            for ((d, x), g) in dx.iter_mut().zip(x).zip(g) {
                let xhat = (x - mean) * inv;
                *d = (g * w - mean_h - xhat * mean_hx) * inv;
            }
        }
        sums.into_iter().map(|(gx, gs)| (gx as f32, gs as f32)).unzip()
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::layers::group_norm_ops;
    use crate::model::weights::seeded_normal;

    #[test]
    fn group_norm_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Two images, groups of three channels, planes longer than a chunk of sums.
        let x = Var::from_tensor(&seeded_normal(0.5, 2.0, (2, 12, 50, 90), 71)?)?;
        let w = Var::from_tensor(&seeded_normal(1.0, 0.2, 12, 72)?)?;
        let b = Var::from_tensor(&seeded_normal(0.0, 0.2, 12, 73)?)?;
        let fast = group_norm(&x, 4, &w, &b, 1e-5)?;
        let reference = group_norm_ops(&x, 4, &w, &b, 1e-5)?;
        let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "forward differs by {diff}");
        assert_same_gradients(&weighted_sum(&fast, 74)?, &weighted_sum(&reference, 74)?, &[&x, &w, &b], 1e-4)
    }
}
