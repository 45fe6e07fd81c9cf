//! Training RDD (the paper's section 3.4) with candle's autograd, supervised
//! by random homographies and, in place of MegaDepth depth maps, by the
//! sparse reconstructions of real scenes.
//!
//! - [`homography`]: random homographies and exact point mapping;
//! - [`warp`]: images as planar tensors, bilinear warping with a validity mask;
//! - [`photometric`]: brightness, contrast, blur and noise;
//! - [`correspondences`]: ground truth at the descriptor map's 1/4 resolution;
//! - [`data`]: training pairs and batches from image folders;
//! - [`scene_pairs`]: real pairs and their correspondences from COLMAP reconstructions;
//! - [`prefetch`]: the next step's batch, prepared while this one runs;
//! - [`losses`]: stage 1 (descriptor branch): dual-softmax focal loss and
//!   the matchability loss; [`dual_softmax_focal`] the first as one op on
//!   the CPU kernels, over the sums of [`dual_softmax`];
//! - stage 2 (keypoint branch): [`soft_detection`] (DKD with its graph),
//!   [`score_sampling`], [`training_keypoints`] (DKD plus random points),
//!   [`reliability`] (the frozen descriptors' matching certainty) and
//!   [`keypoint_losses`] (reprojection, reliability, dispersity peak);
//! - [`stage`]: which branch a run trains;
//! - [`adamw`]: AdamW whose moments can be saved (resume);
//! - [`trainer`]: the training loop, checkpoints, loss log.
pub mod adamw;
pub mod correspondences;
pub mod data;
pub mod dual_softmax;
pub mod dual_softmax_focal;
pub mod error;
pub mod homography;
pub mod keypoint_losses;
pub mod losses;
pub mod photometric;
pub mod prefetch;
pub mod reliability;
pub mod scene_pairs;
pub mod score_sampling;
pub mod soft_detection;
pub mod stage;
pub mod step_loss;
pub mod trainer;
pub mod training_keypoints;
pub mod warp;

pub use error::TrainError;
