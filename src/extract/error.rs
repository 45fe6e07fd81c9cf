//! Errors that stop a whole extraction batch. A problem with one image is
//! not one of these: that image is reported and skipped
//! ([`super::Outcome::Failed`]) and the batch goes on.
use std::path::PathBuf;

use crate::colmap::{ColmapError, SchemaGeneration};

/// Why an extraction batch could not run (or had to stop).
#[derive(Debug, thiserror::Error)]
pub enum ExtractError {
    /// The image folder is missing or not a folder.
    #[error("image folder {path}: {reason}")]
    ImageFolder { path: PathBuf, reason: String },
    /// The list of images to extract cannot be read.
    #[error("image list {path}: {source}")]
    ImageList {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The database holds descriptors that RDD's must not be mixed with
    /// (COLMAP's SIFT, another extractor's, RDD's of another dimension or
    /// of another model).
    #[error("{path} already holds {found}; RDD features ({ours}) must not be mixed with them: overwrite all features of the database, or use a new database")]
    ForeignFeatures { path: PathBuf, found: String, ours: String },
    /// The options ask for another schema generation than the existing database has.
    #[error("{path} is an existing {} COLMAP database; the {} schema applies to new databases only", schema_name(*have), schema_name(*asked))]
    SchemaMismatch { path: PathBuf, have: SchemaGeneration, asked: SchemaGeneration },
    /// An option value that cannot work.
    #[error("invalid option {}: {reason}", option.name())]
    InvalidOption { option: BatchOption, reason: String },
    /// The database (or camera setup) failed as a whole.
    #[error(transparent)]
    Colmap(#[from] ColmapError),
    /// A pipeline thread died: a bug, not a user error.
    #[error("internal error: the {stage} thread stopped unexpectedly")]
    Internal { stage: &'static str },
}

/// Result with [`ExtractError`].
pub type Result<T> = std::result::Result<T, ExtractError>;

/// The name of a generation (the CLI's `--schema` values).
pub fn schema_name(schema: SchemaGeneration) -> &'static str {
    match schema {
        SchemaGeneration::Legacy => "legacy",
        SchemaGeneration::Modern => "modern",
    }
}

/// The options of [`crate::extract::BatchOptions`] that can be refused,
/// named by their fields (the CLI names them by its flags).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BatchOption {
    MaxKeypoints,
    DescriptorStorage,
    MaskPath,
    CameraMask,
}

impl BatchOption {
    /// The field's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::MaxKeypoints => "max_keypoints",
            Self::DescriptorStorage => "descriptor_storage",
            Self::MaskPath => "mask_path",
            Self::CameraMask => "camera_mask",
        }
    }
}
