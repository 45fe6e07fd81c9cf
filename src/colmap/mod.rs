//! COLMAP database (both schema generations) and camera models.
//!
//! - [`Database`]: open or create a COLMAP database ([`SchemaGeneration`]),
//!   write and read cameras, images (with rigs and frames in a modern
//!   database), keypoints, descriptors, matches and two-view geometries,
//!   in crash-safe transactions. Two-view geometries are the verifier's own
//!   [`crate::geometry::TwoViewGeometry`].
//! - [`Camera`], [`CameraModel`]: COLMAP's camera models, their parameter
//!   layouts, projection and unprojection.
//! - [`ExifCamera`], [`CameraAssigner`]: cameras from EXIF and their sharing
//!   between images, as COLMAP's feature extractor makes them; [`ExifGps`]
//!   and [`PositionPrior`]: GPS positions as COLMAP's image reader keeps them.
pub mod camera;
pub mod camera_model;
pub mod camera_sharing;
pub mod database;
mod database_camera_keys;
mod database_dense_points;
mod database_descriptor_storage;
mod database_feature_models;
mod database_features;
mod database_images;
mod database_matches;
mod database_position_priors;
mod database_shards;
pub mod error;
pub mod exif;
pub mod exif_gps;
mod image_to_camera;
pub mod pair_id;
mod projection;
pub mod schema;
mod sensor_widths;

pub use camera::{Camera, CameraId};
pub use camera_model::CameraModel;
pub use camera_sharing::{CameraAssigner, CameraChoice, CameraDecision, CameraOptions, CameraSharing};
pub use database::{Database, DatabaseTransaction, BUSY_TIMEOUT};
pub use database_camera_keys::CameraKey;
pub use database_features::{DescriptorFormat, DescriptorStorage, Descriptors, RDD_DESCRIPTOR_TYPE};
pub use database_images::{image_name, CameraRef, ImageId, ImageRow};
pub use database_position_priors::{CoordinateSystem, PositionPrior};
pub use database_shards::{ShardRecord, ShardRole};
pub use error::{ColmapError, Result};
pub use exif::{ExifCamera, ExifRule, ImageExif, DEFAULT_FOCAL_LENGTH_FACTOR};
pub use exif_gps::ExifGps;
pub use pair_id::{image_ids_from_pair_id, pair_id, PairId};
pub use schema::SchemaGeneration;
