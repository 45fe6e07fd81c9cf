//! The descriptor branch (the paper's Fig. 2, top): backbone -> input
//! projections (+ an extra stride-2 level) -> deformable encoder -> the
//! levels upsampled and summed into the 1/4-resolution descriptor map, and
//! the matchability head on it.
use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::architecture::Architecture;
use super::backbone::Backbone;
use super::encoder::DeformableEncoder;
use super::kernels::elementwise::add;
use super::kernels::resize::linear_taps;
use super::layers::{resize_bilinear, BatchNormKind, Conv2d, GroupNorm};
use super::position_encoding::sine_position_encoding;
use super::Compute;
use crate::profile;

/// Dense outputs of the descriptor branch for one image.
pub struct DescriptorOutput {
    /// The four backbone maps (strides 4, 8, 16, 32).
    pub backbone: Vec<Tensor>,
    /// Position encodings of the levels (before the level embedding).
    pub positions: Vec<Tensor>,
    /// `[1, d, H/4, W/4]`, before L2 normalisation.
    pub descriptor_map: Tensor,
    /// `[1, 1, H/4, W/4]`, in (0, 1).
    pub matchability: Tensor,
}

/// Conv + GroupNorm(32) bringing one level to `d_model` channels.
struct InputProjection {
    conv: Conv2d,
    norm: GroupNorm,
}

