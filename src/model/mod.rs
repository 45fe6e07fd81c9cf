//! The RDD network (the paper's Fig. 2) in candle.
//!
//! - descriptor branch: [`backbone`] -> input projections -> [`encoder`]
//!   (multi-scale [`deformable_attention`]) -> descriptor map + matchability
//!   ([`descriptor_branch`]);
//! - [`keypoint_branch`]: the score map;
//! - [`dkd`]: sub-pixel keypoints by soft detection; [`extract`]: features.
//!
//! Loading: [`checkpoint`] (`.pth`, `.safetensors`), [`config`] (yacs YAML,
//! embedded, defaults), [`architecture`] (sizes from the tensors' shapes),
//! [`weights`] (strict tensor serving). [`compute`]: the kernel path and the
//! arithmetic a model runs with.
pub mod architecture;
pub mod backbone;
pub mod checkpoint;
pub mod compute;
pub mod config;
pub mod deformable_attention;
pub mod descriptor_branch;
pub mod dkd;
pub mod encoder;
pub mod extract;
pub mod feature_model;
pub mod kernels;
pub mod keypoint_branch;
pub mod layers;
pub mod load;
pub mod pickle;
pub mod position_encoding;
pub mod rdd;
pub mod weights;

pub use compute::{Compute, KernelPath};
pub use extract::{ExtractOptions, Features, PointFeatures};
pub use rdd::{Rdd, RddMaps};
