//! `rdd-colmap extract`: RDD features of a whole image folder, written into
//! a COLMAP database (the library's [`rdd_colmap::extract`]), with a
//! progress bar and a summary.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use rdd_colmap::colmap::{CameraModel, CameraSharing, DescriptorStorage, SchemaGeneration};
use rdd_colmap::extract::{self as batch, BatchOption, BatchOptions, ExtractError, ExtractProgress, Outcome, Summary};
use rdd_colmap::sharding::ShardSpec;

use super::weights::WeightsArgs;

/// Exit status when no image could be extracted (none found, all failed).
const NO_IMAGE_EXTRACTED: u8 = 3;

const EXIT_CODES: &str = "\
Exit codes:
  0  the database holds features for at least one image of the folder
     (extracted now or complete already); unreadable files are listed, one line each
  1  error: missing image folder, database unwritable, locked, not COLMAP's or holding
     SIFT features, no or bad weights
  2  bad command line
  3  no image could be extracted (none found, or every file failed; a shard without images is 0)";

#[derive(clap::Args)]
#[command(after_help = EXIT_CODES)]
pub struct Args {
    /// COLMAP database to write (created if missing; COLMAP's --database_path).
    #[arg(long, visible_alias = "database_path", value_name = "PATH")]
    database: PathBuf,
    /// Image folder, searched recursively for jpg, jpeg, png, tif, tiff, bmp and webp files
    /// (any case); image names are paths relative to it (COLMAP's --image_path).
    #[arg(long, visible_alias = "image_path", value_name = "DIR")]
    image_path: PathBuf,
    /// Only the images named in this file, one name a line (COLMAP's --image_list_path).
    #[arg(long, visible_alias = "image_list_path", value_name = "FILE")]
    image_list: Option<PathBuf>,
    #[command(flatten)]
    weights: WeightsArgs,
    /// Keypoints kept per image (default: the model's own, its config's top_k: 4096 in the
    /// reference's configs; the built-in model's is in its model card).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    max_keypoints: Option<u32>,
    /// Also store up to N RDD* dense points an image (the most matchable cells of the
    /// descriptor map), after its keypoints, for `match --semi-dense`.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    dense: Option<u32>,
    /// Downscale images whose longer side exceeds this before the network (area filter); 0 = no limit.
    /// Keypoints are written in the file's pixels.
    #[arg(long, default_value_t = 1024)]
    max_image_size: usize,
    /// COLMAP camera model of new cameras (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, ...).
    #[arg(long, default_value = "SIMPLE_RADIAL", value_parser = parse_camera_model)]
    camera_model: CameraModel,
    /// Parameters of new cameras in the model's order, comma-separated (e.g. f,cx,cy,k);
    /// default: focal length from EXIF, else 1.2 * max(width, height), principal point at the centre.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, value_name = "P1,P2,...")]
    camera_params: Option<Vec<f64>>,
    /// All images share one camera (they must have one size).
    #[arg(long, group = "camera_sharing")]
    single_camera: bool,
    /// The images of each folder share one camera.
    #[arg(long, group = "camera_sharing")]
    single_camera_per_folder: bool,
    /// Every image gets its own camera (default: shared by EXIF make, model, focal length and size, as COLMAP).
    #[arg(long, group = "camera_sharing")]
    camera_per_image: bool,
    /// Re-extract images that already have features (replacing them and their matches);
    /// also replaces the features of a database that holds SIFT.
    #[arg(long)]
    overwrite: bool,
    /// Schema of a new database: legacy (COLMAP <= 3.11, read by COLMAP 3.8 and 4.x) or
    /// modern (COLMAP >= 3.12: rigs and frames). An existing database keeps its own.
    #[arg(long, value_parser = parse_schema)]
    schema: Option<SchemaGeneration>,
    /// Extract only shard K of N (K from 0) of the sorted images into this database, for
    /// `rdd-colmap merge`; `auto` takes K and N from a Slurm job array, `auto/N` takes K from a
    /// Kubernetes indexed Job (JOB_COMPLETION_INDEX) or Slurm.
    #[arg(long, value_name = "K/N|auto|auto/N")]
    shard: Option<ShardSpec>,
    /// Folder of masks: image NAME's mask is NAME.png in it; keypoints on its black pixels are
    /// dropped; images without a mask keep all (COLMAP's --ImageReader.mask_path).
    #[arg(long, visible_alias = "ImageReader.mask_path", value_name = "DIR")]
    mask_path: Option<PathBuf>,
    /// One mask for every image (COLMAP's --ImageReader.camera_mask_path).
    #[arg(long, visible_alias = "ImageReader.camera_mask_path", value_name = "FILE")]
    camera_mask_path: Option<PathBuf>,
    /// Precision of the stored descriptors: f32, or f16 for half the size (how matches compare:
    /// docs/performance.md; not for 64-d models, whose 128-byte rows COLMAP would read as SIFT).
    /// One database holds one precision.
    #[arg(long, value_name = "f32|f16", default_value = "f32", value_parser = parse_storage)]
    descriptor_dtype: DescriptorStorage,
    /// No progress bar and no summary (unreadable files are still listed).
    #[arg(long, short)]
    quiet: bool,
}

fn parse_camera_model(name: &str) -> Result<CameraModel, String> {
    CameraModel::from_name(name).map_err(|e| e.to_string())
}

