//! The deformable transformer encoder: post-norm layers of multi-scale
//! deformable self-attention and a feed-forward network, over the tokens of
//! all feature levels at once.
use candle_core::{CpuStorage, InplaceOp2, Layout, Result, Tensor};
use candle_nn::VarBuilder;

use super::architecture::EncoderArch;
use super::config::Activation;
use super::deformable_attention::MsDeformAttn;
use super::kernels::autograd::encoder_layer::{encoder_layer as differentiable_encoder_layer, EncoderLayerParams};
use super::kernels::deformable_sampling::{AttentionLayers, DeformableLayout};
use super::kernels::elementwise::add;
use super::kernels::encoder_layer::{encoder_layer, EncoderLayerWeights};
use super::kernels::transpose::{tokens_of_levels, transposed};
use super::layers::{feed_forward, Epilogue, LayerNorm, Linear};
use super::Compute;
use crate::gemm::Gemm;
use crate::profile;

const EPS: f32 = 1e-5;

struct EncoderLayer {
    self_attn: MsDeformAttn,
    norm1: LayerNorm,
    linear1: Linear,
    linear2: Linear,
    norm2: LayerNorm,
    activation: Activation,
    compute: Compute,
}

impl EncoderLayer {
    fn new(vb: VarBuilder, compute: Compute, arch: &EncoderArch, d: usize, levels: usize) -> Result<Self> {
        Ok(Self {
            self_attn: MsDeformAttn::new(vb.pp("self_attn"), compute, d, levels, arch.heads, arch.points)?,
            norm1: LayerNorm::new(vb.pp("norm1"), compute, d, EPS)?,
            linear1: Linear::new(vb.pp("linear1"), compute, d, arch.ffn_dim)?,
            linear2: Linear::new(vb.pp("linear2"), compute, arch.ffn_dim, d)?,
            norm2: LayerNorm::new(vb.pp("norm2"), compute, d, EPS)?,
            activation: arch.activation,
            compute,
        })
    }

    /// The layer's output, at least at the tokens `only` lists (all tokens
    /// when `None`; the fused kernel leaves the others as they were).
    fn forward(&self, src: Tensor, pos: &Tensor, layout: &DeformableLayout, only: Option<&[usize]>) -> Result<Tensor> {
        if self.runs_fused(&src, pos) {
            return self.forward_fused(src, pos, layout, only);
        }
        if self.compute.kernels_on(src.device()) {
            return self.forward_differentiable(&src, pos, layout);
        }
        let attended = self.self_attn.forward(add(self.compute, &src, pos)?, &src, layout)?;
        let src = profile::stage("encoder > norms", || self.norm1.forward_sum(&src, &attended))?;
        let out = profile::stage("encoder > feed-forward", || feed_forward(&src, &self.linear1, self.epilogue(), &self.linear2))?;
        profile::stage("encoder > norms", || self.norm2.forward_sum(&src, &out))
    }

    fn epilogue(&self) -> Epilogue {
        match self.activation {
            Activation::Relu => Epilogue::Relu,
            Activation::Gelu => Epilogue::Gelu,
        }
    }

    /// Whether the whole layer runs as one CPU kernel: on CPU on the CPU
    /// kernels, nothing tracked for a gradient.
    fn runs_fused(&self, src: &Tensor, pos: &Tensor) -> bool {
        let mut inputs = vec![src, pos];
        inputs.extend(self.self_attn.linears().into_iter().chain([&self.linear1, &self.linear2]).flat_map(Linear::tensors));
        inputs.extend([&self.norm1, &self.norm2].into_iter().flat_map(LayerNorm::tensors));
        self.compute.forward_kernels(&inputs)
    }

