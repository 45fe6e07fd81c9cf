//! The core of multi-scale deformable attention (Deformable DETR's
//! `ms_deform_attn_core`): every query reads `points` bilinear samples per
//! head and level around its reference point, and sums them with its
//! softmax attention weights.
//!
//! Conventions of the reference: a query of level `lq` at cell `(i, j)` has
//! the normalised reference point `((j + 0.5) / W_lq, (i + 0.5) / H_lq)` on
//! every level; the sampling location on level `l` is that point plus
//! `offset / (W_l, H_l)`; it is read with `grid_sample(2 loc - 1,
//! align_corners=False, padding_mode='zeros')`, i.e. at pixel
//! `loc * (W_l, H_l) - 0.5` with zero outside the map.
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use super::autograd::{like_inputs, ThreeGradients};
use super::{contiguous_f32, with_cpu_slice};
use crate::model::Compute;

mod backward;
mod forward;
mod fused;
mod ops;

pub use fused::{Attention, AttentionLayers};
pub use ops::deformable_sampling_ops;

/// Sizes of one attention call.
#[derive(Debug, Clone)]
pub struct DeformableLayout {
    /// `(H_l, W_l)` of each level, in token order.
    pub shapes: Vec<(usize, usize)>,
    pub heads: usize,
    pub points: usize,
}

impl DeformableLayout {
    pub fn levels(&self) -> usize {
        self.shapes.len()
    }

    pub fn tokens(&self) -> usize {
        self.shapes.iter().map(|(h, w)| h * w).sum()
    }

    pub(crate) fn level_starts(&self) -> Vec<usize> {
        self.shapes
            .iter()
            .scan(0, |acc, (h, w)| {
                let s = *acc;
                *acc += h * w;
                Some(s)
            })
            .collect()
    }

    /// Normalised reference point `(x, y)` of every token.
    pub fn reference_points(&self) -> Vec<[f32; 2]> {
        self.shapes
            .iter()
            .flat_map(|&(h, w)| (0..h * w).map(move |t| [((t % w) as f32 + 0.5) / w as f32, ((t / w) as f32 + 0.5) / h as f32]))
            .collect()
    }
}

/// `value`: `[tokens, d]` (heads x head_dim), `offsets`: `[tokens, heads *
/// levels * points * 2]`, `logits`: `[tokens, heads * levels * points]`
/// (before the softmax). Returns `[tokens, d]`.
pub fn deformable_sampling(
    compute: Compute,
    value: &Tensor,
    offsets: &Tensor,
    logits: &Tensor,
    layout: &DeformableLayout,
) -> Result<Tensor> {
    if compute.kernels_on(value.device()) {
        deformable_sampling_cpu(value, offsets, logits, layout)
    } else {
        deformable_sampling_ops(value, offsets, logits, layout)
    }
}

fn deformable_sampling_cpu(value: &Tensor, offsets: &Tensor, logits: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
    value.contiguous()?.apply_op3(&offsets.contiguous()?, &logits.contiguous()?, FusedSampling(layout.clone()))
}

/// The sampling of `value` (`[tokens, heads * head_dim]`) at `offsets`
/// with the softmax of `logits`, on CPU slices.
pub(crate) fn sample(layout: &DeformableLayout, value: &[f32], offsets: &[f32], logits: &[f32]) -> Vec<f32> {
    forward::forward(&forward::Inputs { layout, value, offsets, logits })
}

/// The gradients of [`sample`] for `grad_out`: of the value, the offsets
/// and the logits.
pub(crate) fn sample_backward(
    layout: &DeformableLayout,
    value: &[f32],
    offsets: &[f32],
    logits: &[f32],
    grad_out: &[f32],
) -> [Vec<f32>; 3] {
    let grads = backward::backward(&forward::Inputs { layout, value, offsets, logits }, grad_out);
    [grads.value, grads.offsets, grads.logits]
}

/// The CPU kernels as one candle op, so that the autograd sees a single
/// node with its own backward pass (training runs on them too).
struct FusedSampling(DeformableLayout);

