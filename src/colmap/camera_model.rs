//! COLMAP's camera models: ids, names and parameter layouts
//! (`src/colmap/sensor/models.h`).
//!
//! The ids are what the `cameras.model` column stores; they must never change.
//! COLMAP 3.8 knows ids 0..=10; COLMAP 4 adds 11..=17.
use super::error::{ColmapError, Result};

/// One of COLMAP's camera models. The discriminant is COLMAP's model id.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraModel {
    SimplePinhole = 0,
    Pinhole = 1,
    SimpleRadial = 2,
    Radial = 3,
    OpenCv = 4,
    OpenCvFisheye = 5,
    FullOpenCv = 6,
    Fov = 7,
    SimpleRadialFisheye = 8,
    RadialFisheye = 9,
    ThinPrismFisheye = 10,
    RadTanThinPrismFisheye = 11,
    SimpleDivision = 12,
    Division = 13,
    SimpleFisheye = 14,
    Fisheye = 15,
    Eucm = 16,
    Equirectangular = 17,
}

/// The parameter layout of a model, as in `models.h`: focal lengths first,
/// then the principal point, then the extra (distortion) parameters.
struct Layout {
    name: &'static str,
    params_info: &'static str,
    num_focal: usize,
    num_principal_point: usize,
    /// Initial values of the extra parameters (`InitializeParams`): zero for
    /// most models, but FOV starts at omega = 0.01 and EUCM at (0, 1).
    extra_init: &'static [f64],
}

const fn layout(name: &'static str, params_info: &'static str, num_focal: usize, extra_init: &'static [f64]) -> Layout {
    Layout { name, params_info, num_focal, num_principal_point: 2, extra_init }
}

impl CameraModel {
    /// Every model, in id order.
    pub const ALL: [CameraModel; 18] = [
        Self::SimplePinhole,
        Self::Pinhole,
        Self::SimpleRadial,
        Self::Radial,
        Self::OpenCv,
        Self::OpenCvFisheye,
        Self::FullOpenCv,
        Self::Fov,
        Self::SimpleRadialFisheye,
        Self::RadialFisheye,
        Self::ThinPrismFisheye,
        Self::RadTanThinPrismFisheye,
        Self::SimpleDivision,
        Self::Division,
        Self::SimpleFisheye,
        Self::Fisheye,
        Self::Eucm,
        Self::Equirectangular,
    ];

    fn layout(self) -> Layout {
        use CameraModel::*;
        match self {
            SimplePinhole => layout("SIMPLE_PINHOLE", "f, cx, cy", 1, &[]),
            Pinhole => layout("PINHOLE", "fx, fy, cx, cy", 2, &[]),
            SimpleRadial => layout("SIMPLE_RADIAL", "f, cx, cy, k", 1, &[0.0]),
            Radial => layout("RADIAL", "f, cx, cy, k1, k2", 1, &[0.0; 2]),
            OpenCv => layout("OPENCV", "fx, fy, cx, cy, k1, k2, p1, p2", 2, &[0.0; 4]),
            OpenCvFisheye => layout("OPENCV_FISHEYE", "fx, fy, cx, cy, k1, k2, k3, k4", 2, &[0.0; 4]),
            FullOpenCv => layout("FULL_OPENCV", "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6", 2, &[0.0; 8]),
            Fov => layout("FOV", "fx, fy, cx, cy, omega", 2, &[1e-2]),
            SimpleRadialFisheye => layout("SIMPLE_RADIAL_FISHEYE", "f, cx, cy, k", 1, &[0.0]),
            RadialFisheye => layout("RADIAL_FISHEYE", "f, cx, cy, k1, k2", 1, &[0.0; 2]),
            ThinPrismFisheye => layout("THIN_PRISM_FISHEYE", "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, sx1, sy1", 2, &[0.0; 8]),
            RadTanThinPrismFisheye => {
                layout("RAD_TAN_THIN_PRISM_FISHEYE", "fx, fy, cx, cy, k0, k1, k2, k3, k4, k5, p0, p1, s0, s1, s2, s3", 2, &[0.0; 12])
            }
            SimpleDivision => layout("SIMPLE_DIVISION", "f, cx, cy, k", 1, &[0.0]),
            Division => layout("DIVISION", "fx, fy, cx, cy, k", 2, &[0.0]),
            SimpleFisheye => layout("SIMPLE_FISHEYE", "f, cx, cy", 1, &[]),
            Fisheye => layout("FISHEYE", "fx, fy, cx, cy", 2, &[]),
            Eucm => layout("EUCM", "fx, fy, cx, cy, alpha, beta", 2, &[0.0, 1.0]),
            // A spherical model: its two parameters are the image size, not
            // a focal length and principal point.
            Equirectangular => {
                Layout { name: "EQUIRECTANGULAR", params_info: "w,h", num_focal: 0, num_principal_point: 0, extra_init: &[] }
            }
        }
    }

    /// COLMAP's model id (the `cameras.model` column).
    pub fn id(self) -> i64 {
        self as i64
    }

