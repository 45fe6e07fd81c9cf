//! Errors of the two-view geometry estimators.

use thiserror::Error;

/// Why a two-view geometry could not be estimated.
#[derive(Debug, Error, PartialEq)]
pub enum GeometryError {
    /// A match refers to a keypoint that the image does not have.
    #[error("match {match_index} refers to keypoint {keypoint} of image {image}, which has only {num_keypoints} keypoints")]
    MatchOutOfRange {
        /// Position of the offending match in the match list.
        match_index: usize,
        /// 1 or 2: the image of the pair.
        image: u8,
        /// The keypoint index in the match.
        keypoint: u32,
        /// How many keypoints that image has.
        num_keypoints: usize,
    },
    /// An option is outside its valid range.
    #[error("two-view geometry option `{name}` = {value} is invalid: {reason}")]
    InvalidOption {
        /// Option name, as in COLMAP.
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// The valid range.
        reason: &'static str,
    },
}
