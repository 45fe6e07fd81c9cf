//! Errors of pair selection.

use std::path::PathBuf;

/// Why a list of image pairs could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PairsError {
    /// The pairs file could not be read.
    #[error("pairs file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    /// A line of the pairs file is not `name1 name2`.
    #[error("pairs file {path}, line {line}: expected `name1 name2`, found `{content}`")]
    Malformed { path: PathBuf, line: usize, content: String },
    /// A line of the pairs file names an image the collection does not have.
    #[error("pairs file {path}, line {line}: unknown image `{name}`")]
    UnknownImage { path: PathBuf, line: usize, name: String },
    /// The k-means sample has fewer descriptors than the codebook has words.
    #[error("VLAD codebook: {found} local descriptors cannot train {words} visual words")]
    TooFewDescriptors { found: usize, words: usize },
    /// A buffer of local descriptors is not a whole number of rows.
    #[error("local descriptors of image {image}: {len} values is not a multiple of dimension {dim}")]
    DescriptorShape { image: usize, len: usize, dim: usize },
    /// A buffer of global descriptors is not a whole number of rows.
    #[error("global descriptors: {len} values is not a multiple of dimension {dim}")]
    GlobalDescriptorShape { len: usize, dim: usize },
    /// Descriptors too long for re-ranking's exact arithmetic.
    #[error("re-ranking compares descriptors of at most {max} values, these have {dim}")]
    RerankDimension { dim: usize, max: usize },
    /// An option that must be positive is zero.
    #[error("{0} must be at least 1")]
    ZeroOption(&'static str),
}
