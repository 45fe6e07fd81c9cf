//! Errors of the descriptor matcher.

/// Why two descriptor sets could not be matched.
#[derive(Debug, thiserror::Error)]
pub enum MatchError {
    /// A descriptor buffer does not hold `count` rows of `dim` values.
    #[error("descriptors of image {image}: {len} values is not {count} rows of dimension {dim}")]
    Shape { image: usize, len: usize, count: usize, dim: usize },
    /// A descriptor holds NaN or an infinity, which would poison both softmaxes.
    #[error("descriptors of image {image}: row {row} is not finite")]
    NonFinite { image: usize, row: usize },
    /// The inverse temperature must be a finite number.
    #[error("inverse temperature {0} is not finite")]
    InverseTemperature(f32),
    /// More keypoints than a u32 match index can address.
    #[error("image {image} has {count} descriptors, more than u32 indices address")]
    TooMany { image: usize, count: usize },
}
