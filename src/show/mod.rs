//! `rdd-colmap show`: pictures of what a database holds, to look at
//! rather than read.
//!
//! - [`pair`]: two images side by side with their verified matches (and,
//!   optionally, the matches verification rejected);
//! - [`keypoints`]: one image with its keypoints;
//! - [`matrix`]: every pair's inlier count as a heat map, images in name order;
//! - [`canvas`]: drawing on images (tiny-skia: anti-aliased lines and dots).
pub mod canvas;
pub mod keypoints;
pub mod matrix;
pub mod pair;

use std::path::PathBuf;

use crate::colmap::ColmapError;

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ShowError {
    #[error(transparent)]
    Database(#[from] ColmapError),
    #[error("{path}: {reason}")]
    Image { path: PathBuf, reason: String },
    #[error("{0}")]
    Missing(String),
}
