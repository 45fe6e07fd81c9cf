//! Errors of the `match` pipeline.
use std::path::PathBuf;

use crate::colmap::ColmapError;
use crate::geometry::GeometryError;
use crate::matching::MatchError;
use crate::pairs::PairsError;

/// Why a database could not be matched.
#[derive(Debug, thiserror::Error)]
pub enum MatchPipelineError {
    /// The database does not exist (matching never creates one).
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
    /// Semi-dense matching of a database without RDD* dense points.
    #[error("COLMAP database {0} has no RDD* dense points: extract them too for semi-dense matching")]
    NoDensePoints(PathBuf),
    /// Images were extracted with different descriptor dimensions.
    #[error("COLMAP database {path} mixes descriptor dimensions {dims:?}; re-extract all images with one model")]
    MixedDimensions { path: PathBuf, dims: Vec<usize> },
    /// Images were extracted by different models, whose descriptors do not compare.
    #[error("COLMAP database {path} holds features of several models ({}); re-extract all images with one model", models.join(", "))]
    MixedFeatureModels { path: PathBuf, models: Vec<String> },
    /// The output database holds another job's matches.
    #[error("{output} holds {held}: choose a new output database (or remove it) to match this job")]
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
    #[error("option {}: {reason}", option.name())]
    InvalidOption { option: MatchOption, reason: String },
}

/// The options of [`crate::match_pipeline::MatchOptions`] that can be
/// refused, named by their fields (the CLI names them by its flags).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatchOption {
    Threshold,
    InvTemperature,
    Shard,
    Verification,
}

impl MatchOption {
    /// The field's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Threshold => "matcher.threshold",
            Self::InvTemperature => "matcher.inv_temperature",
            Self::Shard => "shard",
            Self::Verification => "verification",
        }
    }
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
