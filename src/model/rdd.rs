//! The whole network: descriptor branch + keypoint branch, built from a
//! checkpoint (strictly: every tensor used, every parameter found) or from
//! any `VarBuilder` (random weights, training).
use candle_core::{Device, Result as CResult, Tensor};
use candle_nn::VarBuilder;

use super::architecture::Architecture;
use super::config::ConfigSource;
use super::descriptor_branch::{DescriptorBranch, DescriptorOutput};
use super::keypoint_branch::KeypointBranch;
use super::Compute;
use crate::profile;

/// All dense outputs for one (multiple-of-32) image.
pub struct RddMaps {
    pub descriptor: DescriptorOutput,
    /// `[1, 1, H, W]` keypoint score map.
    pub scoremap: Tensor,
}

pub struct Rdd {
    pub arch: Architecture,
    descriptor: DescriptorBranch,
    keypoint: KeypointBranch,
    device: Device,
    compute: Compute,
}

/// What `Rdd::load` found, for `model-info`.
#[derive(Debug, Clone)]
pub struct LoadReport {
    pub config_source: ConfigSource,
    pub parameters: usize,
    pub tensors: usize,
}

impl Rdd {
    /// Build with weights from `vb` (names as the reference's state_dict),
    /// computing as `compute` says.
    pub fn new(vb: &VarBuilder, arch: Architecture, compute: Compute) -> CResult<Self> {
        let descriptor = DescriptorBranch::new(vb, compute, &arch)?;
        let keypoint = KeypointBranch::new(vb.pp("detector"), compute, &arch.keypoint)?;
        Ok(Self { arch, descriptor, keypoint, device: vb.device().clone(), compute })
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Keypoints kept an image: `requested`, else the model's own (its
    /// config's `top_k`, as the reference's extract keeps).
    pub fn keypoints(&self, requested: Option<usize>) -> usize {
        requested.unwrap_or(self.arch.top_k)
    }

    pub fn compute(&self) -> Compute {
        self.compute
    }

    /// The descriptor branch alone (descriptor map and matchability): what
    /// stage-1 training supervises, without the cost of the score map.
    pub fn forward_descriptor(&self, image: &Tensor) -> CResult<DescriptorOutput> {
        self.descriptor.forward(image)
    }

    /// The score map from a keypoint branch with a CNN of its own
    /// (`legacy`), before the descriptor branch runs; `None` for a branch
    /// that reads the descriptor map.
    pub fn own_score_map(&self, image: &Tensor) -> CResult<Option<Tensor>> {
        match &self.keypoint {
            KeypointBranch::Legacy(branch) => profile::stage("keypoint branch", || branch.forward(image)).map(Some),
            KeypointBranch::SharedDescriptor(_) => Ok(None),
        }
    }

    /// The descriptor map alone, exact at the cells that `read(h, w)`
    /// marks ([`DescriptorBranch::descriptor_map_at`]).
    pub fn descriptor_map_at(&self, image: &Tensor, read: &dyn Fn(usize, usize) -> Vec<bool>) -> CResult<Tensor> {
        self.descriptor.descriptor_map_at(image, read)
    }

    /// Dense maps of an RGB image in [0, 1], `[1, 3, H, W]`, H and W multiples of 32.
    pub fn forward(&self, image: &Tensor) -> CResult<RddMaps> {
        let (h, w) = (image.dim(2)?, image.dim(3)?);
        match &self.keypoint {
            KeypointBranch::Legacy(branch) => {
                let scoremap = profile::stage("keypoint branch", || branch.forward(image))?;
                Ok(RddMaps { descriptor: self.descriptor.forward(image)?, scoremap })
            }
            KeypointBranch::SharedDescriptor(branch) => {
                let descriptor = self.descriptor.forward(image)?;
                let scoremap = profile::stage("keypoint branch", || branch.forward(&descriptor.descriptor_map, (h, w)))?;
                Ok(RddMaps { descriptor, scoremap })
            }
        }
    }
}
