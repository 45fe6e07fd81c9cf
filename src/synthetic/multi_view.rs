//! A synthetic multi-view scene with RDD-like features, written into a
//! COLMAP database: what tests and benchmarks of `match` use instead of
//! photographs (no network, no model, known ground truth).
//!
//! 3D points fill a box (or a plane); cameras stand on an arc around it, looking at its
//! centre, each with its own calibrated camera (SIMPLE_RADIAL and PINHOLE
//! alternately, prior focal length). Each camera sees each point with
//! probability `visibility`; a seen point gives a keypoint at its projection
//! plus Gaussian pixel noise, and a descriptor that is the point's own unit
//! descriptor plus Gaussian noise, renormalised. Outliers (keypoints at
//! random positions with random descriptors) make up `outlier_ratio` of each
//! image's keypoints. Keypoints are shuffled, so indices carry no hint.
use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::colmap::{self, Camera, CameraModel, CameraRef, Database, Descriptors, ImageId};
use crate::geometry::Rigid3;
use crate::random::standard_normal;

/// The feature model recorded for synthetic scenes (no network made them).
pub const SYNTHETIC_FEATURE_MODEL: &str = "synthetic";

/// The shape of a synthetic scene.
#[derive(Clone, Debug)]
pub struct MultiViewSpec {
    pub num_cameras: usize,
    pub num_points: usize,
    /// Probability that a camera sees a point (within its window).
    pub visibility: f64,
    /// Each point faces one direction of the arc and is seen only from
    /// cameras within half this angle (degrees) of it; 360 for everywhere.
    /// Narrow windows make neighbours on the arc overlap more than distant
    /// cameras, as in a real collection (what retrieval needs).
    pub visibility_window_degrees: f64,
    /// Fraction of each image's keypoints that are outliers.
    pub outlier_ratio: f64,
    /// Fraction of the outliers that carry (a noisy copy of) the descriptor
    /// of a random 3D point, as repeated texture does: they make wrong
    /// matches that only geometric verification removes.
    pub repeated_ratio: f64,
    /// Standard deviation of the keypoint noise, pixels.
    pub noise_px: f64,
    /// Norm (in expectation) of the noise added to a point's descriptor.
    pub descriptor_noise: f64,
    pub dim: usize,
    pub width: u32,
    pub height: u32,
    pub focal_length: f64,
    /// The angle (degrees) of the arc the cameras stand on.
    pub arc_degrees: f64,
    /// Half the depth of the point box along the arc's axis: 0 makes the
    /// scene a plane facing the cameras (PLANAR pairs).
    pub half_depth: f64,
    /// Whether the cameras' focal lengths count as known (E, not F).
    pub prior_focal_length: bool,
    pub seed: u64,
}

impl Default for MultiViewSpec {
    fn default() -> Self {
        MultiViewSpec {
            num_cameras: 10,
            num_points: 1500,
            visibility: 0.85,
            visibility_window_degrees: 360.0,
            outlier_ratio: 0.2,
            repeated_ratio: 0.0,
            noise_px: 0.5,
            descriptor_noise: 0.3,
            dim: 256,
            width: 1024,
            height: 768,
            focal_length: 1000.0,
            arc_degrees: 80.0,
            half_depth: 1.5,
            prior_focal_length: true,
            seed: 0,
        }
    }
}

/// One image of the scene.
#[derive(Clone, Debug)]
pub struct SceneView {
    pub name: String,
    pub camera: Camera,
    /// The ground-truth pose, world to camera (COLMAP's `cam_from_world`).
    pub cam_from_world: Rigid3,
    /// COLMAP pixel coordinates.
    pub keypoints: Vec<[f32; 2]>,
    /// Unit rows of `dim` values, one a keypoint.
    pub descriptors: Vec<f32>,
    /// The 3D point of each keypoint; `None` for an outlier.
    pub point_ids: Vec<Option<usize>>,
}

/// A generated scene.
#[derive(Clone, Debug)]
pub struct MultiViewScene {
    pub views: Vec<SceneView>,
    pub dim: usize,
}

impl MultiViewScene {
    /// Generates the scene of `spec` (deterministic for a seed).
    pub fn generate(spec: &MultiViewSpec) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
        let points: Vec<Point3<f64>> = (0..spec.num_points)
            .map(|_| Point3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.0..1.0), spec.half_depth * rng.random_range(-1.0..1.0)))
            .collect();
        let point_descriptors: Vec<Vec<f32>> = (0..spec.num_points).map(|_| unit_gaussian(&mut rng, spec.dim)).collect();
        let half_arc = spec.arc_degrees / 2.0;
        let facing: Vec<f64> = (0..spec.num_points).map(|_| rng.random_range(-half_arc..=half_arc)).collect();
        let views = (0..spec.num_cameras).map(|k| view(spec, k, &points, &point_descriptors, &facing, &mut rng)).collect();
        MultiViewScene { views, dim: spec.dim }
    }

    /// Writes every view (camera, image, keypoints, descriptors) into `db`;
    /// returns the image ids, in view order.
    pub fn write(&self, db: &Database) -> colmap::Result<Vec<ImageId>> {
        self.views
            .iter()
            .map(|v| {
                let descriptors = Descriptors::new(self.dim, v.descriptors.clone())?;
                let (_, id) =
                    db.add_image_with_features(&v.name, CameraRef::New(&v.camera), &v.keypoints, &descriptors, SYNTHETIC_FEATURE_MODEL)?;
                Ok(id)
            })
            .collect()
    }
}

