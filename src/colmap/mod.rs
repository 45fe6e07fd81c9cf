//! COLMAP database (both schema generations) and camera models.
pub mod camera;
pub mod camera_model;
pub mod error;
mod projection;

pub use camera::{Camera, CameraId};
pub use camera_model::CameraModel;
pub use error::{ColmapError, Result};
