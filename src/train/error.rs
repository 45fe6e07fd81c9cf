//! Errors of the training module.
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("no training images (.jpg, .jpeg, .png) under {}", .0.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    NoImages(Vec<PathBuf>),
    #[error("image folder {}: {reason}", .path.display())]
    Folder { path: PathBuf, reason: String },
    #[error("training image {}: {reason}", .path.display())]
    Image { path: PathBuf, reason: String },
    #[error("training resolution {0} must be a positive multiple of 32")]
    Resolution(usize),
    #[error("scene reconstruction {}: {reason}", .path.display())]
    Scene { path: PathBuf, reason: String },
    #[error("no two images of the scenes {} share enough 3D points", .0.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", "))]
    NoScenePairs(Vec<PathBuf>),
    #[error("no crop pair with enough overlap after {0} tries")]
    NoOverlap(usize),
    #[error("checkpoint {}: {reason}", .path.display())]
    Checkpoint { path: PathBuf, reason: String },
    #[error("loss log {}: {reason}", .path.display())]
    LossLog { path: PathBuf, reason: String },
    #[error(
        "stage 2 trains the keypoint branch on a trained descriptor branch: start it from a stage-1 checkpoint, or resume a stage-2 run"
    )]
    KeypointStageWithoutModel,
    #[error("stage 2 has no loss on real pairs: scenes train stages 1 and both")]
    ScenesWithoutDescriptorLoss,
    #[error("model config: {0}")]
    Config(String),
    #[error("the thread preparing the next batch panicked")]
    DataThread,
    #[error("tensor computation: {0}")]
    Tensor(#[from] candle_core::Error),
}
