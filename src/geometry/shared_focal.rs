//! Relative pose of two views that share one unknown focal length (COLMAP
//! 4.x's `RelativePoseSharedFocalEstimator`): the model (pose and focal), its
//! pixel Sampson error of `F = K^-1 E K^-1`, and a Levenberg-Marquardt
//! refinement of pose and focal on the inliers. Points are pixels relative to
//! the principal point.
//!
//! The hypotheses differ from COLMAP's: it solves 6-point samples directly (up
//! to 15 solutions of a polynomial system through an eigenproblem), here each
//! 7-point fundamental matrix is calibrated by the focal at which it is
//! closest to essential and then made essential, a cubic and a quintic per
//! sample. LO-RANSAC counts its trials for samples of 7. What decides the
//! inliers (the model, its scoring and its refinement) is COLMAP's.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::essential::{essential_from_pose, perturb_pose, pose_from_essential, tangent_basis};
use super::fundamental::{fundamental_seven_point, sampson_error_squared};
use super::levenberg_marquardt::{minimise, numerical_normal_equations, LeastSquares};
use super::polynomial::{accumulate, multiply, real_roots};
use super::pose::{rigid_from_parts, Rigid3};
use super::ransac::Estimator;

/// An essential matrix with the focal length (pixels) that calibrates both views.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SharedFocalModel {
    /// Essential matrix of the calibrated rays `(p / focal, 1)`.
    pub e: Matrix3<f64>,
    /// The shared focal length in pixels.
    pub focal: f64,
}

impl SharedFocalModel {
    /// The fundamental matrix of the centred pixels.
    pub fn fundamental(&self) -> Matrix3<f64> {
        let k_inv = Matrix3::from_diagonal(&Vector3::new(1.0 / self.focal, 1.0 / self.focal, 1.0));
        k_inv * self.e * k_inv
    }
}

/// Bound on the sweeps of a 3x3 SVD: its Jacobi iteration converges in a few,
/// and nalgebra's default (no bound) never returns on non-finite input.
const MAX_SVD_SWEEPS: usize = 100;

/// The essential matrix nearest `m` (singular values set to 1, 1, 0).
pub(super) fn nearest_essential(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = m.try_svd(true, true, f64::EPSILON, MAX_SVD_SWEEPS)?;
    let mut unit = Vector3::repeat(1.0);
    unit[svd.singular_values.imin()] = 0.0;
    Some(svd.u? * Matrix3::from_diagonal(&unit) * svd.v_t?)
}

/// Ascending coefficients of a polynomial's derivative.
fn derivative(p: &[f64]) -> Vec<f64> {
    p.iter().enumerate().skip(1).map(|(i, c)| i as f64 * c).collect()
}

fn evaluate(p: &[f64], w: f64) -> f64 {
    p.iter().rev().fold(0.0, |acc, c| acc * w + c)
}

/// The values `w = 1 / f^2` at which `K F K` (`K = diag(f, f, 1)`) comes
/// closest to an essential matrix: the local minima over `w > 0` of
/// `((s1^2 - s2^2) / (s1^2 + s2^2))^2`, `s1, s2` its non-zero singular values.
/// With `Q = diag(1, 1, w)`, `A = F Q F^T Q` has the eigenvalues `s1^2, s2^2`
/// (up to a common factor).
fn essential_focal_candidates(f: &Matrix3<f64>) -> Vec<f64> {
    let (q0, q1) = focal_weights();
    let (b0, b1) = (f * q0 * f.transpose(), f * q1 * f.transpose());
    focal_candidates(&[b0 * q0, b1 * q0 + b0 * q1, b1 * q1])
}

/// `diag(1, 1, 0)` and `diag(0, 0, 1)`: `Q = diag(1, 1, w)` is `q0 + w q1`.
pub(super) fn focal_weights() -> (Matrix3<f64>, Matrix3<f64>) {
    (Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)), Matrix3::from_diagonal(&Vector3::new(0.0, 0.0, 1.0)))
}

