//! What a batch has to do, given what the database already holds: resume
//! and idempotence (COLMAP's `ImageReader` rules).
//!
//! - an image without a row is extracted and added (camera, image, features);
//! - an image whose row has keypoints and descriptors is complete: kept as
//!   it is (re-extracted with `--overwrite`);
//! - an image row without features (e.g. from `colmap database_creator` and
//!   an import, or written by another tool) gets features, keeping its camera.
//!
//! Rows are never duplicated: every image name maps to one row. Descriptors
//! of another kind (COLMAP's SIFT, another extractor's, or RDD's of another
//! dimension) are never mixed with ours: the batch refuses to start, or with
//! `--overwrite` removes all features of the database first.
use super::collection::ImageFile;
use super::error::{ExtractError, Result};
use super::outcome::ExtractProgress;
use crate::colmap::{Database, DescriptorFormat, DescriptorStorage, ImageRow};

/// One image of the batch and what to do with it.
#[derive(Clone, Debug)]
pub struct Job {
    pub file: ImageFile,
    /// The image's row in the database, if it has one.
    pub row: Option<ImageRow>,
    /// Whether to run the network on it (false: already complete, kept).
    pub extract: bool,
}

/// The jobs for `images` (in their order) against `db`.
pub fn plan(db: &Database, images: Vec<ImageFile>, overwrite: bool) -> Result<Vec<Job>> {
    images
        .into_iter()
        .map(|file| {
            let row = db.image_by_name(&file.name)?;
            let complete = match &row {
                Some(row) => db.has_keypoints(row.image_id)? && db.has_descriptors(row.image_id)?,
                None => false,
            };
            Ok(Job { file, row, extract: overwrite || !complete })
        })
        .collect()
}

/// Refuse a database holding descriptors that are not RDD's of dimension
/// `dim` stored as `storage`, or that another model than `model` made; with
/// `overwrite`, remove all its features instead.
pub fn check_descriptors(
    db: &Database,
    (dim, storage): (usize, DescriptorStorage),
    model: &str,
    overwrite: bool,
    progress: &mut dyn ExtractProgress,
) -> Result<()> {
    let ours = DescriptorFormat::of(dim, storage);
    let formats = db.descriptor_formats()?.into_iter().filter(|f| *f != ours).map(describe);
    let models = db.feature_models()?.into_iter().filter(|m| m != model).map(|m| format!("features of the model {m}"));
    let foreign: Vec<String> = formats.chain(models).collect();
    if foreign.is_empty() {
        return Ok(());
    }
    let found = foreign.join(" and ");
    if !overwrite {
        return Err(ExtractError::ForeignFeatures { path: db.path().to_path_buf(), found, ours: describe(ours) });
    }
    db.clear_features()?;
    progress.notice(&format!("overwriting: removed all keypoints, descriptors and matches of {} (it held {found})", db.path().display()));
    Ok(())
}

fn describe(format: DescriptorFormat) -> String {
    match format {
        DescriptorFormat::Sift => "COLMAP SIFT descriptors (128 uint8 columns)".to_string(),
        DescriptorFormat::Float32 { dim } => format!("{dim}-dimensional float32 descriptors"),
        DescriptorFormat::Float16 { dim } => format!("{dim}-dimensional float16 descriptors"),
        DescriptorFormat::Other { cols, type_id } => match type_id {
            Some(t) => format!("descriptors of {cols} columns and type {t} (another extractor's)"),
            None => format!("descriptors of {cols} columns (another extractor's)"),
        },
    }
}
