//! `rdd-colmap model-info`: what was loaded.
use std::process::ExitCode;

use rdd_colmap::model::architecture::{Architecture, BackboneArch, KeypointArch};
use rdd_colmap::model::load::BUILTIN_MODEL_NAME;

use super::weights::WeightsArgs;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    weights: WeightsArgs,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (model, report) = args.weights.load()?;
    match &args.weights.weights {
        Some(path) => println!("weights:         {}", path.display()),
        None => println!("weights:         {BUILTIN_MODEL_NAME}"),
    }
    print!("{}", describe(&model.arch));
    println!("parameters:      {} ({} tensors)", report.parameters, report.tensors);
    println!("config source:   {}", report.config_source);
    Ok(ExitCode::SUCCESS)
}

fn describe(a: &Architecture) -> String {
    let mut s = String::new();
    let backbone = match &a.backbone {
        BackboneArch::ConvNeXt { dims, depths } => format!("ConvNeXt, dims {dims:?}, depths {depths:?}"),
        BackboneArch::ResNet { depths, widths, outputs } => {
            format!("ResNet (Bottleneck, FrozenBatchNorm), blocks {depths:?}, widths {widths:?}, outputs {outputs:?}")
        }
    };
    s += &format!("backbone:        {backbone}\n");
    s += &format!("d_model:         {}\n", a.d_model);
    s += &format!("feature levels:  {} ({} from the backbone)\n", a.num_levels, a.backbone_levels);
    match &a.encoder {
        Some(e) => {
            s += &format!(
                "encoder:         {} deformable layers, {} heads, {} points, ffn {}, {:?}\n",
                e.layers, e.heads, e.points, e.ffn_dim, e.activation
            )
        }
        None => s += "encoder:         none (use_deformable_transformer: false)\n",
    }
    s += "heads:           descriptor map (stride 4), matchability\n";
    let detector = match &a.keypoint {
        KeypointArch::Legacy { block_dims } => format!("legacy, block dims {block_dims:?}"),
        KeypointArch::SharedDescriptor { input_dim, upsample_dims } => {
            format!("shared_descriptor, input {input_dim}, upsample dims {upsample_dims:?}")
        }
    };
    s += &format!("keypoint branch: {detector}\n");
    s += &format!("top_k:           {}, detection threshold {}\n", a.top_k, a.detection_threshold);
    s
}
