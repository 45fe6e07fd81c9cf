//! The batch: three stages connected by bounded queues.
//!
//! ```text
//! decode (rayon, a window of images at once) --1--> network (this thread) --4--> writer (one thread, the database)
//! ```
//!
//! Every job flows through every stage in image name order (failures too),
//! so the writer assigns cameras in COLMAP's order and reports each file
//! once. The queues are bounded, so at most `decode_window + 2` decoded
//! images exist at any time, whatever the collection's size. The writer
//! commits one transaction per image.
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender};
use std::thread;
use std::time::{Duration, Instant};

use super::collection::{collect_images, FoundImages, ImageFile};
use super::decode::{decode_stage, DecodeOptions, Prepared};
use super::error::{BatchOption, ExtractError, Result};
use super::mask::{apply_masks, Mask};
use super::network::{colmap_features, FeatureOptions};
use super::outcome::{ExtractProgress, Outcome, StageTimes, Summary, Unusable};
use super::plan::{check_descriptors, plan, Job};
use super::writer::{ToWrite, Writer};
use crate::colmap::{
    CameraAssigner, CameraModel, CameraOptions, CameraSharing, Database, DescriptorStorage, Descriptors, ExifRule, SchemaGeneration,
    ShardRecord, ShardRole,
};
use crate::model::feature_model::builtin_model_id;
use crate::model::Rdd;
use crate::sharding::fingerprint::fingerprint;
use crate::sharding::Shard;

/// Feature sets waiting for the writer (small: a few MB each).
const WRITE_QUEUE: usize = 4;

/// What to extract and how (the `extract` subcommand's options).
#[derive(Clone, Debug)]
pub struct BatchOptions {
    /// The image folder (COLMAP's `--image_path`), searched recursively.
    pub image_path: PathBuf,
    /// Only the images named in this file (COLMAP's `--image_list_path`).
    pub image_list: Option<PathBuf>,
    pub camera_model: CameraModel,
    /// Forced camera parameters in the model's order.
    pub camera_params: Option<Vec<f64>>,
    pub camera_sharing: CameraSharing,
    /// Keypoints kept per image; `None`: the model's own (its config's `top_k`).
    pub max_keypoints: Option<usize>,
    /// RDD* dense points (at most) of each image, stored after its keypoints.
    pub dense: Option<usize>,
    /// Longer side given to the network (0: full size).
    pub max_image_size: usize,
    /// Re-extract images that are complete already.
    pub overwrite: bool,
    /// Images decoded at once.
    pub decode_window: usize,
    /// The name recorded with every image's features
    /// ([`crate::model::feature_model`]): `match` chooses its settings by it.
    pub feature_model: String,
    /// Extract only this shard's share of the sorted images (the database
    /// records which, for `merge`).
    pub shard: Option<Shard>,
    /// Precision of the stored descriptors.
    pub descriptor_storage: DescriptorStorage,
    /// Folder of per-image masks, `NAME.png` (COLMAP's `--ImageReader.mask_path`).
    pub mask_path: Option<PathBuf>,
    /// One mask for every image (COLMAP's `--ImageReader.camera_mask_path`).
    pub camera_mask: Option<PathBuf>,
}

impl BatchOptions {
    /// COLMAP's defaults (SIMPLE_RADIAL cameras shared by EXIF) and ours
    /// (the model's own keypoint count, 1024 px).
    pub fn new(image_path: impl Into<PathBuf>) -> Self {
        BatchOptions {
            image_path: image_path.into(),
            image_list: None,
            camera_model: CameraModel::SimpleRadial,
            camera_params: None,
            camera_sharing: CameraSharing::ByExif,
            max_keypoints: None,
            dense: None,
            max_image_size: 1024,
            overwrite: false,
            decode_window: rayon::current_num_threads().clamp(1, 4),
            feature_model: builtin_model_id().to_string(),
            shard: None,
            descriptor_storage: DescriptorStorage::Float32,
            mask_path: None,
            camera_mask: None,
        }
    }
}

/// Open (or create) the database to extract into. `schema` is the
/// generation of a new database (legacy when `None`); naming one that an
/// existing database does not have is an error.
pub fn open_database(path: &Path, schema: Option<SchemaGeneration>) -> Result<Database> {
    let db = Database::open(path, schema.unwrap_or(SchemaGeneration::Legacy))?;
    match schema {
        Some(asked) if asked != db.schema() => Err(ExtractError::SchemaMismatch { path: path.to_path_buf(), have: db.schema(), asked }),
        _ => Ok(db),
    }
}

/// Extract RDD features of every image of `options.image_path` into `db`.
/// Problems with single files are reported to `progress` and counted;
/// an `Err` means the batch as a whole could not run or had to stop.
pub fn extract_batch(db: &mut Database, model: &Rdd, options: &BatchOptions, progress: &mut dyn ExtractProgress) -> Result<Summary> {
    let start = Instant::now();
    if model.keypoints(options.max_keypoints) == 0 {
        return Err(ExtractError::InvalidOption { option: BatchOption::MaxKeypoints, reason: "must be at least 1".into() });
    }
    Descriptors::new(model.arch.d_model, Vec::new())
        .and_then(|d| d.stored_as(options.descriptor_storage))
        .map_err(|e| ExtractError::InvalidOption { option: BatchOption::DescriptorStorage, reason: e.to_string() })?;
    if let Some(dir) = options.mask_path.as_deref().filter(|d| !d.is_dir()) {
        return Err(ExtractError::InvalidOption { option: BatchOption::MaskPath, reason: format!("{} is not a folder", dir.display()) });
    }
    let collection = collect_images(&options.image_path, options.image_list.as_deref())?;
    let cameras = CameraAssigner::new(CameraOptions {
        model: options.camera_model,
        params: options.camera_params.clone(),
        sharing: options.camera_sharing,
        focal_rule: ExifRule::for_schema(db.schema()),
    })?;
    check_descriptors(db, (model.arch.d_model, options.descriptor_storage), &options.feature_model, options.overwrite, progress)?;
    let (images, unusable, shard) = take_share(db, collection, options.shard)?;
    let jobs = plan(db, images, options.overwrite)?;

    let mut summary = Summary::default();
    progress.start(jobs.len() + unusable.len());
    for unusable in unusable {
        let outcome = Outcome::Failed(unusable);
        summary.count(&outcome);
        progress.image(&outcome);
    }
    let stages = run_stages(db, model, options, cameras, &jobs, &mut summary, progress)?;
    if let Some(record) = shard {
        db.write_shard_record(&ShardRecord { finished: true, ..record })?;
    }
    summary.stages = stages;
    summary.elapsed = start.elapsed();
    Ok(summary)
}