    /// The layer as one differentiable op with a backward pass of ours (training on the CPU kernels).
    fn forward_differentiable(&self, src: &Tensor, pos: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
        let [value, offsets, logits, output] = self.self_attn.linears().map(|l| l.tensors());
        let params = EncoderLayerParams {
            linears: [value, offsets, logits, output, self.linear1.tensors(), self.linear2.tensors()],
            norms: [self.norm1.tensors(), self.norm2.tensors()],
            eps: EPS,
        };
        differentiable_encoder_layer(self.compute.gemm, src, pos, &params, layout, self.activation)
    }

    /// The layer as [`encoder_layer`], a chunk of queries at a time, in
    /// place in `src`'s storage (the encoder's own token rows).
    fn forward_fused(&self, src: Tensor, pos: &Tensor, layout: &DeformableLayout, only: Option<&[usize]>) -> Result<Tensor> {
        let [value, offsets, logits, output] = self.self_attn.linears().map(Linear::cpu_params);
        let [value, offsets, logits, output] = [value?, offsets?, logits?, output?];
        let (linear1, linear2) = (self.linear1.cpu_params()?, self.linear2.cpu_params()?);
        let (norm1, norm2) = (self.norm1.cpu_params()?, self.norm2.cpu_params()?);
        let epilogue = self.epilogue();
        let activation = |block: &mut [f32]| epilogue.apply(block);
        let weights = EncoderLayerWeights {
            attention: AttentionLayers {
                value: value.borrowed(),
                offsets: offsets.borrowed(),
                logits: logits.borrowed(),
                output: output.borrowed(),
            },
            norm1: norm1.borrowed(),
            linear1: linear1.borrowed(),
            activation: &activation,
            linear2: linear2.borrowed(),
            norm2: norm2.borrowed(),
        };
        let src = src.contiguous()?;
        src.inplace_op2(&pos.contiguous()?, &InPlaceLayer { gemm: self.compute.gemm, weights: &weights, layout, only })?;
        Ok(src)
    }
}

/// [`encoder_layer`] as a candle op that overwrites the token rows.
struct InPlaceLayer<'a> {
    gemm: Gemm,
    weights: &'a EncoderLayerWeights<'a>,
    layout: &'a DeformableLayout,
    only: Option<&'a [usize]>,
}

impl InplaceOp2 for InPlaceLayer<'_> {
    fn name(&self) -> &'static str {
        "encoder-layer"
    }

    fn cpu_fwd(&self, tokens: &mut CpuStorage, tokens_layout: &Layout, pos: &CpuStorage, pos_layout: &Layout) -> Result<()> {
        let (CpuStorage::F32(tokens), CpuStorage::F32(pos)) = (tokens, pos) else {
            candle_core::bail!("encoder layer: f32 tokens and positions expected");
        };
        let (Some((t0, t1)), Some((p0, p1))) = (tokens_layout.contiguous_offsets(), pos_layout.contiguous_offsets()) else {
            candle_core::bail!("encoder layer: contiguous tokens and positions expected");
        };
        encoder_layer(self.gemm, &mut tokens[t0..t1], &pos[p0..p1], self.weights, self.layout, self.only);
        Ok(())
    }
}

pub struct DeformableEncoder {
    layers: Vec<EncoderLayer>,
    level_embed: Tensor,
    heads: usize,
    points: usize,
    compute: Compute,
}

impl DeformableEncoder {
    /// `vb` at `descriptor.transformer`.
    pub fn new(vb: VarBuilder, compute: Compute, arch: &EncoderArch, d: usize, levels: usize) -> Result<Self> {
        let layers = (0..arch.layers)
            .map(|i| EncoderLayer::new(vb.pp(format!("encoder.layers.{i}")), compute, arch, d, levels))
            .collect::<Result<_>>()?;
        Ok(Self { layers, level_embed: vb.get((levels, d), "level_embed")?, heads: arch.heads, points: arch.points, compute })
    }

