//! The descriptor branch's backbone: four feature maps at strides 4, 8, 16
//! and 32, from ImageNet-normalised RGB.
pub mod convnext;
pub mod resnet;

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use super::architecture::{BackboneArch, CONVNEXT_PREFIX, RESNET_PREFIX};
use super::layers::normalize_rgb;
use super::Compute;

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

pub enum Backbone {
    ConvNeXt(convnext::ConvNeXt),
    ResNet(resnet::ResNet),
}

impl Backbone {
    /// `vb` is the model's root; the backbone's tensors live under the
    /// reference's `descriptor.backbone.0.encoder` names.
    pub fn new(vb: &VarBuilder, compute: Compute, arch: &BackboneArch) -> Result<Self> {
        Ok(match arch {
            BackboneArch::ConvNeXt { dims, depths } => {
                Backbone::ConvNeXt(convnext::ConvNeXt::new(vb.pp(CONVNEXT_PREFIX), compute, dims, depths)?)
            }
            BackboneArch::ResNet { depths, widths, outputs } => {
                Backbone::ResNet(resnet::ResNet::new(vb.pp(RESNET_PREFIX), compute, depths, widths, outputs)?)
            }
        })
    }

    /// The four stage outputs for an RGB image in [0, 1] (`[1, 3, H, W]`).
    pub fn forward(&self, image: &Tensor) -> Result<Vec<Tensor>> {
        let x = normalize_rgb(image, IMAGENET_MEAN, IMAGENET_STD)?;
        match self {
            Backbone::ConvNeXt(m) => m.forward(&x),
            Backbone::ResNet(m) => m.forward(&x),
        }
    }
}
