//! What the estimators need to know of a camera, as a trait, so that any camera
//! type (for example `crate::colmap::Camera`) can be verified; plus a small
//! SIMPLE_RADIAL / SIMPLE_PINHOLE camera implementing it.

use nalgebra::{Matrix2, Matrix3, Vector2};

/// A camera that maps pixels (COLMAP convention: the centre of the top-left pixel
/// is (0.5, 0.5)) to normalised image coordinates. `Sync`, because the
/// estimators of one pair run on several threads.
pub trait ImageToCamera: Sync {
    /// Image width in pixels.
    fn width(&self) -> usize;
    /// Image height in pixels.
    fn height(&self) -> usize;
    /// Whether the focal length is known (then the essential matrix is estimated).
    fn has_prior_focal_length(&self) -> bool;
    /// Normalised, undistorted image coordinates `(X/Z, Y/Z)` of a pixel.
    fn cam_from_img(&self, point: Vector2<f64>) -> Vector2<f64>;
    /// The pinhole calibration matrix `K` (distortion left out), as COLMAP's
    /// `CalibrationMatrix`; used to pass between E and F and to decompose H.
    fn calibration_matrix(&self) -> Matrix3<f64>;
    /// The database camera this is, if any: two images of one camera without
    /// a focal prior take COLMAP's shared-focal estimation.
    fn camera_id(&self) -> Option<u32> {
        None
    }

    /// The same camera with every focal length set to `focal` (COLMAP's
    /// `SetFocalLength`): the camera the shared-focal estimation found, whose
    /// rays give the pair's relative pose.
    fn with_focal_length(&self, focal: f64) -> Self
    where
        Self: Sized;

    /// Jacobian of [`ImageToCamera::cam_from_img`] at `point`: it turns the
    /// epipolar error in normalised coordinates into pixels. Central differences
    /// by default; cameras with a closed form override it.
    fn cam_from_img_jacobian(&self, point: Vector2<f64>) -> Matrix2<f64> {
        const STEP: f64 = 1e-2;
        let dx = Vector2::new(STEP, 0.0);
        let dy = Vector2::new(0.0, STEP);
        let col_x = (self.cam_from_img(point + dx) - self.cam_from_img(point - dx)) / (2.0 * STEP);
        let col_y = (self.cam_from_img(point + dy) - self.cam_from_img(point - dy)) / (2.0 * STEP);
        Matrix2::from_columns(&[col_x, col_y])
    }
}

/// COLMAP's SIMPLE_RADIAL camera (`f, cx, cy, k`); with `k = 0` it is SIMPLE_PINHOLE.
#[derive(Debug, Clone, PartialEq)]
pub struct SimpleRadialCamera {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Focal length in pixels.
    pub focal_length: f64,
    /// Principal point, pixels.
    pub principal_point: Vector2<f64>,
    /// Radial distortion `k`: `distorted = u (1 + k |u|^2)`.
    pub k: f64,
    /// Whether the focal length is a known prior.
    pub has_prior_focal_length: bool,
    /// The database camera it stands for; images of one camera share its focal.
    pub camera_id: Option<u32>,
}

impl SimpleRadialCamera {
    /// A pinhole camera with COLMAP's default principal point (the image centre).
    pub fn pinhole(width: usize, height: usize, focal_length: f64, has_prior_focal_length: bool) -> Self {
        Self {
            width,
            height,
            focal_length,
            principal_point: Vector2::new(width as f64 / 2.0, height as f64 / 2.0),
            k: 0.0,
            has_prior_focal_length,
            camera_id: None,
        }
    }

    /// Pixel of the normalised coordinates `u` (projection with distortion).
    pub fn img_from_cam(&self, u: Vector2<f64>) -> Vector2<f64> {
        u * (1.0 + self.k * u.norm_squared()) * self.focal_length + self.principal_point
    }
}

impl ImageToCamera for SimpleRadialCamera {
    fn width(&self) -> usize {
        self.width
    }

    fn height(&self) -> usize {
        self.height
    }

    fn has_prior_focal_length(&self) -> bool {
        self.has_prior_focal_length
    }

    fn camera_id(&self) -> Option<u32> {
        self.camera_id
    }

    fn with_focal_length(&self, focal: f64) -> Self {
        Self { focal_length: focal, ..self.clone() }
    }

    fn cam_from_img(&self, point: Vector2<f64>) -> Vector2<f64> {
        let distorted = (point - self.principal_point) / self.focal_length;
        if self.k == 0.0 {
            return distorted;
        }
        // Fixed point of u = d / (1 + k |u|^2), which contracts for moderate distortion.
        let mut u = distorted;
        for _ in 0..100 {
            let next = distorted / (1.0 + self.k * u.norm_squared());
            let converged = (next - u).norm_squared() < 1e-30;
            u = next;
            if converged {
                break;
            }
        }
        u
    }

    fn calibration_matrix(&self) -> Matrix3<f64> {
        let (f, c) = (self.focal_length, self.principal_point);
        Matrix3::new(f, 0.0, c.x, 0.0, f, c.y, 0.0, 0.0, 1.0)
    }

    fn cam_from_img_jacobian(&self, point: Vector2<f64>) -> Matrix2<f64> {
        if self.k != 0.0 {
            // The inverse of the distortion Jacobian at the undistorted point.
            let u = self.cam_from_img(point);
            let s = 1.0 + self.k * u.norm_squared();
            let distortion = Matrix2::identity() * s + u * u.transpose() * (2.0 * self.k);
            let inverse = distortion.try_inverse().unwrap_or_else(Matrix2::identity);
            return inverse / self.focal_length;
        }
        Matrix2::identity() / self.focal_length
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistortion_inverts_distortion_and_jacobian_matches_differences() {
        let camera = SimpleRadialCamera { k: -0.08, ..SimpleRadialCamera::pinhole(640, 480, 500.0, true) };
        let u = Vector2::new(0.3, -0.25);
        let pixel = camera.img_from_cam(u);
        assert!((camera.cam_from_img(pixel) - u).norm() < 1e-12);
        let analytic = camera.cam_from_img_jacobian(pixel);
        let step = 1e-3;
        let numeric = Matrix2::from_columns(&[
            (camera.cam_from_img(pixel + Vector2::x() * step) - camera.cam_from_img(pixel - Vector2::x() * step)) / (2.0 * step),
            (camera.cam_from_img(pixel + Vector2::y() * step) - camera.cam_from_img(pixel - Vector2::y() * step)) / (2.0 * step),
        ]);
        assert!((analytic - numeric).norm() < 1e-9, "{analytic} vs {numeric}");
    }
}
