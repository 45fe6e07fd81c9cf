//! The deformable transformer encoder: post-norm layers of multi-scale
//! deformable self-attention and a feed-forward network, over the tokens of
//! all feature levels at once.
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use super::architecture::EncoderArch;
use super::config::Activation;
use super::deformable_attention::MsDeformAttn;
use super::kernels::deformable_sampling::DeformableLayout;
use super::kernels::elementwise::add;
use super::kernels::transpose::{tokens_of_levels, transposed};
use super::layers::{feed_forward, Epilogue, LayerNorm, Linear};
use crate::profile;

const EPS: f32 = 1e-5;

struct EncoderLayer {
    self_attn: MsDeformAttn,
    norm1: LayerNorm,
    linear1: Linear,
    linear2: Linear,
    norm2: LayerNorm,
    activation: Activation,
}

impl EncoderLayer {
    fn new(vb: VarBuilder, arch: &EncoderArch, d: usize, levels: usize) -> Result<Self> {
        Ok(Self {
            self_attn: MsDeformAttn::new(vb.pp("self_attn"), d, levels, arch.heads, arch.points)?,
            norm1: LayerNorm::new(vb.pp("norm1"), d, EPS)?,
            linear1: Linear::new(vb.pp("linear1"), d, arch.ffn_dim)?,
            linear2: Linear::new(vb.pp("linear2"), arch.ffn_dim, d)?,
            norm2: LayerNorm::new(vb.pp("norm2"), d, EPS)?,
            activation: arch.activation,
        })
    }

    fn forward(&self, src: &Tensor, pos: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
        let attended = self.self_attn.forward(add(src, pos)?, src, layout)?;
        let src = profile::stage("encoder > norms", || self.norm1.forward_sum(src, &attended))?;
        let epilogue = match self.activation {
            Activation::Relu => Epilogue::Relu,
            Activation::Gelu => Epilogue::Gelu,
        };
        let out = profile::stage("encoder > feed-forward", || feed_forward(&src, &self.linear1, epilogue, &self.linear2))?;
        profile::stage("encoder > norms", || self.norm2.forward_sum(&src, &out))
    }
}

pub struct DeformableEncoder {
    layers: Vec<EncoderLayer>,
    level_embed: Tensor,
    heads: usize,
    points: usize,
}

impl DeformableEncoder {
    /// `vb` at `descriptor.transformer`.
    pub fn new(vb: VarBuilder, arch: &EncoderArch, d: usize, levels: usize) -> Result<Self> {
        let layers = (0..arch.layers)
            .map(|i| EncoderLayer::new(vb.pp(format!("encoder.layers.{i}")), arch, d, levels))
            .collect::<Result<_>>()?;
        Ok(Self { layers, level_embed: vb.get((levels, d), "level_embed")?, heads: arch.heads, points: arch.points })
    }

    /// `srcs[l]`, `pos[l]`: `[1, d, H_l, W_l]`. Returns the encoded levels in
    /// the same shapes. The levels are dropped once copied into tokens:
    /// 58 MB at 1024 px, alive through every layer's peak otherwise.
    pub fn forward(&self, srcs: Vec<Tensor>, pos: &[Tensor]) -> Result<Vec<Tensor>> {
        let shapes = srcs.iter().map(|s| Ok((s.dim(2)?, s.dim(3)?))).collect::<Result<Vec<_>>>()?;
        let layout = DeformableLayout { shapes: shapes.clone(), heads: self.heads, points: self.points };
        let mut src = tokens_of_levels(&srcs, None)?;
        drop(srcs);
        let lvl_pos = tokens_of_levels(pos, Some(&self.level_embed))?;
        for layer in &self.layers {
            src = layer.forward(&src, &lvl_pos, &layout)?;
        }
        let d = src.dim(1)?;
        let mut start = 0;
        shapes
            .iter()
            .map(|&(h, w)| {
                let level = transposed(&src.narrow(0, start, h * w)?)?.reshape((1, d, h, w));
                start += h * w;
                level
            })
            .collect()
    }
}
