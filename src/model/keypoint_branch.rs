//! The keypoint branch: a full-resolution score map in (0, 1).
//!
//! `legacy` is the paper's separate small CNN on the image (ALIKE-style
//! blocks at 1, 1/2, 1/8 and 1/32 resolution, fused at full resolution);
//! `shared_descriptor` upsamples the descriptor map instead. Resizes go
//! through `resize_bilinear`, which is differentiable off the CPU kernels
//! (stage-2 training).
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::architecture::KeypointArch;
use super::kernels::convolution::reduce_relu_score;
use super::kernels::pooling::max_pool2d;
use super::layers::{normalize_rgb, relu, resize_bilinear, BatchNormKind, Conv2d};
use super::Compute;
use crate::profile;

const MEAN: [f32; 3] = [0.430, 0.411, 0.296];
const STD: [f32; 3] = [0.213, 0.156, 0.143];

/// conv3x3 (no bias) + BatchNorm, folded.
fn conv_bn(vb: &VarBuilder, compute: Compute, conv: &str, bn: &str, c_in: usize, c_out: usize) -> Result<Conv2d> {
    Conv2d::with_batch_norm(vb.pp(conv), vb.pp(bn), compute, c_in, c_out, 3, 1, BatchNormKind::Affine)
}

/// Two conv-BN-ReLU; with `skip` (a 1x1 conv with bias) a residual block.
struct Block {
    first: Conv2d,
    second: Conv2d,
    skip: Option<Conv2d>,
    compute: Compute,
}

