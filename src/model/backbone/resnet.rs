//! ResNet (torchvision's `resnet50` layout) with FrozenBatchNorm2d, as the
//! CVPR version of RDD: stem, then layer1-4 of Bottleneck blocks.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::model::layers::{BatchNormKind, Conv2d};
use crate::model::Compute;

/// The convolutions of a ResNet: `vb` and `compute` of the whole network.
struct Convolutions<'a> {
    vb: &'a VarBuilder<'a>,
    compute: Compute,
}

impl Convolutions<'_> {
    /// Conv (no bias) followed by FrozenBatchNorm, folded.
    fn conv_bn(&self, conv: &str, bn: &str, c_in: usize, c_out: usize, k: usize, stride: usize) -> Result<Conv2d> {
        Conv2d::with_batch_norm(self.vb.pp(conv), self.vb.pp(bn), self.compute, c_in, c_out, k, stride, BatchNormKind::Affine)
    }
}

/// 1x1 -> 3x3 (stride) -> 1x1, with a projected skip on the first block.
struct Bottleneck {
    reduce: Conv2d,
    spatial: Conv2d,
    expand: Conv2d,
    skip: Option<Conv2d>,
}

impl Bottleneck {
    fn new(convs: &Convolutions, c_in: usize, width: usize, c_out: usize, stride: usize) -> Result<Self> {
        let skip =
            if c_in != c_out || stride != 1 { Some(convs.conv_bn("downsample.0", "downsample.1", c_in, c_out, 1, stride)?) } else { None };
        Ok(Self {
            reduce: convs.conv_bn("conv1", "bn1", c_in, width, 1, 1)?,
            spatial: convs.conv_bn("conv2", "bn2", width, width, 3, stride)?,
            expand: convs.conv_bn("conv3", "bn3", width, c_out, 1, 1)?,
            skip,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.reduce.forward_relu(x)?;
        let y = self.spatial.forward_relu(&y)?;
        let y = self.expand.forward(&y)?;
        let identity = match &self.skip {
            Some(s) => s.forward(x)?,
            None => x.clone(),
        };
        (y + identity)?.relu()
    }
}

pub struct ResNet {
    stem: Conv2d,
    layers: Vec<Vec<Bottleneck>>,
}

impl ResNet {
    pub fn new(vb: VarBuilder, compute: Compute, depths: &[usize; 4], widths: &[usize; 4], outputs: &[usize; 4]) -> Result<Self> {
        let stem = Convolutions { vb: &vb, compute }.conv_bn("conv1", "bn1", 3, 64, 7, 2)?;
        let mut c_in = 64;
        let mut layers = Vec::with_capacity(4);
        for s in 0..4 {
            let stride = if s == 0 { 1 } else { 2 };
            let blocks = (0..depths[s])
                .map(|b| {
                    let vb = vb.pp(format!("layer{}.{b}", s + 1));
                    let block =
                        Bottleneck::new(&Convolutions { vb: &vb, compute }, c_in, widths[s], outputs[s], if b == 0 { stride } else { 1 });
                    c_in = outputs[s];
                    block
                })
                .collect::<Result<_>>()?;
            layers.push(blocks);
        }
        Ok(Self { stem, layers })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let x = self.stem.forward_relu(x)?;
        // Max-pool 3x3/2 with padding 1: after the ReLU every value is >= 0,
        // so zero padding gives the same maxima as PyTorch's -inf padding.
        let mut feat = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?.max_pool2d_with_stride(3, 2)?;
        let mut outs = Vec::with_capacity(4);
        for blocks in &self.layers {
            for block in blocks {
                feat = block.forward(&feat)?;
            }
            outs.push(feat.clone());
        }
        Ok(outs)
    }
}
