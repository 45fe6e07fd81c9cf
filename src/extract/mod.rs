//! `extract`: RDD features of a whole image collection, straight into a
//! COLMAP database, as COLMAP's own `feature_extractor` would have written
//! them (cameras, images, keypoints, descriptors; rigs and frames in a
//! modern database).
//!
//! - [`collection`]: the image files and their COLMAP names;
//! - [`plan`]: resume and idempotence against what the database holds;
//! - [`pipeline`]: decode ([`decode`]) -> network ([`network`]) -> one
//!   writer ([`writer`]), bounded queues, one transaction per image;
//! - [`mask`]: COLMAP's image and camera masks;
//! - [`outcome`]: per-image outcomes, progress, the summary.
pub mod collection;
pub mod decode;
pub mod error;
pub mod mask;
pub mod network;
pub mod outcome;
pub mod pipeline;
pub mod plan;
pub mod writer;

pub use collection::{check_folder, collect_images, FoundImages, ImageFile, IMAGE_EXTENSIONS};
pub use error::{schema_name, BatchOption, ExtractError, Result};
pub use outcome::{ExtractProgress, Outcome, StageTimes, Summary, Unusable};
pub use pipeline::{extract_batch, open_database, BatchOptions};
