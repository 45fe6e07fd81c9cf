//! `rdd-colmap demo`: the whole pipeline on rendered views of a synthetic
//! scene (the library's [`rdd_colmap::demo`]), with no files needed:
//! render -> extract -> match (exhaustive, verified) -> COLMAP's mapper.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use rdd_colmap::colmap::CameraSharing;
use rdd_colmap::demo::mapper::{self, Model};
use rdd_colmap::demo::{image_folder, write_views, DemoError, ViewOptions};
use rdd_colmap::extract::{self as batch, BatchOptions};
use rdd_colmap::match_pipeline::{match_database, MatchOptions};
use rdd_colmap::model::Rdd;
use rdd_colmap::pairs::PairStrategy;

use super::weights::WeightsArgs;

const EXIT_CODES: &str = "\
Writes into DIR: images/ (the rendered views), cameras.txt (their ground-truth cameras),
database.db (RDD features, matches, two-view geometries) and, with COLMAP, sparse/ and mapper.log.

Exit codes:
  0  the pipeline ran; with `colmap` on PATH, the mapper built at least one model
     (without it, the mapper command to run is printed)
  1  error: output folder not empty, no or bad weights, extraction, matching or the mapper failed,
     or the mapper built no model
  2  bad command line";

#[derive(clap::Args)]
#[command(after_help = EXIT_CODES)]
pub struct Args {
    /// Folder to write into (created; it must be new or empty).
    #[arg(long, value_name = "DIR")]
    output: PathBuf,
    /// Views to render, on an arc around the scene about 10 degrees apart.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u32).range(2..))]
    views: u32,
    /// Image width in pixels (the height is 3/4 of it).
    #[arg(long, value_name = "PX", default_value_t = 640, value_parser = clap::value_parser!(u32).range(64..))]
    size: u32,
    /// Seed of the cameras' jitter.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    weights: WeightsArgs,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let out = &args.output;
    let (model, _) = args.weights.load()?;
    render(&args)?;
    extract(&model, &args)?;
    matching(out)?;
    let Some(colmap) = mapper::find_colmap() else {
        println!("COLMAP was not found on PATH; to reconstruct, run:\n  {}", mapper::command_line(Path::new("colmap"), out));
        return Ok(ExitCode::SUCCESS);
    };
    reconstruct(&colmap, out, args.views)?;
    Ok(ExitCode::SUCCESS)
}

/// The library's error, with a refused option named by its flag.
fn in_flag_spelling(e: DemoError) -> anyhow::Error {
    match e {
        DemoError::InvalidOption { option, reason } => {
            let flag = match option {
                "views" => "--views",
                "width" => "--size",
                other => other,
            };
            anyhow::anyhow!("invalid option {flag}: {reason}")
        }
        other => anyhow::Error::new(other),
    }
}

fn render(args: &Args) -> anyhow::Result<()> {
    let start = Instant::now();
    let options = ViewOptions { views: args.views as usize, width: args.size as usize, seed: args.seed };
    let views = write_views(&args.output, &options).map_err(in_flag_spelling).context("rendering the demo scene")?;
    let camera = &views[0].camera;
    println!(
        "rendered {} views of {} x {} px into {} (ground-truth cameras in {}) in {:.1} s",
        views.len(),
        camera.width,
        camera.height,
        image_folder(&args.output).display(),
        args.output.join("cameras.txt").display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `rdd-colmap extract` with its defaults, the views sharing one camera.
fn extract(model: &Rdd, args: &Args) -> anyhow::Result<()> {
    let path = mapper::database_path(&args.output);
    let mut db = batch::open_database(&path, None).with_context(|| format!("creating the COLMAP database {}", path.display()))?;
    let options = BatchOptions { camera_sharing: CameraSharing::Single, ..BatchOptions::new(image_folder(&args.output)) };
    let summary = batch::extract_batch(&mut db, model, &options, &mut ()).with_context(|| format!("extracting into {}", path.display()))?;
    println!(
        "extract: {} images into {}, mean {:.1} keypoints per image, {:.2} s per image ({:.1} s in all)",
        summary.extracted,
        path.display(),
        summary.mean_keypoints(),
        summary.seconds_per_image(),
        summary.elapsed.as_secs_f64()
    );
    if summary.extracted != args.views as usize {
        bail!("only {} of the {} rendered views could be extracted", summary.extracted, args.views);
    }
    Ok(())
}

/// `rdd-colmap match --pairs exhaustive` (verified, as by default).
fn matching(out: &Path) -> anyhow::Result<()> {
    let path = mapper::database_path(out);
    let options = MatchOptions { strategy: PairStrategy::Exhaustive, ..Default::default() };
    let summary = match_database(&path, &options, &()).with_context(|| format!("matching {}", path.display()))?;
    println!("match:\n{summary}");
    Ok(())
}

/// COLMAP's mapper, and how many views its models registered.
fn reconstruct(colmap: &Path, out: &Path, views: u32) -> anyhow::Result<()> {
    println!("running {} (log in {})", mapper::command_line(colmap, out), mapper::log_path(out).display());
    let start = Instant::now();
    let models = mapper::run_mapper(colmap, out)?;
    let Some(largest) = models.iter().max_by_key(|m| m.registered) else {
        bail!("colmap mapper built no model from {} (see {})", mapper::database_path(out).display(), mapper::log_path(out).display());
    };
    println!(
        "mapper: {} in {:.1} s; the largest, {}, registers {} of the {views} views",
        describe(&models),
        start.elapsed().as_secs_f64(),
        largest.path.display(),
        largest.registered
    );
    Ok(())
}

fn describe(models: &[Model]) -> String {
    let counts: Vec<String> = models.iter().map(|m| m.registered.to_string()).collect();
    format!("{} model(s) ({} images registered)", models.len(), counts.join(" + "))
}
