//! Relative pose of two views of which only the second is calibrated (COLMAP
//! 4.x's `RelativePoseOneSidedFocalEstimator`): the model (pose and the first
//! view's focal), its tangent Sampson error in pixels, and a
//! Levenberg-Marquardt refinement of pose and focal on the inliers. Points of
//! the first view are pixels relative to its principal point; those of the
//! second are its camera's normalised points with their undistortion Jacobians.
//!
//! As for the shared focal, the hypotheses differ from COLMAP's (it solves
//! 6-point samples): each 7-point fundamental matrix between the first view's
//! pixels and the second's normalised points is calibrated by the focal at
//! which it is closest to essential (here a linear equation) and then made
//! essential. The model, its scoring and its refinement are COLMAP's.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use super::essential::{essential_from_pose, pose_from_essential, sampson_error_squared_px, CamPoint};
use super::fundamental::fundamental_seven_point;
use super::levenberg_marquardt::minimise;
use super::pose::rigid_from_parts;
use super::ransac::Estimator;
use super::shared_focal::{focal_candidates, focal_weights, nearest_essential, FocalRefinement, MAX_REFINE_ITERATIONS};

/// An essential matrix with the focal length (pixels) of the first view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneSidedFocalModel {
    /// Essential matrix of the rays `(p / focal, 1)` of view 1 and view 2's normalised points.
    pub e: Matrix3<f64>,
    /// The first view's focal length in pixels.
    pub focal: f64,
}

/// A centred pixel of the first view as a normalised point of focal `focal`:
/// its Jacobian `1 / focal` makes the tangent Sampson error that view's pixels.
fn first_view_point(p: &Vector2<f64>, focal: f64) -> CamPoint {
    CamPoint::new(p.x / focal, p.y / focal, Matrix2::identity() / focal)
}

/// One-sided models from 7 correspondences (`x` centred pixels of view 1,
/// `y` normalised points of view 2): each fundamental matrix through them,
/// calibrated by every focal at which it is closest to essential.
pub fn one_sided_focal_seven_point(x: &[Vector2<f64>], y: &[CamPoint]) -> Vec<OneSidedFocalModel> {
    // In units of the pixels' mean distance from the principal point, w is of order one.
    let scale = x.iter().map(|p| p.norm()).sum::<f64>() / x.len() as f64;
    if !scale.is_finite() || scale <= 0.0 {
        return Vec::new();
    }
    let to_scaled = Matrix3::from_diagonal(&Vector3::new(scale, scale, 1.0));
    let normalised: Vec<Vector2<f64>> = y.iter().map(|q| q.normalized.xy()).collect();
    let (q0, q1) = focal_weights();
    let mut models = Vec::new();
    for f in fundamental_seven_point(x, &normalised) {
        // E = F K1: with G = F S, E^T E is similar to G^T G Q, Q = diag(1, 1, (s / f)^2).
        let g = f * to_scaled;
        let gram = g.transpose() * g;
        for w in focal_candidates(&[gram * q0, gram * q1]) {
            let focal = scale / w.sqrt();
            if let Some(e) = nearest_essential(&(f * Matrix3::from_diagonal(&Vector3::new(focal, focal, 1.0)))) {
                models.push(OneSidedFocalModel { e, focal });
            }
        }
    }
    models
}

/// Signed tangent Sampson residuals (pixels) of the pose `(rotation, t)` and `focal`.
fn residuals(rotation: &Matrix3<f64>, t: &Vector3<f64>, focal: f64, x: &[Vector2<f64>], y: &[CamPoint], out: &mut Vec<f64>) {
    let e = t.cross_matrix() * rotation;
    out.clear();
    out.extend(x.iter().zip(y).map(|(p, q)| {
        let p = first_view_point(p, focal);
        let signed = q.normalized.dot(&(e * p.normalized)).signum();
        sampson_error_squared_px(&e, &p, q).min(1e300).sqrt() * signed
    }));
}

/// Refines `model` on its inliers by minimising the tangent Sampson error
/// over pose and log focal; `None` when the model has no pose in front of the cameras.
pub fn refine_one_sided_focal(model: &OneSidedFocalModel, x: &[Vector2<f64>], y: &[CamPoint]) -> Option<OneSidedFocalModel> {
    if model.focal.is_nan() || model.focal <= 0.0 {
        return None;
    }
    let rays1: Vec<Vector3<f64>> = x.iter().map(|p| first_view_point(p, model.focal).ray).collect();
    let rays2: Vec<Vector3<f64>> = y.iter().map(|q| q.ray).collect();
    let (pose, valid) = pose_from_essential(&model.e, &rays1, &rays2)?;
    if valid.is_empty() {
        return None;
    }
    let start = (pose.rotation.to_rotation_matrix().into_inner(), pose.translation.vector, model.focal);
    let (rotation, t, focal) = minimise(&FocalRefinement { x, y, residuals }, start, MAX_REFINE_ITERATIONS);
    (focal.is_finite() && t.iter().all(|v| v.is_finite()))
        .then(|| OneSidedFocalModel { e: essential_from_pose(&rigid_from_parts(&rotation, &t)), focal })
}