/// The `w > 0` at which the matrix polynomial `A(w) = sum a[k] w^k`, whose
/// two non-zero eigenvalues are the squared singular values of a calibrated
/// `F`, comes closest to two equal ones: the local minima of `N / T^2` with
/// `T = tr A` and `N = 2 tr(A^2) - T^2`, the roots of `N' T - 2 N T'` where
/// it rises.
pub(super) fn focal_candidates(a: &[Matrix3<f64>]) -> Vec<f64> {
    let trace: Vec<f64> = a.iter().map(|m| m.trace()).collect();
    let mut trace_of_square = vec![0.0; 2 * a.len() - 1];
    for (i, ai) in a.iter().enumerate() {
        for (j, aj) in a.iter().enumerate() {
            trace_of_square[i + j] += (ai * aj).trace();
        }
    }
    let mut gap = trace_of_square.iter().map(|c| 2.0 * c).collect();
    accumulate(&mut gap, &multiply(&trace, &trace), -1.0);
    let mut stationary = multiply(&derivative(&gap), &trace);
    accumulate(&mut stationary, &multiply(&gap, &derivative(&trace)), -2.0);
    let curvature = derivative(&stationary);
    real_roots(&stationary).into_iter().filter(|&w| w > 0.0 && evaluate(&curvature, w) > 0.0).collect()
}

/// Shared-focal models from 7 centred pixel correspondences: each of the up
/// to three fundamental matrices through them, calibrated by every focal at
/// which it is closest to essential, then made essential.
pub fn shared_focal_seven_point(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Vec<SharedFocalModel> {
    // In units of the points' mean distance from the principal point, w is of
    // order one and the quintic's coefficients are of comparable size.
    let scale = points1.iter().chain(points2).map(|p| p.norm()).sum::<f64>() / (points1.len() + points2.len()) as f64;
    if !scale.is_finite() || scale <= 0.0 {
        return Vec::new();
    }
    let to_scaled = Matrix3::from_diagonal(&Vector3::new(scale, scale, 1.0));
    let mut models = Vec::new();
    for f in fundamental_seven_point(points1, points2) {
        for w in essential_focal_candidates(&(to_scaled * f * to_scaled)) {
            let focal = scale / w.sqrt();
            let k = Matrix3::from_diagonal(&Vector3::new(focal, focal, 1.0));
            if let Some(e) = nearest_essential(&(k * f * k)) {
                models.push(SharedFocalModel { e, focal });
            }
        }
    }
    models
}

/// Signed pixel Sampson residuals of the pose `(rotation, t)` and `focal`.
fn residuals(rotation: &Matrix3<f64>, t: &Vector3<f64>, focal: f64, x: &[Vector2<f64>], y: &[Vector2<f64>], out: &mut Vec<f64>) {
    let f = SharedFocalModel { e: t.cross_matrix() * rotation, focal }.fundamental();
    out.clear();
    out.extend(x.iter().zip(y).map(|(p, q)| {
        let signed = q.push(1.0).dot(&(f * p.push(1.0))).signum();
        sampson_error_squared(&f, p, q).min(1e300).sqrt() * signed
    }));
}

/// Pose and focal moved by `delta`: a rotation increment on the left, a step
/// in the tangent plane of the unit translation, a step in the log focal.
fn perturb(rotation: &Matrix3<f64>, t: &Vector3<f64>, focal: f64, delta: &SVector<f64, 6>) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let pose_step = SVector::<f64, 5>::from_fn(|i, _| delta[i]);
    let (rotation, t) = perturb_pose(rotation, t, &tangent_basis(t), &pose_step);
    (rotation, t, focal * delta[5].exp())
}

/// Largest number of Levenberg-Marquardt iterations (COLMAP's 25).
pub(super) const MAX_REFINE_ITERATIONS: usize = 25;

/// Refines `model` on its inliers `x`, `y` by minimising the pixel Sampson
/// error over pose and log focal (Levenberg-Marquardt, numerical Jacobian).
/// `None` when the model has no pose in front of the cameras.
pub fn refine_shared_focal(model: &SharedFocalModel, x: &[Vector2<f64>], y: &[Vector2<f64>]) -> Option<SharedFocalModel> {
    if model.focal.is_nan() || model.focal <= 0.0 {
        return None;
    }
    let rays = |points: &[Vector2<f64>]| -> Vec<Vector3<f64>> {
        points.iter().map(|p| Vector3::new(p.x / model.focal, p.y / model.focal, 1.0).normalize()).collect()
    };
    let (pose, valid) = pose_from_essential(&model.e, &rays(x), &rays(y))?;
    if valid.is_empty() {
        return None;
    }
    let start = (pose.rotation.to_rotation_matrix().into_inner(), pose.translation.vector, model.focal);
    let (rotation, t, focal) = minimise(&FocalRefinement { x, y, residuals }, start, MAX_REFINE_ITERATIONS);
    (focal.is_finite() && t.iter().all(|v| v.is_finite()))
        .then(|| SharedFocalModel { e: essential_from_pose(&rigid_from_parts(&rotation, &t)), focal })
}

