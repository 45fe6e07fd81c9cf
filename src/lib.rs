//! rdd-colmap: RDD features (CVPR 2025) for COLMAP.
//!
//! - [`model`]: the RDD network (descriptor branch, keypoint branch, DKD) in candle.
//! - [`colmap`]: COLMAP's database and camera models.
//! - [`geometry`]: COLMAP's two-view geometry estimators.
//! - [`matching`]: dual-softmax mutual nearest neighbour matching.
//! - [`pairs`]: image pair selection, as hloc's `pairs_from_*`.
pub mod buffers;
pub mod colmap;
pub mod demo;
pub mod error;
pub mod extract;
pub mod fnv;
pub mod gemm;
pub mod geometry;
pub mod images;
pub mod match_pipeline;
pub mod matching;
pub mod model;
pub mod pairs;
pub mod process;
pub mod profile;
pub mod random;
pub mod sharding;
pub mod show;
pub mod simd;
pub mod synthetic;
pub mod train;