impl InputProjection {
    fn new(vb: VarBuilder, compute: Compute, c_in: usize, d: usize, k: usize, stride: usize) -> Result<Self> {
        Ok(Self {
            conv: Conv2d::new(vb.pp("0"), compute, c_in, d, k, stride, k / 2, true)?,
            norm: GroupNorm::new(vb.pp("1"), compute, 32, d)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.norm.forward(&self.conv.forward(x)?)
    }
}

/// Conv1x1 (no bias) -> BatchNorm (affine=False) -> ReLU; conv and norm folded.
struct BasicLayer {
    conv: Conv2d,
}

impl BasicLayer {
    fn new(vb: VarBuilder, compute: Compute, c_in: usize, c_out: usize) -> Result<Self> {
        let conv = Conv2d::with_batch_norm(vb.pp("layer.0"), vb.pp("layer.1"), compute, c_in, c_out, 1, 1, BatchNormKind::NotAffine)?;
        Ok(Self { conv })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.conv.forward_relu(x)
    }
}

/// Matchability: two BasicLayers (d -> max(d/2, 64) -> max(d/4, 32)), conv1x1, sigmoid.
struct MatchabilityHead {
    hidden: BasicLayer,
    low: BasicLayer,
    out: Conv2d,
}

impl MatchabilityHead {
    fn new(vb: VarBuilder, compute: Compute, d: usize) -> Result<Self> {
        let hidden = (d / 2).max(64);
        let low = (hidden / 2).max(32);
        Ok(Self {
            hidden: BasicLayer::new(vb.pp("0"), compute, d, hidden)?,
            low: BasicLayer::new(vb.pp("1"), compute, hidden, low)?,
            out: Conv2d::new(vb.pp("2"), compute, low, 1, 1, 1, 0, true)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        candle_nn::ops::sigmoid(&self.out.forward(&self.low.forward(&self.hidden.forward(x)?)?)?)
    }
}

pub struct DescriptorBranch {
    backbone: Backbone,
    backbone_levels: usize,
    projections: Vec<InputProjection>,
    encoder: Option<DeformableEncoder>,
    matchability: MatchabilityHead,
    d_model: usize,
    compute: Compute,
}

impl DescriptorBranch {
    /// `vb` is the model's root.
    pub fn new(vb: &VarBuilder, compute: Compute, arch: &Architecture) -> Result<Self> {
        let d = arch.d_model;
        let channels = arch.backbone.channels();
        let used = &channels[4 - arch.backbone_levels..];
        let proj_vb = vb.pp("descriptor.input_proj");
        let mut projections = Vec::with_capacity(arch.num_levels);
        for (l, &c) in used.iter().enumerate() {
            projections.push(InputProjection::new(proj_vb.pp(l), compute, c, d, 1, 1)?);
        }
        for l in used.len()..arch.num_levels {
            // The first extra level reads the last backbone map, later ones the previous level.
            let c_in = if l == used.len() { channels[3] } else { d };
            projections.push(InputProjection::new(proj_vb.pp(l), compute, c_in, d, 3, 2)?);
        }
        let encoder = match &arch.encoder {
            Some(e) => Some(DeformableEncoder::new(vb.pp("descriptor.transformer"), compute, e, d, arch.num_levels)?),
            None => None,
        };
        Ok(Self {
            backbone: Backbone::new(vb, compute, &arch.backbone)?,
            backbone_levels: arch.backbone_levels,
            projections,
            encoder,
            matchability: MatchabilityHead::new(vb.pp("descriptor.matchibility_head"), compute, d)?,
            d_model: d,
            compute,
        })
    }

    pub fn forward(&self, image: &Tensor) -> Result<DescriptorOutput> {
        let backbone = profile::stage("backbone", || self.backbone.forward(image))?;
        profile::stage("encoder, descriptor map, matchability", || {
            let (positions, encoded) = self.encode(&backbone, None)?;
            let descriptor_map = profile::stage("descriptor map", || upsample_and_sum(self.compute, &encoded))?;
            let matchability = profile::stage("matchability", || self.matchability.forward(&descriptor_map))?;
            Ok(DescriptorOutput { backbone, positions, descriptor_map, matchability })
        })
    }

    /// The descriptor map alone, exact at the cells that `read(h, w)` marks
    /// (a mask of the `h x w` map) and meaningless elsewhere: the last
    /// encoder layer computes only the tokens that the marked cells are
    /// summed from. Sparse features read 1/4 to 1/2 of the cells at 1024 px
    /// (4096 keypoints' bicubic taps), so much of the last layer's attention
    /// and feed-forward need not run.
    pub fn descriptor_map_at(&self, image: &Tensor, read: &dyn Fn(usize, usize) -> Vec<bool>) -> Result<Tensor> {
        let backbone = profile::stage("backbone", || self.backbone.forward(image))?;
        profile::stage("encoder, descriptor map", || {
            let (_, encoded) = self.encode(&backbone, Some(read))?;
            profile::stage("descriptor map", || upsample_and_sum(self.compute, &encoded))
        })
    }

    /// The position encodings and the encoded levels; with `read`, the last
    /// layer only at the tokens that the cells it marks are summed from.
    fn encode(&self, backbone: &[Tensor], read: Option<&dyn Fn(usize, usize) -> Vec<bool>>) -> Result<(Vec<Tensor>, Vec<Tensor>)> {
        let levels = profile::stage("input projections", || self.project(&backbone[4 - self.backbone_levels..]))?;
        let Some(encoder) = &self.encoder else { return Ok((Vec::new(), levels)) };
        let shapes = levels.iter().map(|s| Ok((s.dim(2)?, s.dim(3)?))).collect::<Result<Vec<_>>>()?;
        let positions = levels
            .iter()
            .zip(&shapes)
            .map(|(s, &(h, w))| sine_position_encoding(self.d_model, h, w, s.device()))
            .collect::<Result<Vec<_>>>()?;
        let only = read.map(|read| tokens_summed_into(&shapes, &read(shapes[0].0, shapes[0].1)));
        let encoded = encoder.forward(levels, &positions, only.as_deref())?;
        Ok((positions, encoded))
    }

    fn project(&self, maps: &[Tensor]) -> Result<Vec<Tensor>> {
        let last_map = maps.last().expect("at least one backbone level");
        let mut levels: Vec<Tensor> = Vec::with_capacity(self.projections.len());
        for (l, proj) in self.projections.iter().enumerate() {
            let input = match (maps.get(l), levels.last()) {
                (Some(map), _) => map,
                (None, Some(prev)) if l > maps.len() => prev,
                _ => last_map,
            };
            levels.push(proj.forward(input)?);
        }
        Ok(levels)
    }
}

/// The tokens (of all levels, in order, ascending) that [`upsample_and_sum`]
/// reads for the level-0 cells that `cells` marks: the cells themselves,
/// and on every coarser level the bilinear taps of those cells.
fn tokens_summed_into(shapes: &[(usize, usize)], cells: &[bool]) -> Vec<usize> {
    let (h0, w0) = shapes[0];
    assert_eq!(cells.len(), h0 * w0, "a mask of the descriptor map's cells");
    let marked: Vec<usize> = (0..cells.len()).filter(|&i| cells[i]).collect();
    let mut tokens = marked.clone();
    let mut start = h0 * w0;
    for &(h, w) in &shapes[1..] {
        let (rows, cols) = (linear_taps(h, h0, false), linear_taps(w, w0, false));
        let mut read = vec![false; h * w];
        for &i in &marked {
            let (r, c) = (rows[i / w0], cols[i % w0]);
            for y in [r.first, r.second] {
                read[y * w + c.first] = true;
                read[y * w + c.second] = true;
            }
        }
        tokens.extend((0..h * w).filter(|&t| read[t]).map(|t| start + t));
        start += h * w;
    }
    tokens
}

/// Every level upsampled bilinearly (align_corners=False) to level 0's size, summed.
fn upsample_and_sum(compute: Compute, levels: &[Tensor]) -> Result<Tensor> {
    let (h, w) = (levels[0].dim(2)?, levels[0].dim(3)?);
    let mut sum = levels[0].clone();
    for level in &levels[1..] {
        sum = add(compute, &sum, &resize_bilinear(compute, level, h, w, false)?)?;
    }
    Ok(sum)
}