fn parse_storage(name: &str) -> Result<DescriptorStorage, String> {
    DescriptorStorage::from_name(name).ok_or_else(|| format!("`{name}` is not a descriptor precision: use f32 or f16"))
}

fn parse_schema(name: &str) -> Result<SchemaGeneration, String> {
    SchemaGeneration::from_name(name).ok_or_else(|| format!("`{name}` is not a schema: use legacy or modern"))
}

impl Args {
    fn sharing(&self) -> CameraSharing {
        match (self.single_camera, self.single_camera_per_folder, self.camera_per_image) {
            (true, _, _) => CameraSharing::Single,
            (_, true, _) => CameraSharing::PerFolder,
            (_, _, true) => CameraSharing::PerImage,
            _ => CameraSharing::ByExif,
        }
    }

    fn batch_options(&self) -> anyhow::Result<BatchOptions> {
        let shard = self.shard.map(super::shard::resolve).transpose()?;
        Ok(BatchOptions {
            image_list: self.image_list.clone(),
            camera_model: self.camera_model,
            camera_params: self.camera_params.clone(),
            camera_sharing: self.sharing(),
            max_keypoints: self.max_keypoints.map(|k| k as usize),
            dense: self.dense.map(|n| n as usize),
            max_image_size: self.max_image_size,
            overwrite: self.overwrite,
            feature_model: self.weights.feature_model(),
            shard,
            descriptor_storage: self.descriptor_dtype,
            mask_path: self.mask_path.clone(),
            camera_mask: self.camera_mask_path.clone(),
            ..BatchOptions::new(&self.image_path)
        })
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    batch::check_folder(&args.image_path)?;
    let options = args.batch_options()?;
    let (model, _) = args.weights.load()?;
    let mut db = batch::open_database(&args.database, args.schema)
        .map_err(in_flag_spelling)
        .with_context(|| format!("opening the COLMAP database {}", args.database.display()))?;
    let mut report = Report::new(args.quiet);
    let summary = batch::extract_batch(&mut db, &model, &options, &mut report)
        .map_err(in_flag_spelling)
        .with_context(|| format!("extracting {} into {}", args.image_path.display(), args.database.display()))?;
    report.bar.finish_and_clear();
    if !args.quiet {
        print_summary(&summary, &args);
    }
    // A shard may have no image at all (more shards than images): that is
    // its whole share done, not a failure.
    let empty_shard = args.shard.is_some() && summary.failed == 0;
    Ok(if summary.extracted + summary.already_done > 0 || empty_shard { ExitCode::SUCCESS } else { ExitCode::from(NO_IMAGE_EXTRACTED) })
}

/// The library's error, with the options it names spelled as flags.
fn in_flag_spelling(e: ExtractError) -> anyhow::Error {
    match e {
        ExtractError::ForeignFeatures { path, found, ours } => anyhow::anyhow!(
            "{} already holds {found}; RDD features ({ours}) must not be mixed with them: pass --overwrite to replace all features of the database, or use a new database",
            path.display()
        ),
        ExtractError::SchemaMismatch { path, have, asked } => anyhow::anyhow!(
            "{} is an existing {} COLMAP database; --schema {} applies to new databases only",
            path.display(),
            batch::schema_name(have),
            batch::schema_name(asked)
        ),
        ExtractError::InvalidOption { option, reason } => {
            let flag = match option {
                BatchOption::MaxKeypoints => "--max-keypoints",
                BatchOption::DescriptorStorage => "--descriptor-dtype",
                BatchOption::MaskPath => "--mask-path",
                BatchOption::CameraMask => "--camera-mask-path",
            };
            anyhow::anyhow!("invalid option {flag}: {reason}")
        }
        other => anyhow::Error::new(other),
    }
}

fn print_summary(s: &Summary, args: &Args) {
    eprintln!(
        "{}: extracted {} images, skipped {} (already complete), failed {}",
        args.database.display(),
        s.extracted,
        s.already_done,
        s.failed
    );
    eprintln!(
        "mean {:.1} keypoints per extracted image, {:.2} s per image ({:.1} s in all)",
        s.mean_keypoints(),
        s.seconds_per_image(),
        s.elapsed.as_secs_f64()
    );
    if s.extracted + s.already_done == 0 {
        eprintln!("no image could be extracted from {}", args.image_path.display());
    }
}

/// The progress bar (hidden when stderr is not a terminal, or `--quiet`)
/// and one line per file that could not be extracted.
struct Report {
    bar: ProgressBar,
}

impl Report {
    fn new(quiet: bool) -> Self {
        let target = if quiet { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() };
        let bar = ProgressBar::with_draw_target(None, target);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} images, {rate}, ETA {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .with_key("rate", |state: &ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.2} images/s", state.per_sec());
                })
                .progress_chars("=> "),
        );
        Report { bar }
    }
}

impl ExtractProgress for Report {
    fn start(&mut self, total: usize) {
        self.bar.set_length(total as u64);
    }

    fn notice(&mut self, message: &str) {
        self.bar.suspend(|| eprintln!("{message}"));
    }

    fn image(&mut self, outcome: &Outcome) {
        if let Outcome::Failed(unusable) = outcome {
            self.bar.suspend(|| eprintln!("{}: skipped: {}", unusable.path.display(), unusable.reason));
        }
        self.bar.inc(1);
    }
}