    /// The model with COLMAP id `id`.
    pub fn from_id(id: i64) -> Result<Self> {
        Self::ALL.into_iter().find(|m| m.id() == id).ok_or_else(|| ColmapError::UnknownCameraModel(format!("id {id}")))
    }

    /// COLMAP's model name, e.g. `SIMPLE_RADIAL`.
    pub fn name(self) -> &'static str {
        self.layout().name
    }

    /// The model named `name` (COLMAP's spelling, case-insensitive).
    pub fn from_name(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(name.trim()))
            .ok_or_else(|| ColmapError::UnknownCameraModel(name.to_string()))
    }

    /// The parameter names in storage order, e.g. `f, cx, cy, k`.
    pub fn params_info(self) -> &'static str {
        self.layout().params_info
    }

    /// Number of parameters in the `cameras.params` blob.
    pub fn num_params(self) -> usize {
        let l = self.layout();
        match self {
            CameraModel::Equirectangular => 2,
            _ => l.num_focal + l.num_principal_point + l.extra_init.len(),
        }
    }

    /// Indices of the focal length(s) in the parameter vector (empty for the
    /// spherical model).
    pub fn focal_length_idxs(self) -> &'static [usize] {
        match self.layout().num_focal {
            0 => &[],
            1 => &[0],
            _ => &[0, 1],
        }
    }

    /// Indices of the principal point in the parameter vector.
    pub fn principal_point_idxs(self) -> &'static [usize] {
        match self.layout().num_focal {
            0 => &[],
            1 => &[1, 2],
            _ => &[2, 3],
        }
    }

    /// Indices of the extra (distortion) parameters.
    pub fn extra_params_idxs(self) -> std::ops::Range<usize> {
        let start = self.layout().num_focal + self.layout().num_principal_point;
        start..start + self.layout().extra_init.len()
    }

    /// COLMAP's `InitializeParams`: every focal length set to `focal_length`,
    /// the principal point at the image centre, the model's initial extra
    /// parameters (for the spherical model: width, height).
    pub fn initial_params(self, focal_length: f64, width: u32, height: u32) -> Vec<f64> {
        let (w, h) = (f64::from(width), f64::from(height));
        if self == CameraModel::Equirectangular {
            return vec![w, h];
        }
        let l = self.layout();
        let mut params = vec![focal_length; l.num_focal];
        params.extend([w / 2.0, h / 2.0]);
        params.extend_from_slice(l.extra_init);
        params
    }

    /// Whether COLMAP 3.8 (the legacy schema's writer) knows this model.
    pub fn known_to_colmap_3(self) -> bool {
        self.id() <= CameraModel::ThinPrismFisheye.id()
    }

    /// Whether the model projects like a fisheye (equidistant angle first).
    pub(crate) fn is_fisheye(self) -> bool {
        use CameraModel::*;
        matches!(
            self,
            OpenCvFisheye | SimpleRadialFisheye | RadialFisheye | ThinPrismFisheye | RadTanThinPrismFisheye | SimpleFisheye | Fisheye
        )
    }
}

impl std::fmt::Display for CameraModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for CameraModel {
    type Err = ColmapError;
    fn from_str(s: &str) -> Result<Self> {
        Self::from_name(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names_round_trip() {
        for (i, m) in CameraModel::ALL.into_iter().enumerate() {
            assert_eq!(m.id(), i as i64);
            assert_eq!(CameraModel::from_id(m.id()).unwrap(), m);
            assert_eq!(CameraModel::from_name(m.name()).unwrap(), m);
            assert_eq!(m.params_info().split(',').count(), m.num_params(), "{m}");
            assert_eq!(m.initial_params(100.0, 640, 480).len(), m.num_params(), "{m}");
        }
        assert!(CameraModel::from_id(18).is_err());
        assert!(CameraModel::from_name("PINHOLE_X").is_err());
    }

    #[test]
    fn layouts_match_colmap() {
        assert_eq!(CameraModel::SimpleRadial.initial_params(1000.0, 640, 480), vec![1000.0, 320.0, 240.0, 0.0]);
        assert_eq!(CameraModel::Fov.initial_params(10.0, 2, 4), vec![10.0, 10.0, 1.0, 2.0, 0.01]);
        assert_eq!(CameraModel::Eucm.initial_params(10.0, 2, 4), vec![10.0, 10.0, 1.0, 2.0, 0.0, 1.0]);
        assert_eq!(CameraModel::FullOpenCv.num_params(), 12);
        assert_eq!(CameraModel::RadTanThinPrismFisheye.num_params(), 16);
        assert_eq!(CameraModel::OpenCv.extra_params_idxs(), 4..8);
        assert_eq!(CameraModel::Radial.principal_point_idxs(), &[1, 2]);
        assert!(CameraModel::ThinPrismFisheye.known_to_colmap_3());
        assert!(!CameraModel::RadTanThinPrismFisheye.known_to_colmap_3());
    }
}