impl Block {
    fn new(vb: VarBuilder, compute: Compute, c_in: usize, c_out: usize, residual: bool) -> Result<Self> {
        let skip = if residual { Some(Conv2d::new(vb.pp("downsample"), compute, c_in, c_out, 1, 1, 0, true)?) } else { None };
        Ok(Self {
            first: conv_bn(&vb, compute, "conv1", "bn1", c_in, c_out)?,
            second: conv_bn(&vb, compute, "conv2", "bn2", c_out, c_out)?,
            skip,
            compute,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.first.forward_relu(x)?;
        match &self.skip {
            Some(skip) => relu(self.compute, &(self.second.forward(&y)? + skip.forward(x)?)?),
            None => self.second.forward_relu(&y),
        }
    }
}

pub struct LegacyKeypointBranch {
    blocks: [Block; 4],
    reducers: [Conv2d; 4],
    /// A 1x1 convolution over the four reduced maps, concatenated.
    head: Conv2d,
    compute: Compute,
}

impl LegacyKeypointBranch {
    pub fn new(vb: VarBuilder, compute: Compute, dims: &[usize; 4]) -> Result<Self> {
        let hidden = dims[3];
        let quarter = hidden / 4;
        let block = |i: usize, c_in: usize| Block::new(vb.pp(format!("block{}", i + 1)), compute, c_in, dims[i], i > 0);
        let reducer = |i: usize| Conv2d::new(vb.pp(format!("conv{}", i + 1)), compute, dims[i], quarter, 1, 1, 0, false);
        Ok(Self {
            blocks: [block(0, 3)?, block(1, dims[0])?, block(2, dims[1])?, block(3, dims[2])?],
            reducers: [reducer(0)?, reducer(1)?, reducer(2)?, reducer(3)?],
            head: Conv2d::new(vb.pp("convhead2.0"), compute, 4 * quarter, 1, 1, 1, 0, false)?,
            compute,
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<Tensor> {
        let x = normalize_rgb(image, MEAN, STD)?;
        let (h, w) = (x.dim(2)?, x.dim(3)?);
        let x1 = profile::stage("keypoint branch > block 1 (full size)", || self.blocks[0].forward(&x))?;
        let x2 = profile::stage("keypoint branch > block 2 (1/2)", || self.blocks[1].forward(&max_pool2d(self.compute, &x1, 2)?))?;
        let x3 = profile::stage("keypoint branch > blocks 3, 4", || self.blocks[2].forward(&max_pool2d(self.compute, &x2, 4)?))?;
        let x4 = profile::stage("keypoint branch > blocks 3, 4", || self.blocks[3].forward(&max_pool2d(self.compute, &x3, 4)?))?;
        // The reference upsamples each reduced map (16 channels) to full
        // resolution, concatenates them and applies the head. Upsampling and
        // the head are both linear, so each map's share of the head is taken
        // first, at its own resolution, and only that one channel upsampled:
        // the same sum without four full-resolution 16-channel maps.
        profile::stage("keypoint branch > head", || self.head_logits([x1, x2, x3, x4], (h, w)))
    }

    /// The head's logits at full resolution, map by map (see `forward`), through the sigmoid.
    fn head_logits(&self, maps: [Tensor; 4], (h, w): (usize, usize)) -> Result<Tensor> {
        let mut logits = Tensor::zeros((1, 1, h, w), maps[0].dtype(), maps[0].device())?;
        for (i, (x, reducer)) in maps.iter().zip(&self.reducers).enumerate() {
            // This map's slice of the head's weights, taken at every call so
            // that training updates reach it.
            let c = reducer.weight.dim(0)?;
            let head = self.head.weight.narrow(1, i * c, c)?.contiguous()?;
            let share = match reduce_relu_score(self.compute, x, &reducer.weight, &head)? {
                Some(share) => share,
                None => Conv2d { weight: head, ..self.head.clone() }.forward(&relu(self.compute, &reducer.forward(x)?)?)?,
            };
            let share = if share.dim(2)? == h { share } else { resize_bilinear(self.compute, &share, h, w, true)? };
            logits = (logits + share)?;
        }
        candle_nn::ops::sigmoid(&logits)
    }
}

pub struct SharedDescriptorKeypointBranch {
    blocks: Vec<Conv2d>,
    head: Conv2d,
    compute: Compute,
}

impl SharedDescriptorKeypointBranch {
    pub fn new(vb: VarBuilder, compute: Compute, input_dim: usize, upsample_dims: &[usize]) -> Result<Self> {
        let mut c_in = input_dim;
        let mut blocks = Vec::with_capacity(upsample_dims.len());
        for (i, &c) in upsample_dims.iter().enumerate() {
            let b = vb.pp(format!("blocks.{i}"));
            blocks.push(Conv2d::with_batch_norm(b.pp("0"), b.pp("1"), compute, c_in, c, 3, 1, BatchNormKind::Affine)?);
            c_in = c;
        }
        Ok(Self { blocks, head: Conv2d::new(vb.pp("score_head"), compute, c_in, 1, 1, 1, 0, true)?, compute })
    }

    /// From the descriptor map to an `(h, w)` score map.
    pub fn forward(&self, descriptor_map: &Tensor, (h, w): (usize, usize)) -> Result<Tensor> {
        let mut x = descriptor_map.clone();
        for conv in &self.blocks {
            x = conv.forward_relu(&x)?;
            x = resize_bilinear(self.compute, &x, x.dim(2)? * 2, x.dim(3)? * 2, false)?;
        }
        let x = self.head.forward(&x)?;
        let x = if (x.dim(2)?, x.dim(3)?) == (h, w) { x } else { resize_bilinear(self.compute, &x, h, w, false)? };
        candle_nn::ops::sigmoid(&x)
    }
}

/// Either keypoint branch.
pub enum KeypointBranch {
    Legacy(Box<LegacyKeypointBranch>),
    SharedDescriptor(SharedDescriptorKeypointBranch),
}

impl KeypointBranch {
    /// `vb` at `detector`.
    pub fn new(vb: VarBuilder, compute: Compute, arch: &KeypointArch) -> Result<Self> {
        Ok(match arch {
            KeypointArch::Legacy { block_dims } => KeypointBranch::Legacy(Box::new(LegacyKeypointBranch::new(vb, compute, block_dims)?)),
            KeypointArch::SharedDescriptor { input_dim, upsample_dims } => {
                KeypointBranch::SharedDescriptor(SharedDescriptorKeypointBranch::new(vb, compute, *input_dim, upsample_dims)?)
            }
        })
    }
}
