//! A COLMAP camera: model, image size and intrinsic parameters
//! (COLMAP's `Camera` in `src/colmap/scene/camera.h`).
use super::camera_model::CameraModel;
use super::error::{ColmapError, Result};
use super::projection;

/// COLMAP's `camera_t`: the `cameras.camera_id` column.
pub type CameraId = u32;

/// One row of COLMAP's `cameras` table.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    /// Database id; 0 until the camera is written (COLMAP ids start at 1).
    pub camera_id: CameraId,
    pub model: CameraModel,
    pub width: u32,
    pub height: u32,
    /// Parameters in the model's order ([`CameraModel::params_info`]).
    pub params: Vec<f64>,
    /// Whether the focal length is known (from EXIF or the user) rather than
    /// guessed; COLMAP's mapper trusts it for the initial pair.
    pub has_prior_focal_length: bool,
}

impl Camera {
    /// COLMAP's `Camera::CreateFromModelId` (3.8: `InitializeWithId`): the
    /// focal length(s) set to `focal_length`, the principal point at the image
    /// centre, the model's initial distortion (zero for most models).
    /// `has_prior_focal_length` starts false; set it when the focal is known.
    pub fn with_focal_length(model: CameraModel, focal_length: f64, width: u32, height: u32) -> Self {
        Camera {
            camera_id: 0,
            model,
            width,
            height,
            params: model.initial_params(focal_length, width, height),
            has_prior_focal_length: false,
        }
    }

    /// A camera with explicit parameters (COLMAP's `--ImageReader.camera_params`),
    /// checked against the model's layout. The focal length counts as known.
    pub fn with_params(model: CameraModel, width: u32, height: u32, params: Vec<f64>) -> Result<Self> {
        check_params(model, &params)?;
        Ok(Camera { camera_id: 0, model, width, height, params, has_prior_focal_length: true })
    }

    /// Mean of the focal lengths in pixels (COLMAP's `MeanFocalLength`);
    /// `None` for the spherical model, which has none.
    pub fn mean_focal_length(&self) -> Option<f64> {
        let idxs = self.model.focal_length_idxs();
        (!idxs.is_empty()).then(|| idxs.iter().map(|&i| self.params[i]).sum::<f64>() / idxs.len() as f64)
    }

    /// Principal point in pixels.
    pub fn principal_point(&self) -> Option<[f64; 2]> {
        match self.model.principal_point_idxs() {
            [x, y] => Some([self.params[*x], self.params[*y]]),
            _ => None,
        }
    }

    /// Pixel (origin at the top-left image corner, pixel centres at +0.5) to
    /// the normalised camera plane, undistorting as COLMAP does. `None` when
    /// the model cannot lift the point (e.g. the undistortion diverges).
    pub fn cam_from_img(&self, xy: [f64; 2]) -> Option<[f64; 2]> {
        projection::cam_from_img(self.model, &self.params, xy)
    }

    /// Camera-frame point (u, v, w) to pixel coordinates; `None` for points
    /// behind the camera (COLMAP's cheirality check) or not projectable.
    pub fn img_from_cam(&self, uvw: [f64; 3]) -> Option<[f64; 2]> {
        projection::img_from_cam(self.model, &self.params, uvw, true)
    }

    /// A pixel threshold in normalised-plane units (COLMAP's
    /// `CamFromImgThreshold` for perspective models).
    pub fn cam_from_img_threshold(&self, pixels: f64) -> Option<f64> {
        self.mean_focal_length().map(|f| pixels / f)
    }

    /// Check that the parameter count fits the model (COLMAP's `VerifyParams`).
    pub fn verify_params(&self) -> Result<()> {
        check_params(self.model, &self.params)
    }
}

fn check_params(model: CameraModel, params: &[f64]) -> Result<()> {
    if params.len() == model.num_params() {
        Ok(())
    } else {
        Err(ColmapError::CameraParams { model: model.name(), expected: model.num_params(), info: model.params_info(), got: params.len() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initialised_like_colmap() {
        let cam = Camera::with_focal_length(CameraModel::SimpleRadial, 1699.2, 1416, 1064);
        assert_eq!(cam.params, vec![1699.2, 708.0, 532.0, 0.0]);
        assert_eq!(cam.mean_focal_length(), Some(1699.2));
        assert_eq!(cam.principal_point(), Some([708.0, 532.0]));
        assert!(!cam.has_prior_focal_length);
        let pinhole = Camera::with_params(CameraModel::Pinhole, 10, 10, vec![4.0, 6.0, 5.0, 5.0]).unwrap();
        assert_eq!(pinhole.mean_focal_length(), Some(5.0));
        assert!(Camera::with_params(CameraModel::Pinhole, 10, 10, vec![4.0]).is_err());
    }

    #[test]
    fn centre_pixel_is_on_the_optical_axis() {
        let cam = Camera::with_focal_length(CameraModel::OpenCv, 800.0, 640, 480);
        assert_eq!(cam.cam_from_img([320.0, 240.0]), Some([0.0, 0.0]));
        assert_eq!(cam.img_from_cam([0.0, 0.0, 3.0]), Some([320.0, 240.0]));
        assert_eq!(cam.cam_from_img_threshold(4.0), Some(0.005));
    }
}
