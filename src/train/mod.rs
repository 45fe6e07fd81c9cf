//! Training RDD (the paper's section 3.4) with candle's autograd, supervised
//! by random homographies instead of MegaDepth depth maps.
//!
//! - [`homography`]: random homographies and exact point mapping;
//! - [`warp`]: images as planar tensors, bilinear warping with a validity mask;
//! - [`photometric`]: brightness, contrast, blur and noise;
//! - [`correspondences`]: ground truth at the descriptor map's 1/4 resolution;
//! - [`data`]: training pairs and batches from image folders;
//! - [`losses`]: stage 1 (descriptor branch): dual-softmax focal loss and
//!   the matchability loss;
//! - [`adamw`]: AdamW whose moments can be saved (resume);
//! - [`trainer`]: the training loop, checkpoints, loss log.
pub mod adamw;
pub mod correspondences;
pub mod data;
pub mod error;
pub mod homography;
pub mod losses;
pub mod photometric;
pub mod trainer;
pub mod warp;

pub use error::TrainError;
