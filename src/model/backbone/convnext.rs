//! ConvNeXt (Liu et al. 2022) as the reference uses it: stem, three
//! downsampling layers, four stages of blocks; no head. Computed
//! channels-last (`[1, H, W, C]`) throughout, as the blocks' per-pixel
//! linear layers want; each stage's output is handed on as NCHW.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::kernels::channels_last::{depthwise_conv_nhwc, patch_conv_nhwc};
use crate::model::kernels::transpose::transposed;
use crate::model::layers::{scaled_residual_feed_forward, Epilogue, LayerNorm, Linear};
use crate::model::Compute;
use crate::profile;

const EPS: f32 = 1e-6;

/// Depthwise 7x7 -> LayerNorm -> Linear 4x -> GELU (erf) -> Linear -> gamma, residual.
struct Block {
    dw_weight: Tensor,
    dw_bias: Tensor,
    norm: LayerNorm,
    pwconv1: Linear,
    pwconv2: Linear,
    gamma: Tensor,
    compute: Compute,
}

impl Block {
    fn new(vb: VarBuilder, compute: Compute, dim: usize) -> Result<Self> {
        Ok(Self {
            dw_weight: vb.get((dim, 1, 7, 7), "dwconv.weight")?,
            dw_bias: vb.get(dim, "dwconv.bias")?,
            norm: LayerNorm::new(vb.pp("norm"), compute, dim, EPS)?,
            pwconv1: Linear::new(vb.pp("pwconv1"), compute, dim, 4 * dim)?,
            pwconv2: Linear::new(vb.pp("pwconv2"), compute, 4 * dim, dim)?,
            gamma: vb.get(dim, "gamma")?,
            compute,
        })
    }

    /// `x`: `[1, H, W, C]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = profile::stage("backbone > depthwise 7x7", || depthwise_conv_nhwc(self.compute, x, &self.dw_weight, &self.dw_bias, 3))?;
        let y = profile::stage("backbone > norms", || self.norm.forward(&y))?;
        profile::stage("backbone > pwconv1, GELU, pwconv2, residual", || {
            scaled_residual_feed_forward(&y, &self.pwconv1, Epilogue::Gelu, &self.pwconv2, &self.gamma, x)
        })
    }
}

/// Stem (conv 4x4/4 + LayerNorm) or downsampling layer (LayerNorm + conv 2x2/2).
struct Downsample {
    norm: LayerNorm,
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    norm_first: bool,
    compute: Compute,
}

impl Downsample {
    fn new(vb: VarBuilder, compute: Compute, c_in: usize, c_out: usize, kernel: usize, norm_first: bool) -> Result<Self> {
        let (conv, norm, norm_dim) = if norm_first { ("1", "0", c_in) } else { ("0", "1", c_out) };
        Ok(Self {
            norm: LayerNorm::new(vb.pp(norm), compute, norm_dim, EPS)?,
            weight: vb.get((c_out, c_in, kernel, kernel), &format!("{conv}.weight"))?,
            bias: vb.get(c_out, &format!("{conv}.bias"))?,
            kernel,
            norm_first,
            compute,
        })
    }

    /// `x`: `[1, H, W, C]` (LayerNorm over C is ConvNeXt's channels_first norm).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if self.norm_first {
            patch_conv_nhwc(self.compute, &self.norm.forward(x)?, &self.weight, &self.bias, self.kernel)
        } else {
            self.norm.forward(&patch_conv_nhwc(self.compute, x, &self.weight, &self.bias, self.kernel)?)
        }
    }
}

pub struct ConvNeXt {
    downsample: Vec<Downsample>,
    stages: Vec<Vec<Block>>,
    compute: Compute,
}

impl ConvNeXt {
    pub fn new(vb: VarBuilder, compute: Compute, dims: &[usize; 4], depths: &[usize; 4]) -> Result<Self> {
        let ds = vb.pp("downsample_layers");
        let mut downsample = vec![Downsample::new(ds.pp(0), compute, 3, dims[0], 4, false)?];
        for i in 1..4 {
            downsample.push(Downsample::new(ds.pp(i), compute, dims[i - 1], dims[i], 2, true)?);
        }
        let stages = (0..4)
            .map(|s| (0..depths[s]).map(|b| Block::new(vb.pp(format!("stages.{s}.{b}")), compute, dims[s])).collect())
            .collect::<Result<_>>()?;
        Ok(Self { downsample, stages, compute })
    }

    /// `x`: normalised RGB `[1, 3, H, W]`; the four stage outputs as NCHW.
    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let mut feat = x.permute((0, 2, 3, 1))?.contiguous()?;
        let mut outs = Vec::with_capacity(4);
        for (down, blocks) in self.downsample.iter().zip(&self.stages) {
            feat = down.forward(&feat)?;
            for block in blocks {
                feat = block.forward(&feat)?;
            }
            outs.push(nhwc_to_nchw(self.compute, &feat)?);
        }
        Ok(outs)
    }
}

/// `[1, H, W, C]` to `[1, C, H, W]`.
fn nhwc_to_nchw(compute: Compute, x: &Tensor) -> Result<Tensor> {
    let (_, h, w, c) = x.dims4()?;
    transposed(compute, &x.reshape((h * w, c))?)?.reshape((1, c, h, w))
}
