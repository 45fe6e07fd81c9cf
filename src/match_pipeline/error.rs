//! Errors of the `match` pipeline.
use std::path::PathBuf;

use crate::colmap::ColmapError;
use crate::geometry::GeometryError;
use crate::matching::MatchError;
use crate::pairs::PairsError;

/// Why a database could not be matched.
#[derive(Debug, thiserror::Error)]
pub enum MatchPipelineError {
    /// `--database` names no file (matching never creates a database).
    #[error("COLMAP database {0} does not exist (run `rdd-colmap extract` first)")]
    DatabaseMissing(PathBuf),
    /// Reading or writing the database failed.
    #[error(transparent)]
    Database(#[from] ColmapError),
    /// The database holds descriptors that are not RDD's (e.g. COLMAP's SIFT).
    #[error("COLMAP database {path} holds {found} descriptors, not RDD float descriptors: match it with COLMAP's own matcher, or extract RDD features into a new database")]
    ForeignDescriptors { path: PathBuf, found: String },
    /// No image has descriptors.
    #[error("COLMAP database {0} has no images with keypoints and descriptors (run `rdd-colmap extract` first)")]
    NoFeatures(PathBuf),
    /// `--semi-dense` on a database without RDD* dense points.
    #[error("COLMAP database {0} has no RDD* dense points: extract with `rdd-colmap extract --dense N` for semi-dense matching")]
    NoDensePoints(PathBuf),
    /// Images were extracted with different descriptor dimensions.
    #[error("COLMAP database {path} mixes descriptor dimensions {dims:?}; re-extract all images with one model")]
    MixedDimensions { path: PathBuf, dims: Vec<usize> },
    /// Images were extracted by different models, whose descriptors do not compare.
    #[error("COLMAP database {path} holds features of several models ({}); re-extract all images with one model", models.join(", "))]
    MixedFeatureModels { path: PathBuf, models: Vec<String> },
    /// `--output` names a database that another job's matches went into.
    #[error("{output} holds {held}: give a new --output (or remove it) to match this job")]
    OutputOfAnotherJob { output: PathBuf, held: String },
    /// An image points to a camera row that does not exist.
    #[error("image {image} refers to camera {camera_id}, which the database does not have")]
    MissingCamera { image: String, camera_id: u32 },
    /// An image's keypoints and descriptors do not pair up.
    #[error("image {image}: {keypoints} keypoints but {descriptors} descriptors")]
    FeatureCount { image: String, keypoints: usize, descriptors: usize },
    /// Pair selection failed (pairs file, retrieval).
    #[error(transparent)]
    Pairs(#[from] PairsError),
    /// The matcher refused the descriptors of a pair.
    #[error("matching {image1} with {image2}: {source}")]
    Match { image1: String, image2: String, source: MatchError },
    /// Geometric verification refused a pair.
    #[error("verifying {image1} with {image2}: {source}")]
    Geometry { image1: String, image2: String, source: GeometryError },
    /// An option out of its range.
    #[error("option {name}: {reason}")]
    InvalidOption { name: &'static str, reason: String },
}

impl MatchPipelineError {
    /// Whether the error is about what the database holds (not the run):
    /// the CLI gives these their own exit code.
    pub fn is_unsuitable_database(&self) -> bool {
        matches!(
            self,
            Self::DatabaseMissing(_)
                | Self::ForeignDescriptors { .. }
                | Self::NoFeatures(_)
                | Self::NoDensePoints(_)
                | Self::MixedDimensions { .. }
                | Self::MixedFeatureModels { .. }
        )
    }
}
