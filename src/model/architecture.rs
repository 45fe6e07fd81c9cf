//! The sizes of one RDD network, read from a checkpoint's tensor shapes.
//!
//! The reference builds its modules from the config and the backbone's name;
//! we read every size a tensor can tell from the shapes (the fixtures'
//! `convnext_tiny` is not the real one), and take from the config only what
//! shapes cannot tell: heads, sampling points, activation, top-k, threshold.
use std::collections::BTreeMap;

use candle_core::Tensor;

use super::config::{Activation, DetectorType, RddConfig, ResolvedConfig};
use crate::error::{Error, Result};

pub const CONVNEXT_PREFIX: &str = "descriptor.backbone.0.encoder.model";
pub const RESNET_PREFIX: &str = "descriptor.backbone.0.encoder.body";

const CONVNEXT_FAMILY: &str = "ConvNeXt";
const RESNET_FAMILY: &str = "ResNet (Bottleneck, FrozenBatchNorm)";

/// Backbone family and sizes.
#[derive(Debug, Clone, PartialEq)]
pub enum BackboneArch {
    /// ConvNeXt: stage widths and block counts.
    ConvNeXt { dims: [usize; 4], depths: [usize; 4] },
    /// ResNet with Bottleneck blocks: block counts, inner widths, stage outputs.
    ResNet { depths: [usize; 4], widths: [usize; 4], outputs: [usize; 4] },
}

impl BackboneArch {
    /// Channels of the four stage outputs (strides 4, 8, 16, 32).
    pub fn channels(&self) -> [usize; 4] {
        match self {
            BackboneArch::ConvNeXt { dims, .. } => *dims,
            BackboneArch::ResNet { outputs, .. } => *outputs,
        }
    }

    pub fn family(&self) -> &'static str {
        match self {
            BackboneArch::ConvNeXt { .. } => CONVNEXT_FAMILY,
            BackboneArch::ResNet { .. } => RESNET_FAMILY,
        }
    }
}

/// Keypoint branch type and sizes.
#[derive(Debug, Clone, PartialEq)]
pub enum KeypointArch {
    /// The small full-resolution CNN of the paper (`legacy`).
    Legacy { block_dims: [usize; 4] },
    /// Upsampling head on the descriptor map (`shared_descriptor`).
    SharedDescriptor { input_dim: usize, upsample_dims: Vec<usize> },
}

/// Everything needed to build the network.
#[derive(Debug, Clone, PartialEq)]
pub struct Architecture {
    pub backbone: BackboneArch,
    /// Backbone stages fed to the encoder (the first stages are dropped when
    /// fewer levels are used, as the reference's ResNet extractor does).
    pub backbone_levels: usize,
    pub d_model: usize,
    pub num_levels: usize,
    /// `None` for the variant without the deformable transformer.
    pub encoder: Option<EncoderArch>,
    pub keypoint: KeypointArch,
    pub top_k: usize,
    pub detection_threshold: f64,
}

/// The deformable encoder's sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderArch {
    pub layers: usize,
    pub heads: usize,
    pub points: usize,
    pub ffn_dim: usize,
    pub activation: Activation,
}

impl Architecture {
    /// Read the sizes off the tensors; check them against what the config states.
    pub fn infer(tensors: &BTreeMap<String, Tensor>, resolved: &ResolvedConfig) -> Result<Self> {
        let shapes = Shapes(tensors);
        let cfg = &resolved.config;
        let backbone = infer_backbone(&shapes)?;
        let num_levels = shapes.count("descriptor.input_proj");
        let d_model = shapes.dim("descriptor.input_proj.0.0.weight", 0)?;
        let encoder = infer_encoder(&shapes, cfg)?;
        let keypoint = infer_keypoint(&shapes)?;
        let arch = Architecture {
            backbone_levels: backbone_levels(&backbone, num_levels),
            backbone,
            d_model,
            num_levels,
            encoder,
            keypoint,
            top_k: cfg.top_k,
            detection_threshold: cfg.detection_thr,
        };
        arch.check_against(resolved)?;
        check_heads_and_points(&shapes, &arch)?;
        Ok(arch)
    }

    /// The sizes a config names (real ConvNeXt / ResNet-50 widths), for
    /// building a network without a checkpoint (random weights, training).
    pub fn from_config(cfg: &RddConfig) -> Result<Self> {
        let d = &cfg.descriptor;
        let backbone = named_backbone(&d.backbone)?;
        let keypoint = match cfg.detector.kind {
            DetectorType::Legacy => KeypointArch::Legacy { block_dims: four(&cfg.detector.block_dims, "detector.block_dims")? },
            DetectorType::SharedDescriptor => {
                KeypointArch::SharedDescriptor { input_dim: d.d_model, upsample_dims: cfg.detector.upsample_dims.clone() }
            }
        };
        let encoder = d.use_deformable_transformer.then_some(EncoderArch {
            layers: d.num_encoder_layers,
            heads: d.nheads,
            points: d.enc_n_points,
            ffn_dim: d.dim_feedforward,
            activation: d.activation,
        });
        Ok(Architecture {
            backbone_levels: backbone_levels(&backbone, d.num_feature_levels),
            backbone,
            d_model: d.d_model,
            num_levels: d.num_feature_levels,
            encoder,
            keypoint,
            top_k: cfg.top_k,
            detection_threshold: cfg.detection_thr,
        })
    }