/// Camera `k`: on the arc at distance 5 from the box centre, a little above
/// or below it, looking at the centre.
fn view(
    spec: &MultiViewSpec,
    k: usize,
    points: &[Point3<f64>],
    point_descriptors: &[Vec<f32>],
    facing: &[f64],
    rng: &mut ChaCha8Rng,
) -> SceneView {
    let fraction = if spec.num_cameras > 1 { k as f64 / (spec.num_cameras - 1) as f64 - 0.5 } else { 0.0 };
    let angle_degrees = fraction * spec.arc_degrees;
    let angle = angle_degrees.to_radians();
    let centre = Vector3::new(5.0 * angle.sin(), rng.random_range(-0.5..0.5), -5.0 * angle.cos());
    let world_from_cam = UnitQuaternion::face_towards(&-centre, &Vector3::y());
    let rotation = world_from_cam.inverse();
    let cam_from_world = Rigid3::from_parts((-(rotation * centre)).into(), rotation);
    let camera = camera(spec, k);

    let mut keypoints = Vec::new();
    let mut descriptors = Vec::new();
    let mut point_ids = Vec::new();
    for (id, point) in points.iter().enumerate() {
        if !rng.random_bool(spec.visibility) || (facing[id] - angle_degrees).abs() > spec.visibility_window_degrees / 2.0 {
            continue;
        }
        let p = rotation * point.coords + cam_from_world.translation.vector;
        let Some([x, y]) = camera.img_from_cam([p.x, p.y, p.z]) else { continue };
        let (x, y) = (x + spec.noise_px * standard_normal(rng), y + spec.noise_px * standard_normal(rng));
        if !(0.0..spec.width as f64).contains(&x) || !(0.0..spec.height as f64).contains(&y) {
            continue;
        }
        keypoints.push([x as f32, y as f32]);
        descriptors.push(noisy(rng, &point_descriptors[id], spec.descriptor_noise));
        point_ids.push(Some(id));
    }
    let outliers = (keypoints.len() as f64 * spec.outlier_ratio / (1.0 - spec.outlier_ratio)).round() as usize;
    for _ in 0..outliers {
        keypoints.push([rng.random_range(0.0..spec.width as f32), rng.random_range(0.0..spec.height as f32)]);
        let repeated = spec.repeated_ratio > 0.0 && rng.random_bool(spec.repeated_ratio);
        descriptors.push(if repeated {
            let copied = rng.random_range(0..points.len());
            noisy(rng, &point_descriptors[copied], spec.descriptor_noise)
        } else {
            unit_gaussian(rng, spec.dim)
        });
        point_ids.push(None);
    }
    let mut order: Vec<usize> = (0..keypoints.len()).collect();
    order.shuffle(rng);
    SceneView {
        name: format!("view_{k:03}.png"),
        camera,
        cam_from_world,
        keypoints: order.iter().map(|&i| keypoints[i]).collect(),
        descriptors: order.iter().flat_map(|&i| descriptors[i].iter().copied()).collect(),
        point_ids: order.iter().map(|&i| point_ids[i]).collect(),
    }
}

/// SIMPLE_RADIAL (slight barrel distortion) for even views, PINHOLE (two
/// slightly different focal lengths) for odd ones.
fn camera(spec: &MultiViewSpec, k: usize) -> Camera {
    let (w, h, f) = (spec.width, spec.height, spec.focal_length);
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let (model, params) = if k.is_multiple_of(2) {
        (CameraModel::SimpleRadial, vec![f, cx, cy, -0.02])
    } else {
        (CameraModel::Pinhole, vec![f, f * 1.002, cx, cy])
    };
    let mut camera = Camera::with_params(model, w, h, params).expect("the layouts of SIMPLE_RADIAL and PINHOLE");
    camera.has_prior_focal_length = spec.prior_focal_length;
    camera
}

/// A random direction of `dim` values.
fn unit_gaussian(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
    normalised((0..dim).map(|_| standard_normal(rng) as f32).collect())
}

/// `base` plus noise of expected norm `noise`, renormalised.
fn noisy(rng: &mut ChaCha8Rng, base: &[f32], noise: f64) -> Vec<f32> {
    let sigma = (noise / (base.len() as f64).sqrt()) as f32;
    normalised(base.iter().map(|&x| x + sigma * standard_normal(rng) as f32).collect())
}

fn normalised(mut v: Vec<f32>) -> Vec<f32> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    v.iter_mut().for_each(|x| *x /= norm);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keypoints_are_noisy_projections_and_outliers_are_a_fifth() {
        let spec = MultiViewSpec { num_cameras: 3, num_points: 400, ..Default::default() };
        let scene = MultiViewScene::generate(&spec);
        for view in &scene.views {
            let outliers = view.point_ids.iter().filter(|p| p.is_none()).count() as f64;
            assert!((outliers / view.keypoints.len() as f64 - 0.2).abs() < 0.01);
            assert_eq!(view.descriptors.len(), view.keypoints.len() * 256);
            // The camera looks at the box: the centre projects to the image centre.
            let c = view.cam_from_world.translation.vector;
            let [x, y] = view.camera.img_from_cam([c.x, c.y, c.z]).unwrap();
            assert!((x - 512.0).abs() < 1e-6 && (y - 384.0).abs() < 1e-6, "{x} {y}");
        }
        let again = MultiViewScene::generate(&spec);
        assert_eq!(again.views[2].keypoints, scene.views[2].keypoints);
    }
}
