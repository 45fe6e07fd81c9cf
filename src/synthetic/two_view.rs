//! Synthetic two-view scenes with a known relative pose, for the estimator tests,
//! the comparison against pycolmap and the benchmarks.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::{FeatureMatch, Rigid3, SimpleRadialCamera};
use crate::random::standard_normal;

/// What the inlier points look like.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    /// Points spread in depth, camera translated and rotated.
    General,
    /// Points on one plane, camera translated and rotated.
    Planar,
    /// Camera only rotated (no translation).
    Rotation,
}

/// Parameters of a synthetic scene.
#[derive(Debug, Clone)]
pub struct TwoViewSpec {
    /// Geometry of the inliers.
    pub kind: SceneKind,
    /// Number of inlier matches.
    pub num_inliers: usize,
    /// Number of outlier matches (random pixels in both images).
    pub num_outliers: usize,
    /// Standard deviation of the Gaussian pixel noise.
    pub noise_px: f64,
    /// Image size (both cameras).
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Focal length of both cameras, pixels.
    pub focal_length: f64,
    /// Whether the cameras carry a prior focal length.
    pub has_prior_focal_length: bool,
    /// Seed of the scene's random numbers.
    pub seed: u64,
}

impl Default for TwoViewSpec {
    fn default() -> Self {
        Self {
            kind: SceneKind::General,
            num_inliers: 700,
            num_outliers: 300,
            noise_px: 1.0,
            width: 1600,
            height: 1200,
            focal_length: 1400.0,
            has_prior_focal_length: true,
            seed: 0,
        }
    }
}

/// A generated pair: cameras, keypoints, matches and the ground truth.
#[derive(Debug, Clone)]
pub struct TwoViewScene {
    /// Camera of image 1.
    pub camera1: SimpleRadialCamera,
    /// Camera of image 2.
    pub camera2: SimpleRadialCamera,
    /// Keypoints of image 1, pixels.
    pub points1: Vec<Vector2<f64>>,
    /// Keypoints of image 2, pixels.
    pub points2: Vec<Vector2<f64>>,
    /// Matches `[i, i]`, in shuffled order of inliers and outliers.
    pub matches: Vec<FeatureMatch>,
    /// Per match: whether it is a true (inlier) correspondence.
    pub is_inlier: Vec<bool>,
    /// The true relative pose (unit translation, zero for a rotation).
    pub cam2_from_cam1: Rigid3,
}

fn random_pose(kind: SceneKind, rng: &mut ChaCha8Rng) -> (Matrix3<f64>, Vector3<f64>) {
    let axis = Vector3::new(standard_normal(rng), standard_normal(rng), standard_normal(rng)).normalize();
    let angle = rng.random_range(5f64..15.0).to_radians();
    let rotation = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).into_inner();
    let translation = match kind {
        SceneKind::Rotation => Vector3::zeros(),
        _ => {
            // Mostly sideways, as a photographer walking around a scene.
            Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3)).normalize()
        }
    };
    (rotation, translation)
}

impl TwoViewScene {
    /// Generates the scene; inlier points are seen by both cameras.
    pub fn generate(spec: &TwoViewSpec) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let camera = SimpleRadialCamera::pinhole(spec.width, spec.height, spec.focal_length, spec.has_prior_focal_length);
        let (rotation, translation) = random_pose(spec.kind, &mut rng);
        let (w, h) = (spec.width as f64, spec.height as f64);
        let k_inv = camera.calibration_matrix_inverse();
        let plane_normal = Vector3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), 1.0).normalize();
        let mut correspondences = Vec::with_capacity(spec.num_inliers + spec.num_outliers);
        while correspondences.len() < spec.num_inliers {
            let pixel = Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            let ray = k_inv * pixel.push(1.0);
            let depth = match spec.kind {
                SceneKind::Planar => 6.0 / plane_normal.dot(&ray),
                _ => rng.random_range(2.5..6.0),
            };
            let in_cam2 = rotation * (ray * depth) + translation;
            if in_cam2.z <= 0.1 {
                continue;
            }
            let projected = camera.img_from_cam(in_cam2.xy() / in_cam2.z);
            if !(0.0..w).contains(&projected.x) || !(0.0..h).contains(&projected.y) {
                continue;
            }
            let noise = |rng: &mut ChaCha8Rng| Vector2::new(standard_normal(rng), standard_normal(rng)) * spec.noise_px;
            let p1 = pixel + noise(&mut rng);
            let p2 = projected + noise(&mut rng);
            correspondences.push((p1, p2, true));
        }
        for _ in 0..spec.num_outliers {
            let p1 = Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            let p2 = Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
            correspondences.push((p1, p2, false));
        }
        // Shuffle so that estimators cannot profit from the order.
        for i in (1..correspondences.len()).rev() {
            correspondences.swap(i, rng.random_range(0..=i));
        }
        let cam2_from_cam1 =
            Rigid3::from_parts(translation.into(), UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation)));
        TwoViewScene {
            camera1: camera.clone(),
            camera2: camera,
            points1: correspondences.iter().map(|c| c.0).collect(),
            points2: correspondences.iter().map(|c| c.1).collect(),
            matches: (0..correspondences.len() as u32).map(|i| [i, i]).collect(),
            is_inlier: correspondences.iter().map(|c| c.2).collect(),
            cam2_from_cam1,
        }
    }
}

impl SimpleRadialCamera {
    fn calibration_matrix_inverse(&self) -> Matrix3<f64> {
        let (f, c) = (self.focal_length, self.principal_point);
        Matrix3::new(1.0 / f, 0.0, -c.x / f, 0.0, 1.0 / f, -c.y / f, 0.0, 0.0, 1.0)
    }
}
