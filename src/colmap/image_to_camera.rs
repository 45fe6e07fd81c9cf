//! A COLMAP [`Camera`] as the geometric verifier sees it: the
//! [`ImageToCamera`] trait of `crate::geometry`, so that database cameras of
//! every model are verified with their own undistortion.
use nalgebra::{Matrix2, Matrix3, Vector2};

use super::camera::Camera;
use super::camera_model::CameraModel;
use crate::geometry::ImageToCamera;

impl ImageToCamera for Camera {
    fn width(&self) -> usize {
        self.width as usize
    }

    fn height(&self) -> usize {
        self.height as usize
    }

    fn has_prior_focal_length(&self) -> bool {
        self.has_prior_focal_length
    }

    /// A pixel the model cannot lift (diverging undistortion) becomes NaN,
    /// which no residual test accepts: the match is simply an outlier.
    fn cam_from_img(&self, point: Vector2<f64>) -> Vector2<f64> {
        match Camera::cam_from_img(self, [point.x, point.y]) {
            Some([u, v]) => Vector2::new(u, v),
            None => Vector2::repeat(f64::NAN),
        }
    }

    /// `None` before the camera is written (id 0), so that unsaved cameras never count as shared.
    fn camera_id(&self) -> Option<u32> {
        (self.camera_id != 0).then_some(self.camera_id)
    }

    fn with_focal_length(&self, focal: f64) -> Self {
        let mut camera = self.clone();
        for &i in self.model.focal_length_idxs() {
            camera.params[i] = focal;
        }
        camera
    }

    /// COLMAP's `Camera::CalibrationMatrix`: focal length(s) and principal
    /// point; identity for a model without them.
    fn calibration_matrix(&self) -> Matrix3<f64> {
        let (Some(f), Some([cx, cy])) = (self.model.focal_length_idxs().first(), self.principal_point()) else {
            return Matrix3::identity();
        };
        let fx = self.params[*f];
        let fy = self.params[*self.model.focal_length_idxs().last().unwrap_or(f)];
        Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
    }

    /// Closed form for the distortion-free models; numerical otherwise.
    fn cam_from_img_jacobian(&self, point: Vector2<f64>) -> Matrix2<f64> {
        if matches!(self.model, CameraModel::SimplePinhole | CameraModel::Pinhole) {
            let k = self.calibration_matrix();
            return Matrix2::new(1.0 / k[(0, 0)], 0.0, 0.0, 1.0 / k[(1, 1)]);
        }
        numerical_jacobian(self, point)
    }
}

/// Central differences of `cam_from_img` (the trait's default, which an
/// override cannot call).
fn numerical_jacobian(camera: &Camera, point: Vector2<f64>) -> Matrix2<f64> {
    const STEP: f64 = 1e-2;
    let at = |p: Vector2<f64>| ImageToCamera::cam_from_img(camera, p);
    let (dx, dy) = (Vector2::new(STEP, 0.0), Vector2::new(0.0, STEP));
    Matrix2::from_columns(&[(at(point + dx) - at(point - dx)) / (2.0 * STEP), (at(point + dy) - at(point - dy)) / (2.0 * STEP)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SimpleRadialCamera;

    #[test]
    fn agrees_with_the_geometry_modules_simple_radial_camera() {
        let ours = Camera::with_params(CameraModel::SimpleRadial, 640, 480, vec![500.0, 320.0, 240.0, -0.05]).unwrap();
        let reference = SimpleRadialCamera { k: -0.05, ..SimpleRadialCamera::pinhole(640, 480, 500.0, true) };
        for p in [Vector2::new(10.0, 20.0), Vector2::new(320.0, 240.0), Vector2::new(600.0, 470.0)] {
            let (a, b) = (ImageToCamera::cam_from_img(&ours, p), reference.cam_from_img(p));
            assert!((a - b).norm() < 1e-9, "{a} vs {b}");
            let (ja, jb) = (ours.cam_from_img_jacobian(p), reference.cam_from_img_jacobian(p));
            assert!((ja - jb).norm() < 1e-8, "{ja} vs {jb}");
        }
        assert_eq!(ours.calibration_matrix(), reference.calibration_matrix());
        assert!(ImageToCamera::has_prior_focal_length(&ours));
    }

    #[test]
    fn pinhole_has_two_focal_lengths() {
        let cam = Camera::with_params(CameraModel::Pinhole, 100, 80, vec![400.0, 500.0, 50.0, 40.0]).unwrap();
        assert_eq!(cam.calibration_matrix(), Matrix3::new(400.0, 0.0, 50.0, 0.0, 500.0, 40.0, 0.0, 0.0, 1.0));
        let j = cam.cam_from_img_jacobian(Vector2::new(3.0, 4.0));
        assert!((j - Matrix2::new(1.0 / 400.0, 0.0, 0.0, 1.0 / 500.0)).norm() < 1e-15);
        assert_eq!(ImageToCamera::cam_from_img(&cam, Vector2::new(450.0, 540.0)), Vector2::new(1.0, 1.0));
    }
}