/// The images (and unusable files) this run takes: all, or a shard's
/// share, whose record (unfinished until the run ends) goes into the
/// database first. Files that are no image are reported by shard 0 alone.
fn take_share(
    db: &Database,
    collection: FoundImages,
    shard: Option<Shard>,
) -> Result<(Vec<ImageFile>, Vec<Unusable>, Option<ShardRecord>)> {
    let Some(shard) = shard else { return Ok((collection.images, collection.unusable, None)) };
    let job = fingerprint(collection.images.iter().map(|i| i.name.as_bytes()));
    let record = ShardRecord { role: ShardRole::Extract, index: shard.index, count: shard.count, job, finished: false };
    db.write_shard_record(&record)?;
    let unusable = if shard.index == 0 { collection.unusable } else { Vec::new() };
    Ok((shard.select(collection.images), unusable, Some(record)))
}

/// The three stages on their threads; returns their times.
fn run_stages(
    db: &mut Database,
    model: &Rdd,
    options: &BatchOptions,
    cameras: CameraAssigner,
    jobs: &[Job],
    summary: &mut Summary,
    progress: &mut dyn ExtractProgress,
) -> Result<StageTimes> {
    let (decoded_tx, decoded_rx) = sync_channel::<Prepared>(1);
    let (write_tx, write_rx) = sync_channel::<ToWrite>(WRITE_QUEUE);
    let camera_mask = options
        .camera_mask
        .as_deref()
        .map(Mask::read)
        .transpose()
        .map_err(|reason| ExtractError::InvalidOption { option: BatchOption::CameraMask, reason })?;
    let decoding =
        DecodeOptions { max_image_size: options.max_image_size, window: options.decode_window, mask_dir: options.mask_path.as_deref() };
    let network = NetworkOptions {
        features: FeatureOptions {
            max_keypoints: model.keypoints(options.max_keypoints),
            dense: options.dense,
            storage: options.descriptor_storage,
        },
        camera_mask: camera_mask.as_ref(),
    };
    thread::scope(|scope| {
        let decoder = scope.spawn(move || decode_stage(jobs, &decoding, &decoded_tx));
        let writer = scope.spawn(move || write_stage(Writer::new(&*db, cameras, &options.feature_model), write_rx, summary, progress));
        let mut times = network_stage(model, &network, decoded_rx, write_tx);
        let written = writer.join().map_err(|_| ExtractError::Internal { stage: "writer" })?;
        decoder.join().map_err(|_| ExtractError::Internal { stage: "decoder" })?;
        times.write = written?;
        Ok(times)
    })
}

/// What the network stage makes of each image.
struct NetworkOptions<'a> {
    features: FeatureOptions,
    /// One mask for every image (`--camera-mask-path`).
    camera_mask: Option<&'a Mask>,
}

/// Run the network on each decoded image, in order, mask its keypoints, and
/// pass everything on to the writer. Ends when the decoder is done or the
/// writer stopped.
fn network_stage(model: &Rdd, options: &NetworkOptions, input: Receiver<Prepared>, output: SyncSender<ToWrite>) -> StageTimes {
    let mut times = StageTimes::default();
    loop {
        let waiting = Instant::now();
        let Ok(item) = input.recv() else { break };
        times.network_idle += waiting.elapsed();
        let to_write = match item {
            Prepared::Failed(unusable) => ToWrite::Failed(unusable),
            Prepared::Kept { job, exif } => ToWrite::Kept { job, exif },
            Prepared::Decoded { job, image, exif, mask, elapsed } => {
                times.decode += elapsed;
                let started = Instant::now();
                let masks: Vec<&Mask> = options.camera_mask.into_iter().chain(mask.as_ref()).collect();
                let features = colmap_features(model, &image, &options.features).map(|f| apply_masks(f, &masks));
                times.network += started.elapsed();
                let (w, h) = image.original_size;
                match features {
                    Ok(features) => ToWrite::Features { job, size: (w as u32, h as u32), exif, features },
                    Err(reason) => ToWrite::Failed(Unusable::new(job.file.path, reason)),
                }
            }
        };
        if output.send(to_write).is_err() {
            break;
        }
    }
    times
}

/// Write each item as it comes, count it and report it; returns the time
/// spent writing. A database error stops the stage (and so the batch).
fn write_stage(
    mut writer: Writer<'_>,
    input: Receiver<ToWrite>,
    summary: &mut Summary,
    progress: &mut dyn ExtractProgress,
) -> Result<Duration> {
    let mut busy = Duration::ZERO;
    for item in input {
        let started = Instant::now();
        let outcome = writer.write(item)?;
        busy += started.elapsed();
        summary.count(&outcome);
        progress.image(&outcome);
    }
    Ok(busy)
}
