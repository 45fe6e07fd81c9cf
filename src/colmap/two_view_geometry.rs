//! The verified geometry of an image pair (COLMAP's `TwoViewGeometry`).
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::error::{ColmapError, Result};

/// COLMAP's `TwoViewGeometry::ConfigurationType` (the `config` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TwoViewConfig {
    Undefined = 0,
    /// Too few inliers for any model.
    Degenerate = 1,
    /// Essential matrix, both cameras calibrated.
    Calibrated = 2,
    /// Fundamental matrix only.
    Uncalibrated = 3,
    /// Homography, planar scene.
    Planar = 4,
    /// Homography, pure rotation.
    Panoramic = 5,
    /// Homography, planar or rotation.
    PlanarOrPanoramic = 6,
    /// Watermark: a 2D similarity at the image borders.
    Watermark = 7,
    /// Several models.
    Multiple = 8,
    /// Calibrated rig.
    CalibratedRig = 9,
}

impl TwoViewConfig {
    const ALL: [TwoViewConfig; 10] = [
        Self::Undefined,
        Self::Degenerate,
        Self::Calibrated,
        Self::Uncalibrated,
        Self::Planar,
        Self::Panoramic,
        Self::PlanarOrPanoramic,
        Self::Watermark,
        Self::Multiple,
        Self::CalibratedRig,
    ];

    /// COLMAP's integer value.
    pub fn id(self) -> i64 {
        self as i64
    }

    /// The configuration with COLMAP value `id`.
    pub fn from_id(id: i64) -> Result<Self> {
        Self::ALL.into_iter().find(|c| c.id() == id).ok_or_else(|| ColmapError::Invalid {
            what: "two-view configuration".into(),
            reason: format!("{id} is not one of COLMAP's 0..=9"),
        })
    }
}

/// A rigid transform `x_2 = R x_1 + t` (COLMAP's `Rigid3d`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Rigid3 {
    /// The inverse transform.
    pub fn inverse(&self) -> Rigid3 {
        let rotation = self.rotation.inverse();
        Rigid3 { rotation, translation: -(rotation * self.translation) }
    }
}

/// What geometric verification found for the pair (image 1, image 2).
/// Matrices map image 1 to image 2: `x2^T F x1 = 0`, `x2 ~ H x1`.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewGeometry {
    pub config: TwoViewConfig,
    /// Indices (keypoint in image 1, keypoint in image 2) of the inliers.
    pub inlier_matches: Vec<[u32; 2]>,
    pub f: Option<Matrix3<f64>>,
    pub e: Option<Matrix3<f64>>,
    pub h: Option<Matrix3<f64>>,
    /// Relative pose, where estimated.
    pub cam2_from_cam1: Option<Rigid3>,
}

impl TwoViewGeometry {
    /// A geometry with only a configuration (e.g. `Degenerate`) and no models.
    pub fn without_models(config: TwoViewConfig) -> Self {
        TwoViewGeometry { config, inlier_matches: Vec::new(), f: None, e: None, h: None, cam2_from_cam1: None }
    }

    /// The same geometry seen from (image 2, image 1), as COLMAP's
    /// `TwoViewGeometry::Invert`: F and E transposed, H inverted, the pose
    /// inverted, match columns swapped.
    pub fn inverted(&self) -> TwoViewGeometry {
        TwoViewGeometry {
            config: self.config,
            inlier_matches: self.inlier_matches.iter().map(|&[a, b]| [b, a]).collect(),
            f: self.f.map(|f| f.transpose()),
            e: self.e.map(|e| e.transpose()),
            h: self.h.and_then(|h| h.try_inverse()),
            cam2_from_cam1: self.cam2_from_cam1.map(|p| p.inverse()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverting_twice_is_identity() {
        let g = TwoViewGeometry {
            config: TwoViewConfig::Calibrated,
            inlier_matches: vec![[1, 2], [3, 4]],
            f: Some(Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)),
            e: None,
            h: Some(Matrix3::new(2.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0)),
            cam2_from_cam1: Some(Rigid3 {
                rotation: UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
                translation: Vector3::new(1.0, 2.0, 3.0),
            }),
        };
        let inv = g.inverted();
        assert_eq!(inv.inlier_matches, vec![[2, 1], [4, 3]]);
        let back = inv.inverted();
        assert!((back.h.unwrap() - g.h.unwrap()).norm() < 1e-12);
        let pose = back.cam2_from_cam1.unwrap();
        assert!((pose.translation - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
        assert_eq!(TwoViewConfig::from_id(9).unwrap(), TwoViewConfig::CalibratedRig);
        assert!(TwoViewConfig::from_id(10).is_err());
    }
}