    /// A value the config states explicitly must agree with the tensors.
    fn check_against(&self, resolved: &ResolvedConfig) -> Result<()> {
        let d = &resolved.config.descriptor;
        let det = &resolved.config.detector;
        let mut checks: Vec<(&str, String, String)> = vec![
            ("descriptor.d_model", d.d_model.to_string(), self.d_model.to_string()),
            ("descriptor.num_feature_levels", d.num_feature_levels.to_string(), self.num_levels.to_string()),
            ("descriptor.use_deformable_transformer", d.use_deformable_transformer.to_string(), self.encoder.is_some().to_string()),
            ("detector.type", format!("{:?}", det.kind), format!("{:?}", self.detector_type())),
        ];
        if let Some(enc) = &self.encoder {
            checks.push(("descriptor.num_encoder_layers", d.num_encoder_layers.to_string(), enc.layers.to_string()));
            checks.push(("descriptor.dim_feedforward", d.dim_feedforward.to_string(), enc.ffn_dim.to_string()));
        }
        match &self.keypoint {
            KeypointArch::Legacy { block_dims } => {
                checks.push(("detector.block_dims", format!("{:?}", det.block_dims), format!("{block_dims:?}")))
            }
            KeypointArch::SharedDescriptor { input_dim, upsample_dims } => {
                checks.push(("detector.upsample_dims", format!("{:?}", det.upsample_dims), format!("{upsample_dims:?}")));
                checks.push(("detector.input_dim", det.input_dim.to_string(), input_dim.to_string()));
            }
        }
        let family = backbone_family_of_name(&d.backbone);
        checks.push(("descriptor.backbone", family.to_string(), self.backbone.family().to_string()));
        for (key, stated, found) in checks {
            if resolved.is_explicit(key) && stated != found {
                return Err(Error::Config(format!("{}: `{key}` is {stated} but the checkpoint's tensors say {found}", resolved.source)));
            }
        }
        Ok(())
    }

    pub fn detector_type(&self) -> DetectorType {
        match self.keypoint {
            KeypointArch::Legacy { .. } => DetectorType::Legacy,
            KeypointArch::SharedDescriptor { .. } => DetectorType::SharedDescriptor,
        }
    }

    /// Stride of the descriptor map (the first level's stride).
    pub fn descriptor_stride(&self) -> usize {
        4 << (4 - self.backbone_levels)
    }
}

/// How many backbone stages the encoder sees: ConvNeXt always gives its four;
/// the reference's ResNet extractor returns layer1-4, layer2-4 or layer4 alone.
fn backbone_levels(backbone: &BackboneArch, num_levels: usize) -> usize {
    match backbone {
        BackboneArch::ConvNeXt { .. } => 4,
        BackboneArch::ResNet { .. } => match num_levels {
            n if n >= 5 => 4,
            4 => 3,
            _ => 1,
        },
    }
}

fn backbone_family_of_name(name: &str) -> &'static str {
    if name.to_lowercase().starts_with("resnet") {
        RESNET_FAMILY
    } else {
        CONVNEXT_FAMILY
    }
}

/// Real sizes of the backbones the reference can build, by name.
fn named_backbone(name: &str) -> Result<BackboneArch> {
    let canonical = name.to_lowercase().replace('-', "_");
    let convnext = |dims: [usize; 4], depths: [usize; 4]| Ok(BackboneArch::ConvNeXt { dims, depths });
    match canonical.as_str() {
        "convnext_tiny" => convnext([96, 192, 384, 768], [3, 3, 9, 3]),
        "convnext_small" => convnext([96, 192, 384, 768], [3, 3, 27, 3]),
        "convnext_base" => convnext([128, 256, 512, 1024], [3, 3, 27, 3]),
        "convnext_large" => convnext([192, 384, 768, 1536], [3, 3, 27, 3]),
        "convnext_xlarge" => convnext([256, 512, 1024, 2048], [3, 3, 27, 3]),
        "resnet50" | "resnet_50" => {
            Ok(BackboneArch::ResNet { depths: [3, 4, 6, 3], widths: [64, 128, 256, 512], outputs: [256, 512, 1024, 2048] })
        }
        _ => Err(Error::Config(format!("unsupported backbone `{name}`"))),
    }
}

fn four(v: &[usize], key: &str) -> Result<[usize; 4]> {
    v.try_into().map_err(|_| Error::Config(format!("`{key}` must have 4 entries, has {}", v.len())))
}