/// The one-sided estimator of LO-RANSAC: 7-point samples, refinement on inliers.
#[derive(Debug, Default, Clone, Copy)]
pub struct OneSidedFocalEstimator;

impl Estimator for OneSidedFocalEstimator {
    type X = Vector2<f64>;
    type Y = CamPoint;
    type Model = OneSidedFocalModel;
    const MIN_NUM_SAMPLES: usize = 7;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[CamPoint], models: &mut Vec<OneSidedFocalModel>) {
        models.extend(one_sided_focal_seven_point(x, y));
    }

    fn local_fit(&mut self, x: &[Vector2<f64>], y: &[CamPoint], current: &OneSidedFocalModel, models: &mut Vec<OneSidedFocalModel>) {
        models.extend(refine_one_sided_focal(current, x, y));
    }

    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[CamPoint], model: &OneSidedFocalModel, out: &mut [f64]) {
        if model.focal.is_nan() || model.focal <= 0.0 {
            out.fill(f64::MAX);
            return;
        }
        for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
            *r = sampson_error_squared_px(&model.e, &first_view_point(p, model.focal), q);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::ransac::{LoRansac, RansacOptions};
    use crate::geometry::shared_focal::tests::{assert_finds_inliers_and_focal, e_distance, ransac_spec};
    use crate::geometry::ImageToCamera;
    use crate::synthetic::{TwoViewScene, TwoViewSpec};

    /// The scene's matches: view 1 as centred pixels, view 2 through its
    /// camera (its focal known), with the scene.
    fn one_sided(spec: &TwoViewSpec) -> (Vec<Vector2<f64>>, Vec<CamPoint>, TwoViewScene) {
        let scene = TwoViewScene::generate(spec);
        let k = scene.camera1.calibration_matrix();
        let c = Vector2::new(k[(0, 2)], k[(1, 2)]);
        let x = scene.matches.iter().map(|m| scene.points1[m[0] as usize] - c).collect();
        let y = scene
            .matches
            .iter()
            .map(|m| {
                let q = scene.points2[m[1] as usize];
                let u = scene.camera2.cam_from_img(q);
                CamPoint::new(u.x, u.y, scene.camera2.cam_from_img_jacobian(q))
            })
            .collect();
        (x, y, scene)
    }

    #[test]
    fn seven_points_of_a_noise_free_pair_give_the_first_views_focal_and_pose() {
        let spec = TwoViewSpec { num_inliers: 30, num_outliers: 0, noise_px: 0.0, seed: 3, ..Default::default() };
        let (x, y, scene) = one_sided(&spec);
        let truth = essential_from_pose(&scene.cam2_from_cam1);
        let models = one_sided_focal_seven_point(&x[..7], &y[..7]);
        let best = models.iter().min_by(|a, b| e_distance(&a.e, &truth).total_cmp(&e_distance(&b.e, &truth))).expect("a model");
        // Exact data: only rounding separates the solution from the truth.
        assert!((best.focal - spec.focal_length).abs() < 1e-6 * spec.focal_length, "focal {}", best.focal);
        assert!(e_distance(&best.e, &truth) < 1e-6, "E {} against {truth}", best.e);
        let worst =
            x.iter().zip(&y).map(|(p, q)| sampson_error_squared_px(&best.e, &first_view_point(p, best.focal), q)).fold(0.0, f64::max);
        assert!(worst < 1e-12, "largest squared Sampson error {worst} px^2 over all 30 points");
    }

    #[test]
    fn refinement_restores_a_perturbed_focal() {
        let spec = TwoViewSpec { num_inliers: 100, num_outliers: 0, noise_px: 0.0, seed: 4, ..Default::default() };
        let (x, y, scene) = one_sided(&spec);
        let truth = essential_from_pose(&scene.cam2_from_cam1);
        let refined = refine_one_sided_focal(&OneSidedFocalModel { e: truth, focal: spec.focal_length * 0.9 }, &x, &y).expect("refined");
        assert!((refined.focal - spec.focal_length).abs() < 1e-3 * spec.focal_length, "focal {}", refined.focal);
        assert!(e_distance(&refined.e, &truth) < 1e-3, "E {}", refined.e);
    }

    #[test]
    fn ransac_separates_inliers_from_outliers_and_finds_the_focal() {
        let (x, y, scene) = one_sided(&ransac_spec());
        let report = LoRansac::new(&RansacOptions::default(), OneSidedFocalEstimator, OneSidedFocalEstimator).estimate(&x, &y);
        assert!(report.success);
        let model = report.model.expect("a model");
        assert_finds_inliers_and_focal(&scene, &report.inlier_mask, model.focal, &model.e);
    }
}
