//! `rdd-colmap features`: RDD features of one image as safetensors, the
//! interchange and debugging door for using RDD outside COLMAP.
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use candle_core::{Device, Tensor};
use rdd_colmap::images::{load_image, NetworkImage};
use rdd_colmap::model::{ExtractOptions, PointFeatures};
use rdd_colmap::profile;

use super::weights::WeightsArgs;

#[derive(clap::Args)]
pub struct Args {
    /// The image (any format the `image` crate decodes).
    image: PathBuf,
    #[command(flatten)]
    weights: WeightsArgs,
    /// Keypoints to keep (default: the model config's top_k).
    #[arg(long)]
    max_keypoints: Option<usize>,
    /// Downscale images whose longer side exceeds this (area filter); 0 = no limit.
    #[arg(long, default_value_t = 1024)]
    max_image_size: usize,
    /// Also extract RDD* dense features: the N most matchable cells.
    #[arg(long, value_name = "N")]
    dense: Option<usize>,
    /// Output file (.safetensors).
    #[arg(long, short)]
    output: PathBuf,
    /// Print a wall-time breakdown of the extraction stages to stderr.
    #[arg(long)]
    profile: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.profile {
        profile::enable();
    }
    let start = Instant::now();
    let (model, _) = profile::stage("load model", || args.weights.load())?;
    let image = profile::stage("decode image", || load_image(&args.image, args.max_image_size, &Device::Cpu))?;
    let options = ExtractOptions { dense: args.dense, ..ExtractOptions::new(model.keypoints(args.max_keypoints)) };
    let features = model.features(&image.tensor, &options).with_context(|| format!("extracting {}", args.image.display()))?;

    let mut out = HashMap::new();
    insert_points(&mut out, "", &features.sparse, &image)?;
    if let Some(dense) = &features.dense {
        insert_points(&mut out, "_dense", dense, &image)?;
    }
    let (w, h) = image.original_size;
    out.insert("image_size".to_string(), Tensor::new(&[w as i64, h as i64], &Device::Cpu)?);
    candle_core::safetensors::save(&out, &args.output).with_context(|| format!("writing {}", args.output.display()))?;
    eprintln!(
        "{}: {} keypoints{}, {}-d descriptors -> {} ({:.2} s)",
        args.image.display(),
        features.sparse.len(),
        features.dense.as_ref().map(|d| format!(" + {} dense", d.len())).unwrap_or_default(),
        features.sparse.dim,
        args.output.display(),
        start.elapsed().as_secs_f64()
    );
    if args.profile {
        for (stage, t) in profile::totals() {
            eprintln!("  {stage:<40} {:>8.3} s", t.as_secs_f64());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `keypoints{suffix}` (in the file's pixels), `scores{suffix}`, `descriptors{suffix}`.
fn insert_points(out: &mut HashMap<String, Tensor>, suffix: &str, p: &PointFeatures, image: &NetworkImage) -> anyhow::Result<()> {
    let n = p.len();
    let kps: Vec<f32> = p.keypoints.iter().flat_map(|&k| image.to_original(k)).collect();
    out.insert(format!("keypoints{suffix}"), Tensor::from_vec(kps, (n, 2), &Device::Cpu)?);
    out.insert(format!("scores{suffix}"), Tensor::from_vec(p.scores.clone(), n, &Device::Cpu)?);
    out.insert(format!("descriptors{suffix}"), Tensor::from_vec(p.descriptors.clone(), (n, p.dim), &Device::Cpu)?);
    Ok(())
}