fn infer_backbone(shapes: &Shapes) -> Result<BackboneArch> {
    let mut dims = [0; 4];
    let mut depths = [0; 4];
    if shapes.has_prefix(CONVNEXT_PREFIX) {
        for s in 0..4 {
            depths[s] = shapes.count(&format!("{CONVNEXT_PREFIX}.stages.{s}"));
            dims[s] = shapes.dim(&format!("{CONVNEXT_PREFIX}.stages.{s}.0.dwconv.weight"), 0)?;
        }
        return Ok(BackboneArch::ConvNeXt { dims, depths });
    }
    if shapes.has_prefix(RESNET_PREFIX) {
        let mut widths = [0; 4];
        for s in 0..4 {
            let layer = format!("{RESNET_PREFIX}.layer{}", s + 1);
            depths[s] = shapes.count(&layer);
            widths[s] = shapes.dim(&format!("{layer}.0.conv1.weight"), 0)?;
            dims[s] = shapes.dim(&format!("{layer}.0.conv3.weight"), 0)?;
        }
        return Ok(BackboneArch::ResNet { depths, widths, outputs: dims });
    }
    Err(Error::Config(format!("no backbone tensors (neither `{CONVNEXT_PREFIX}.*` nor `{RESNET_PREFIX}.*`): not an RDD checkpoint?")))
}

/// Heads and points cannot be read from shapes, only checked against them.
fn check_heads_and_points(shapes: &Shapes, arch: &Architecture) -> Result<()> {
    let Some(enc) = &arch.encoder else { return Ok(()) };
    let (heads, points, levels) = (enc.heads, enc.points, arch.num_levels);
    let offsets = "descriptor.transformer.encoder.layers.0.self_attn.sampling_offsets.weight";
    let rows = shapes.dim(offsets, 0)?;
    if rows != heads * levels * points * 2 || !arch.d_model.is_multiple_of(heads) {
        return Err(Error::Config(format!(
            "tensor `{offsets}` has {rows} rows, which {heads} heads x {levels} levels x {points} points x 2 \
             (from the config) do not give: give the checkpoint's model config"
        )));
    }
    Ok(())
}

fn infer_encoder(shapes: &Shapes, cfg: &RddConfig) -> Result<Option<EncoderArch>> {
    let prefix = "descriptor.transformer.encoder.layers";
    let layers = shapes.count(prefix);
    if layers == 0 {
        return Ok(None);
    }
    let d = &cfg.descriptor;
    Ok(Some(EncoderArch {
        layers,
        heads: d.nheads,
        points: d.enc_n_points,
        ffn_dim: shapes.dim(&format!("{prefix}.0.linear1.weight"), 0)?,
        activation: d.activation,
    }))
}

fn infer_keypoint(shapes: &Shapes) -> Result<KeypointArch> {
    if shapes.has_prefix("detector.block1") {
        let mut block_dims = [0; 4];
        block_dims[0] = shapes.dim("detector.block1.conv1.weight", 0)?;
        for (i, dim) in block_dims.iter_mut().enumerate().skip(1) {
            *dim = shapes.dim(&format!("detector.block{}.conv1.weight", i + 1), 0)?;
        }
        return Ok(KeypointArch::Legacy { block_dims });
    }
    let blocks = shapes.count("detector.blocks");
    if blocks > 0 {
        let upsample_dims = (0..blocks).map(|i| shapes.dim(&format!("detector.blocks.{i}.0.weight"), 0)).collect::<Result<Vec<_>>>()?;
        let input_dim = shapes.dim("detector.blocks.0.0.weight", 1)?;
        return Ok(KeypointArch::SharedDescriptor { input_dim, upsample_dims });
    }
    Err(Error::Config("no keypoint branch tensors (`detector.block1.*` or `detector.blocks.*`)".into()))
}

/// Name-and-shape queries over a state_dict.
struct Shapes<'a>(&'a BTreeMap<String, Tensor>);

impl Shapes<'_> {
    fn dim(&self, name: &str, axis: usize) -> Result<usize> {
        let t = self.0.get(name).ok_or_else(|| Error::Tensor { name: name.into(), reason: "missing from the checkpoint".into() })?;
        t.dims().get(axis).copied().ok_or_else(|| Error::Tensor {
            name: name.into(),
            reason: format!("has shape {:?}, expected at least {} dimensions", t.dims(), axis + 1),
        })
    }

    fn has_prefix(&self, prefix: &str) -> bool {
        let dotted = format!("{prefix}.");
        self.0.keys().any(|k| k.starts_with(&dotted))
    }

    /// Number of consecutive indices `prefix.0`, `prefix.1`, ... present.
    fn count(&self, prefix: &str) -> usize {
        (0..).take_while(|i| self.has_prefix(&format!("{prefix}.{i}"))).count()
    }
}
