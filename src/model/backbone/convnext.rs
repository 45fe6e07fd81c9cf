//! ConvNeXt (Liu et al. 2022) as the reference uses it: stem, three
//! downsampling layers, four stages of blocks; no head.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::kernels::depthwise_conv::depthwise_conv2d;
use crate::model::layers::{Conv2d, Epilogue, LayerNorm, Linear};

const EPS: f32 = 1e-6;

/// Depthwise 7x7 -> LayerNorm -> Linear 4x -> GELU (erf) -> Linear -> gamma, residual.
struct Block {
    dw_weight: Tensor,
    dw_bias: Tensor,
    norm: LayerNorm,
    pwconv1: Linear,
    pwconv2: Linear,
    gamma: Tensor,
}

impl Block {
    fn new(vb: VarBuilder, dim: usize) -> Result<Self> {
        Ok(Self {
            dw_weight: vb.get((dim, 1, 7, 7), "dwconv.weight")?,
            dw_bias: vb.get(dim, "dwconv.bias")?,
            norm: LayerNorm::new(vb.pp("norm"), dim, EPS)?,
            pwconv1: Linear::new(vb.pp("pwconv1"), dim, 4 * dim)?,
            pwconv2: Linear::new(vb.pp("pwconv2"), 4 * dim, dim)?,
            gamma: vb.get(dim, "gamma")?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = depthwise_conv2d(x, &self.dw_weight, &self.dw_bias, 3)?;
        let y = y.permute((0, 2, 3, 1))?.contiguous()?; // channels last
        let y = self.norm.forward(&y)?;
        let y = self.pwconv1.forward_then(&y, Epilogue::Gelu)?;
        let y = self.pwconv2.forward(&y)?.broadcast_mul(&self.gamma)?;
        x + y.permute((0, 3, 1, 2))?
    }
}

/// Stem (conv 4x4/4 + LayerNorm) or downsampling layer (LayerNorm + conv 2x2/2).
struct Downsample {
    norm: LayerNorm,
    conv: Conv2d,
    norm_first: bool,
}

impl Downsample {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.norm_first {
            self.conv.forward(&self.norm.forward_channels_first(x)?)
        } else {
            self.norm.forward_channels_first(&self.conv.forward(x)?)
        }
    }
}

pub struct ConvNeXt {
    downsample: Vec<Downsample>,
    stages: Vec<Vec<Block>>,
}

impl ConvNeXt {
    pub fn new(vb: VarBuilder, dims: &[usize; 4], depths: &[usize; 4]) -> Result<Self> {
        let ds = vb.pp("downsample_layers");
        let mut downsample = vec![Downsample {
            conv: Conv2d::new(ds.pp("0.0"), 3, dims[0], 4, 4, 0, true)?,
            norm: LayerNorm::new(ds.pp("0.1"), dims[0], EPS)?,
            norm_first: false,
        }];
        for i in 1..4 {
            downsample.push(Downsample {
                norm: LayerNorm::new(ds.pp(format!("{i}.0")), dims[i - 1], EPS)?,
                conv: Conv2d::new(ds.pp(format!("{i}.1")), dims[i - 1], dims[i], 2, 2, 0, true)?,
                norm_first: true,
            });
        }
        let stages = (0..4)
            .map(|s| (0..depths[s]).map(|b| Block::new(vb.pp(format!("stages.{s}.{b}")), dims[s])).collect())
            .collect::<Result<_>>()?;
        Ok(Self { downsample, stages })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let mut feat = x.clone();
        let mut outs = Vec::with_capacity(4);
        for (down, blocks) in self.downsample.iter().zip(&self.stages) {
            feat = down.forward(&feat)?;
            for block in blocks {
                feat = block.forward(&feat)?;
            }
            outs.push(feat.clone());
        }
        Ok(outs)
    }
}
