//! Two-view geometry estimators, mirroring COLMAP's (`estimators/two_view_geometry.cc`):
//! essential (5-point), fundamental (7- and 8-point) and homography (4-point)
//! matrices and the shared-focal and one-sided-focal relative poses in LO-RANSAC, and COLMAP's decision between CALIBRATED,
//! UNCALIBRATED, PLANAR, PANORAMIC, WATERMARK and DEGENERATE; and [`gps`],
//! COLMAP's geodetic to Cartesian transform for position priors.

pub mod camera;
pub mod error;
pub mod essential;
pub mod fundamental;
pub mod gps;
pub mod homography;
mod levenberg_marquardt;
mod linear;
pub mod one_sided_focal;
mod polynomial;
pub mod pose;
pub mod ransac;
pub mod shared_focal;
pub mod two_view;
pub mod watermark;

pub use camera::{ImageToCamera, SimpleRadialCamera};
pub use error::GeometryError;
pub use pose::Rigid3;
pub use ransac::RansacOptions;
pub use two_view::{estimate_two_view_geometry, FeatureMatch, TwoViewConfig, TwoViewGeometry, TwoViewGeometryOptions};