/// Signed residuals of a pose `(rotation, t)` and focal on matches `x`, `y`.
pub(super) type FocalResiduals<Y> = fn(&Matrix3<f64>, &Vector3<f64>, f64, &[Vector2<f64>], &[Y], &mut Vec<f64>);

/// The least-squares problem of the focal paths' refinements: pose and log
/// focal against `residuals` on the inliers `x`, `y`.
pub(super) struct FocalRefinement<'a, Y> {
    pub x: &'a [Vector2<f64>],
    pub y: &'a [Y],
    pub residuals: FocalResiduals<Y>,
}

impl<Y> LeastSquares<6> for FocalRefinement<'_, Y> {
    type State = (Matrix3<f64>, Vector3<f64>, f64);

    fn residuals(&self, (rotation, t, focal): &Self::State, out: &mut Vec<f64>) {
        (self.residuals)(rotation, t, *focal, self.x, self.y, out);
    }

    fn normal_equations(&self, state: &Self::State, current: &[f64]) -> (SMatrix<f64, 6, 6>, SVector<f64, 6>) {
        numerical_normal_equations(self, state, current)
    }

    fn step(&self, (rotation, t, focal): &Self::State, delta: &SVector<f64, 6>) -> Self::State {
        perturb(rotation, t, *focal, delta)
    }
}

/// Whether two views at `cam2_from_cam1` determine their shared focal, as
/// COLMAP 4.x's `IsFocalIdentifiable` judges it: two views fix it unless
/// their optical axes meet with the centres equally far from the meeting
/// point, or are parallel (Stewenius et al. 2008). Axes clearly skew pass;
/// near-coplanar ones pass when the centres' distances from the axes'
/// closest approach differ enough. COLMAP's thresholds, which it calls
/// heuristic.
pub fn focal_is_identifiable(cam2_from_cam1: &Rigid3) -> bool {
    const MIN_AXES_SKEW: f64 = 0.05;
    const MIN_ISOSCELES_DEVIATION: f64 = 0.05;
    let axis2 = cam2_from_cam1.rotation.inverse() * Vector3::z();
    let centre2 = cam2_from_cam1.inverse().translation.vector;
    let baseline = centre2.normalize();
    if !baseline.iter().all(|v| v.is_finite()) {
        return false;
    }
    if baseline.dot(&Vector3::z().cross(&axis2)).abs() > MIN_AXES_SKEW {
        return true;
    }
    // Signed distances along the two axes to their closest approach.
    let cos = axis2.z;
    let sin_squared = 1.0 - cos * cos;
    if sin_squared == 0.0 {
        return false;
    }
    let (along1, along2) = (centre2.z, centre2.dot(&axis2));
    let (d1, d2) = ((along1 - cos * along2) / sin_squared, (cos * along1 - along2) / sin_squared);
    let sum = d1.abs() + d2.abs();
    sum > 0.0 && (d1 - d2).abs() / sum > MIN_ISOSCELES_DEVIATION
}

/// The shared-focal estimator of LO-RANSAC: 7-point samples, refinement on inliers.
#[derive(Debug, Default, Clone, Copy)]
pub struct SharedFocalEstimator;