    /// `srcs[l]`, `pos[l]`: `[1, d, H_l, W_l]`. Returns the encoded levels in
    /// the same shapes, exact at least at the tokens `last_only` lists (in
    /// the order of all levels' tokens, ascending): the last layer may skip
    /// the others, whose outputs nothing reads. The levels are dropped once
    /// copied into tokens: 58 MB at 1024 px, alive through every layer's
    /// peak otherwise.
    pub fn forward(&self, srcs: Vec<Tensor>, pos: &[Tensor], last_only: Option<&[usize]>) -> Result<Vec<Tensor>> {
        let shapes = srcs.iter().map(|s| Ok((s.dim(2)?, s.dim(3)?))).collect::<Result<Vec<_>>>()?;
        let layout = DeformableLayout { shapes: shapes.clone(), heads: self.heads, points: self.points };
        let mut src = tokens_of_levels(self.compute, &srcs, None)?;
        drop(srcs);
        let lvl_pos = tokens_of_levels(self.compute, pos, Some(&self.level_embed))?;
        for (i, layer) in self.layers.iter().enumerate() {
            let only = if i + 1 == self.layers.len() { last_only } else { None };
            src = layer.forward(src, &lvl_pos, &layout, only)?;
        }
        let d = src.dim(1)?;
        let mut start = 0;
        shapes
            .iter()
            .map(|&(h, w)| {
                let level = transposed(self.compute, &src.narrow(0, start, h * w)?)?.reshape((1, d, h, w));
                start += h * w;
                level
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use candle_core::{Device, Var};

    use super::*;
    use crate::gemm::GemmArithmetic;
    use crate::model::kernels::autograd::gradient_check::{assert_same_gradients, weighted_sum};
    use crate::model::weights::{seeded_normal, RandomWeights, TrackedWeights};
    use crate::model::KernelPath;

    /// One layer's output on the fused op of training and on the tensor-ops
    /// twin, with the gradients of the tokens, the positions and every
    /// parameter. Heads of 8 channels (the built-in model's kernel path) and
    /// of 6 (the generic one); both activations.
    #[test]
    fn fused_training_layer_matches_autograd_of_tensor_ops() -> Result<()> {
        for (d, activation) in [(16, Activation::Gelu), (12, Activation::Relu)] {
            let layout = DeformableLayout { shapes: vec![(6, 5), (3, 3), (2, 1)], heads: 2, points: 3 };
            let arch = EncoderArch { layers: 1, heads: 2, points: 3, ffn_dim: 24, activation };
            let random = RandomWeights::new(7);
            EncoderLayer::new(random.var_builder(&Device::Cpu), Compute::default(), &arch, d, 3)?;
            let vars: BTreeMap<String, Var> =
                random.tensors().into_iter().map(|(name, t)| Ok((name, Var::from_tensor(&t)?))).collect::<Result<_>>()?;
            let weights = TrackedWeights::new(vars.iter().map(|(name, v)| (name.clone(), v.as_tensor().clone())).collect());
            let src = Var::from_tensor(&seeded_normal(0.0, 1.0, (layout.tokens(), d), 11)?)?;
            let pos = Var::from_tensor(&seeded_normal(0.0, 1.0, (layout.tokens(), d), 12)?)?;
            let output = |compute| -> Result<Tensor> {
                let layer = EncoderLayer::new(weights.var_builder(&Device::Cpu), compute, &arch, d, 3)?;
                layer.forward(src.as_tensor().clone(), &pos, &layout, None)
            };
            // fp32 products on both sides: the comparison's bound is that of
            // two fp32 summation orders.
            let fast = output(Compute::new(KernelPath::CpuKernels, GemmArithmetic::Fp32))?;
            let reference = output(Compute::candle_ops())?;
            let diff = (&fast - &reference)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "d {d}: forward differs by {diff}");
            let mut inputs = vec![&src, &pos];
            inputs.extend(vars.values());
            assert_same_gradients(&weighted_sum(&fast, 13)?, &weighted_sum(&reference, 13)?, &inputs, 1e-4)?;
        }
        Ok(())
    }
}