impl FusedSampling {
    fn check(&self, value: &[f32], offsets: &[f32], logits: &[f32]) -> Result<()> {
        let (tokens, samples) = (self.0.tokens(), self.0.heads * self.0.levels() * self.0.points);
        if tokens == 0
            || !value.len().is_multiple_of(tokens * self.0.heads)
            || offsets.len() != tokens * samples * 2
            || logits.len() != tokens * samples
        {
            candle_core::bail!("deformable sampling: value, offsets or logits do not fit {} tokens and {samples} samples", tokens);
        }
        Ok(())
    }
}

impl CustomOp3 for FusedSampling {
    fn name(&self) -> &'static str {
        "deformable-sampling"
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
        let (value, offsets, logits) = (contiguous_f32(s1, l1)?, contiguous_f32(s2, l2)?, contiguous_f32(s3, l3)?);
        self.check(value, offsets, logits)?;
        Ok((CpuStorage::F32(sample(&self.0, value, offsets, logits)), l1.shape().clone()))
    }

    fn bwd(&self, value: &Tensor, offsets: &Tensor, logits: &Tensor, _out: &Tensor, grad_out: &Tensor) -> Result<ThreeGradients> {
        let [grad_value, grad_offsets, grad_logits] = with_cpu_slice(value, |v| {
            with_cpu_slice(offsets, |o| with_cpu_slice(logits, |l| with_cpu_slice(grad_out, |g| sample_backward(&self.0, v, o, l, g))))
        })????;
        like_inputs([(grad_value, value), (grad_offsets, offsets), (grad_logits, logits)])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gemm::{Gemm, GemmArithmetic, LinearWeights};
    use crate::model::weights::seeded_normal;
    use candle_core::{Device, Var};

    /// A small layout whose offsets of a few cells send some samples
    /// outside; two heads of `d / 2` channels.
    fn inputs(d: usize) -> Result<(DeformableLayout, Var, Var, Var)> {
        let layout = DeformableLayout { shapes: vec![(6, 5), (3, 3), (2, 1)], heads: 2, points: 3 };
        let t = layout.tokens();
        let value = Var::from_tensor(&seeded_normal(0.0, 1.0, (t, d), 101)?)?;
        let offsets = Var::from_tensor(&seeded_normal(0.0, 2.0, (t, 2 * 3 * 3 * 2), 102)?)?;
        let logits = Var::from_tensor(&seeded_normal(0.0, 1.0, (t, 2 * 3 * 3), 103)?)?;
        Ok((layout, value, offsets, logits))
    }

    fn borrowed((weight, bias): &(Vec<f32>, Vec<f32>)) -> LinearWeights<'_> {
        LinearWeights { weight, bias }
    }

    fn max_abs(x: &Tensor) -> Result<f32> {
        x.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> Result<f32> {
        max_abs(&(a - b)?)
    }

    #[test]
    fn cpu_kernel_matches_tensor_ops() -> Result<()> {
        // Heads of 4 channels (the generic path) and of 32 (the full-size model's).
        for d in [8, 64] {
            let (layout, value, offsets, logits) = inputs(d)?;
            let fast = deformable_sampling_cpu(&value, &offsets, &logits, &layout)?;
            let slow = deformable_sampling_ops(&value, &offsets, &logits, &layout)?;
            let diff = max_abs_diff(&fast, &slow)?;
            assert!(diff < 1e-5, "head_dim {}: max difference {diff}", d / 2);
        }
        Ok(())
    }

    /// `max |x| . |w|^T`: the largest `sum |a_i b_i|` of a linear layer's dot products.
    fn largest_abs_dot(x: &Tensor, w: &Tensor) -> Result<f32> {
        x.abs()?.matmul(&w.abs()?.t()?)?.flatten_all()?.max(0)?.to_scalar::<f32>()
    }

    #[test]
    fn fused_attention_matches_linear_layers_and_sampling() -> Result<()> {
        for gemm in [Gemm::fp32(), Gemm::new(GemmArithmetic::Fastest)] {
            fused_attention_matches_on(gemm)?;
        }
        Ok(())
    }

    fn fused_attention_matches_on(gemm: Gemm) -> Result<()> {
        // Chunks of 100 queries (the value projection's are 256), two heads
        // of 32 channels.
        let dev = Device::Cpu;
        let layout = DeformableLayout { shapes: vec![(20, 30), (10, 15), (3, 2)], heads: 2, points: 3 };
        let (t, d, samples) = (layout.tokens(), 64, 2 * 3 * 3);
        let (query, input) = (seeded_normal(0.0, 1.0, (t, d), 1)?, seeded_normal(0.0, 1.0, (t, d), 2)?);
        let layer = |outputs: usize, seed: u64| -> Result<(Tensor, Tensor)> {
            Ok((seeded_normal(0.0, 0.3, (outputs, d), seed)?, seeded_normal(0.0, 0.5, outputs, seed + 1)?))
        };
        let (value, offsets, logits, output) = (layer(d, 3)?, layer(samples * 2, 5)?, layer(samples, 7)?, layer(d, 9)?);
        let linear = |x: &Tensor, (w, b): &(Tensor, Tensor)| x.matmul(&w.t()?)?.broadcast_add(b);
        let projected = linear(&input, &value)?;
        let sampled = deformable_sampling_ops(&projected, &linear(&query, &offsets)?, &linear(&query, &logits)?, &layout)?;
        let want = linear(&sampled, &output)?;
        let values = |x: &Tensor| x.flatten_all()?.to_vec1::<f32>();
        let weights = |(w, b): &(Tensor, Tensor)| -> Result<(Vec<f32>, Vec<f32>)> { Ok((values(w)?, values(b)?)) };
        let (v, o, l, p) = (weights(&value)?, weights(&offsets)?, weights(&logits)?, weights(&output)?);
        let layers = AttentionLayers { value: borrowed(&v), offsets: borrowed(&o), logits: borrowed(&l), output: borrowed(&p) };
        let attention = Attention::new(gemm, &values(&input)?, &layers, &layout);
        let mut got = vec![f32::NAN; t * d];
        for (i, (q, out)) in values(&query)?.chunks(100 * d).zip(got.chunks_mut(100 * d)).enumerate() {
            attention.chunk(&attention.reference_points()[i * 100..], q, out);
        }
        let got = Tensor::from_vec(got, (t, d), &dev)?;
        // First-order worst case of the products' error (fp32, or bf16x3
        // where `gemm` runs on AMX): a value error passes the sampling's convex
        // weights unchanged; a logit error e moves the softmax weights by at
        // most 2e in sum, and an offset error e (pixels) a bilinear sample by
        // at most 2e max|v|; each sample's summation order adds 2^-24 a term;
        // the output projection sums what reaches it.
        let error = |x: &Tensor, (w, _): &(Tensor, Tensor)| -> Result<f32> { Ok(gemm.dot_error_bound(d) * largest_abs_dot(x, w)?) };
        let value_scale = max_abs(&projected)?;
        let sampled_error = error(&input, &value)?
            + 2.0 * value_scale * (error(&query, &logits)? + error(&query, &offsets)?)
            + (4 * samples) as f32 * 2f32.powi(-24) * value_scale;
        let output_gain = output.0.abs()?.sum(1)?.max(0)?.to_scalar::<f32>()?;
        let bound = sampled_error * output_gain + error(&sampled, &output)?;
        let diff = max_abs_diff(&got, &want)?;
        assert!(diff <= bound, "{gemm:?}: max difference {diff}, bound {bound} (output scale {})", max_abs(&want)?);
        Ok(())
    }

    #[test]
    fn cpu_backward_matches_autograd_of_tensor_ops() -> Result<()> {
        // Heads of 4 channels (one at a time), 8 and 16 (one block) and 24
        // (three blocks of 8).
        for d in [8, 16, 32, 48] {
            let (layout, value, offsets, logits) = inputs(d)?;
            // A loss that weighs every output element differently.
            let weights = seeded_normal(0.0, 1.0, value.shape(), 104)?;
            let loss = |out: Tensor| (out * &weights)?.sum_all();
            let fast = loss(deformable_sampling_cpu(&value, &offsets, &logits, &layout)?)?.backward()?;
            let slow = loss(deformable_sampling_ops(&value, &offsets, &logits, &layout)?)?.backward()?;
            for (name, var) in [("value", &value), ("offsets", &offsets), ("logits", &logits)] {
                let (f, s) = (fast.get(var).expect("cpu gradient"), slow.get(var).expect("ops gradient"));
                let scale = max_abs(s)?;
                let diff = max_abs_diff(f, s)?;
                assert!(diff <= 1e-4 * scale.max(1.0), "head_dim {}, {name}: max difference {diff} (scale {scale})", d / 2);
            }
        }
        Ok(())
    }
}