impl Estimator for SharedFocalEstimator {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = SharedFocalModel;
    const MIN_NUM_SAMPLES: usize = 7;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<SharedFocalModel>) {
        models.extend(shared_focal_seven_point(x, y));
    }

    /// COLMAP's `Refine`: the current model, refined; nothing when it has no pose.
    fn local_fit(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], current: &SharedFocalModel, models: &mut Vec<SharedFocalModel>) {
        models.extend(refine_shared_focal(current, x, y));
    }

    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &SharedFocalModel, out: &mut [f64]) {
        if model.focal.is_nan() || model.focal <= 0.0 {
            out.fill(f64::MAX);
            return;
        }
        let f = model.fundamental();
        for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
            *r = sampson_error_squared(&f, p, q);
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::geometry::ransac::{LoRansac, RansacOptions};
    use crate::geometry::ImageToCamera;
    use crate::synthetic::{TwoViewScene, TwoViewSpec};

    /// The scene's matches as pixels relative to the principal point, with the true focal.
    fn centred(spec: &TwoViewSpec) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>, TwoViewScene) {
        let scene = TwoViewScene::generate(&TwoViewSpec { has_prior_focal_length: false, ..spec.clone() });
        let k = scene.camera1.calibration_matrix();
        let c = Vector2::new(k[(0, 2)], k[(1, 2)]);
        let p1 = scene.matches.iter().map(|m| scene.points1[m[0] as usize] - c).collect();
        let p2 = scene.matches.iter().map(|m| scene.points2[m[1] as usize] - c).collect();
        (p1, p2, scene)
    }

    fn truth_e(scene: &TwoViewScene) -> Matrix3<f64> {
        essential_from_pose(&scene.cam2_from_cam1)
    }

    /// Distance of two essential matrices of norm sqrt(2), up to sign.
    pub(in crate::geometry) fn e_distance(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        (a - b).norm().min((a + b).norm())
    }

    #[test]
    fn seven_points_of_a_noise_free_pair_give_its_focal_and_pose() {
        let spec = TwoViewSpec { num_inliers: 30, num_outliers: 0, noise_px: 0.0, seed: 3, ..Default::default() };
        let (p1, p2, scene) = centred(&spec);
        let models = shared_focal_seven_point(&p1[..7], &p2[..7]);
        let best = models.iter().min_by(|a, b| e_distance(&a.e, &truth_e(&scene)).total_cmp(&e_distance(&b.e, &truth_e(&scene))));
        let best = best.expect("a model");
        // Exact data: only rounding separates the solution from the truth.
        assert!((best.focal - spec.focal_length).abs() < 1e-6 * spec.focal_length, "focal {}", best.focal);
        assert!(e_distance(&best.e, &truth_e(&scene)) < 1e-6, "E {} against {}", best.e, truth_e(&scene));
        let f = best.fundamental();
        let worst = p1.iter().zip(&p2).map(|(p, q)| sampson_error_squared(&f, p, q)).fold(0.0, f64::max);
        assert!(worst < 1e-12, "largest squared Sampson error {worst} px^2 over all 30 points");
    }

    #[test]
    fn refinement_restores_a_perturbed_focal() {
        let spec = TwoViewSpec { num_inliers: 100, num_outliers: 0, noise_px: 0.0, seed: 4, ..Default::default() };
        let (p1, p2, scene) = centred(&spec);
        let start = SharedFocalModel { e: truth_e(&scene), focal: spec.focal_length * 0.9 };
        let refined = refine_shared_focal(&start, &p1, &p2).expect("refined");
        assert!((refined.focal - spec.focal_length).abs() < 1e-3 * spec.focal_length, "focal {}", refined.focal);
        assert!(e_distance(&refined.e, &truth_e(&scene)) < 1e-3, "E {}", refined.e);
    }

    /// The scene of the focal paths' RANSAC tests: 700 true matches at 1 px noise, 300 outliers.
    pub(in crate::geometry) fn ransac_spec() -> TwoViewSpec {
        TwoViewSpec { num_inliers: 700, num_outliers: 300, noise_px: 1.0, seed: 5, ..Default::default() }
    }

    /// What a focal path's LO-RANSAC must find on [`ransac_spec`]'s scene:
    /// `mask` its inliers, `focal` and `e` its model.
    pub(in crate::geometry) fn assert_finds_inliers_and_focal(scene: &TwoViewScene, mask: &[bool], focal: f64, e: &Matrix3<f64>) {
        let count = |truth: bool, found: bool| scene.is_inlier.iter().zip(mask).filter(|&(&t, &m)| t == truth && m == found).count();
        // 1 px noise per coordinate puts a true match past the 4 px Sampson
        // threshold with probability under 1%; a random outlier lands in the
        // 4 px band around its epipolar line with about that probability.
        assert!(count(true, true) >= 686, "{} of 700 inliers found", count(true, true));
        assert!(count(false, true) <= 9, "{} of 300 outliers accepted", count(false, true));
        let true_focal = ransac_spec().focal_length;
        assert!((focal - true_focal).abs() < 0.02 * true_focal, "focal {focal}");
        assert!(e_distance(e, &truth_e(scene)) < 0.02, "E {e}");
    }

    #[test]
    fn ransac_separates_inliers_from_outliers_and_finds_the_focal() {
        let (p1, p2, scene) = centred(&ransac_spec());
        let report = LoRansac::new(&RansacOptions::default(), SharedFocalEstimator, SharedFocalEstimator).estimate(&p1, &p2);
        assert!(report.success);
        let model = report.model.expect("a model");
        assert_finds_inliers_and_focal(&scene, &report.inlier_mask, model.focal, &model.e);
    }
}
