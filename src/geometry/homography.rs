//! Homography: normalised 4-point (and least-squares) DLT, the transfer error,
//! and its decomposition into a relative pose (COLMAP's `HomographyMatrixEstimator`
//! and `PoseFromHomographyMatrix`).

use nalgebra::{Matrix3, Vector2, Vector3};

use super::linear::{add_constraint, center_and_normalize, null_space, to_matrix3, Matrix9};
use super::pose::{rigid_from_parts, triangulate_mid_point, Rigid3};
use super::ransac::Estimator;

/// Estimates `H` with `x2 ~ H x1` from pixel correspondences.
#[derive(Debug, Default, Clone, Copy)]
pub struct HomographyEstimator;

/// Homographies this close to singular are rejected (COLMAP's `1e-8` on the determinant).
const MIN_ABS_DETERMINANT: f64 = 1e-8;

/// Direct linear transform on Hartley-normalised points; any count >= 4.
pub fn homography_dlt(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let (n1, t1) = center_and_normalize(points1);
    let (n2, t2) = center_and_normalize(points2);
    let mut normal = Matrix9::zeros();
    for (p, q) in n1.iter().zip(&n2) {
        // Two rows of  q x (H p) = 0.
        add_constraint(&mut normal, &[p.x, p.y, 1.0, 0.0, 0.0, 0.0, -q.x * p.x, -q.x * p.y, -q.x]);
        add_constraint(&mut normal, &[0.0, 0.0, 0.0, p.x, p.y, 1.0, -q.y * p.x, -q.y * p.y, -q.y]);
    }
    let [h] = null_space::<1>(&normal);
    // Judged in the normalised frame, where the determinant does not depend on the
    // image size; `h` has unit norm there.
    let h_normed = to_matrix3(&h);
    let determinant = h_normed.determinant();
    if determinant.is_nan() || determinant.abs() < MIN_ABS_DETERMINANT {
        return None;
    }
    let h = t2.try_inverse()? * h_normed * t1;
    h.iter().all(|v| v.is_finite()).then_some(h)
}

impl Estimator for HomographyEstimator {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 4;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        models.extend(homography_dlt(x, y));
    }

    /// Squared transfer error `|x2 - H x1|^2` in pixels.
    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], h: &Matrix3<f64>, out: &mut [f64]) {
        for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
            *r = transfer_error_squared(h, p, q);
        }
    }
}

/// Squared distance in image 2 between `q` and the transfer of `p`.
#[inline]
pub fn transfer_error_squared(h: &Matrix3<f64>, p: &Vector2<f64>, q: &Vector2<f64>) -> f64 {
    let w = h[(2, 0)] * p.x + h[(2, 1)] * p.y + h[(2, 2)];
    if w == 0.0 {
        return f64::MAX;
    }
    let u = (h[(0, 0)] * p.x + h[(0, 1)] * p.y + h[(0, 2)]) / w;
    let v = (h[(1, 0)] * p.x + h[(1, 1)] * p.y + h[(1, 2)]) / w;
    (q.x - u).powi(2) + (q.y - v).powi(2)
}

/// `S = Hn^T Hn - I` below this (max-abs) means `H` is a rotation (COLMAP's `1e-3`).
const ROTATION_TOLERANCE: f64 = 1e-3;

/// A candidate pose of a plane-induced homography `Hn = R + t n^T` (plane `n^T X = 1` in camera 1).
struct PlanarMotion {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
}

/// Decomposes the calibrated homography `K2^-1 H K1` into its candidate motions:
/// one pure rotation, or four (R, t) with `t` scaled by the inverse plane distance.
///
/// Follows the SVD construction of Ma, Soatto, Kosecka and Sastry ("An Invitation
/// to 3-D Vision", 5.3) after normalising `H` by its middle singular value and
/// making its determinant positive, so that only rotations come out.
fn decompose_homography(h: &Matrix3<f64>, k1: &Matrix3<f64>, k2: &Matrix3<f64>) -> Vec<PlanarMotion> {
    let Some(k2_inv) = k2.try_inverse() else { return Vec::new() };
    let mut hn = k2_inv * h * k1;
    let mut sv: Vec<f64> = hn.singular_values().iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    if sv[1] <= 0.0 {
        return Vec::new();
    }
    hn /= sv[1];
    if hn.determinant() < 0.0 {
        hn = -hn;
    }
    let s = hn.transpose() * hn - Matrix3::identity();
    if s.amax() < ROTATION_TOLERANCE {
        let svd = hn.svd(true, true);
        let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return Vec::new() };
        return vec![PlanarMotion { rotation: u * v_t, translation: Vector3::zeros() }];
    }
    // Hn^T Hn = V diag(s1^2, 1, s3^2) V^T.
    let eigen = (hn.transpose() * hn).symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let v1 = eigen.eigenvectors.column(order[0]).into_owned();
    let v2 = eigen.eigenvectors.column(order[1]).into_owned();
    let mut v3 = eigen.eigenvectors.column(order[2]).into_owned();
    if v1.cross(&v2).dot(&v3) < 0.0 {
        v3 = -v3;
    }
    let s1 = eigen.eigenvalues[order[0]].max(1.0);
    let s3 = eigen.eigenvalues[order[2]].clamp(0.0, 1.0);
    let denom = (s1 - s3).sqrt();
    if denom <= 0.0 {
        return Vec::new();
    }
    let a = (1.0 - s3).sqrt() / denom;
    let b = (s1 - 1.0).sqrt() / denom;
    let mut motions = Vec::with_capacity(4);
    for u in [a * v1 + b * v3, a * v1 - b * v3] {
        let n = v2.cross(&u);
        let u_basis = Matrix3::from_columns(&[v2, u, n]);
        let hv2 = hn * v2;
        let hu = hn * u;
        let w_basis = Matrix3::from_columns(&[hv2, hu, hv2.cross(&hu)]);
        let rotation = w_basis * u_basis.transpose();
        let translation = (hn - rotation) * n;
        // (R, t, n) and (R, -t, -n) explain the same homography.
        motions.push(PlanarMotion { rotation, translation });
        motions.push(PlanarMotion { rotation, translation: -translation });
    }
    motions
}

/// Relative pose from a homography: among its decompositions, the one that puts
/// most points in front of both cameras, ties broken by the angular
/// reprojection error (COLMAP's `PoseFromHomographyMatrix`). Returns the pose and
/// the triangulated points (empty for a pure rotation).
pub fn pose_from_homography(
    h: &Matrix3<f64>,
    k1: &Matrix3<f64>,
    k2: &Matrix3<f64>,
    rays1: &[Vector3<f64>],
    rays2: &[Vector3<f64>],
) -> Option<(Rigid3, Vec<Vector3<f64>>)> {
    let mut best: Option<(Rigid3, Vec<Vector3<f64>>, f64)> = None;
    for motion in decompose_homography(h, k1, k2) {
        let mut points = Vec::new();
        let mut error = 0.0;
        if motion.translation.norm_squared() > 0.0 {
            for (r1, r2) in rays1.iter().zip(rays2) {
                if let Some(p1) = triangulate_mid_point(&motion.rotation, &motion.translation, r1, r2) {
                    let p2 = motion.rotation * p1 + motion.translation;
                    error += 2.0 - r1.dot(&p1.normalize()).clamp(-1.0, 1.0) - r2.dot(&p2.normalize()).clamp(-1.0, 1.0);
                    points.push(p1);
                }
            }
        }
        let better = match &best {
            None => true,
            Some((_, best_points, best_error)) => {
                points.len() > best_points.len() || (points.len() == best_points.len() && error < *best_error)
            }
        };
        if better {
            best = Some((rigid_from_parts(&motion.rotation, &motion.translation), points, error));
        }
    }
    best.map(|(pose, points, _)| (pose, points))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn plane_scene() -> (Matrix3<f64>, Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let h = Matrix3::new(1.1, 0.05, 12.0, -0.03, 0.95, -7.0, 1e-4, -2e-4, 1.0);
        let p: Vec<Vector2<f64>> = (0..12).map(|i| Vector2::new(37.0 * i as f64 % 500.0, 53.0 * (i * i) as f64 % 400.0)).collect();
        let q = p.iter().map(|p| (h * p.push(1.0)).xy() / (h * p.push(1.0)).z).collect();
        (h, p, q)
    }

    #[test]
    fn dlt_is_exact_on_exact_data() {
        let (_, p, q) = plane_scene();
        for n in [4, 12] {
            let h = homography_dlt(&p[..n], &q[..n]).expect("homography");
            let max = p.iter().zip(&q).map(|(a, b)| transfer_error_squared(&h, a, b)).fold(0.0, f64::max);
            assert!(max.sqrt() < 1e-8, "{n} points: transfer error {}", max.sqrt());
        }
    }

    #[test]
    fn decomposition_recovers_a_planar_motion() {
        let rotation = Rotation3::from_euler_angles(0.1, -0.2, 0.05).into_inner();
        let t = Vector3::new(0.3, -0.1, 0.05);
        let normal = Vector3::new(0.1, 0.2, 1.0).normalize();
        let distance = 5.0;
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        let hn = rotation + t * normal.transpose() / distance;
        let h = k * hn * k.try_inverse().unwrap();
        let mut rays1 = Vec::new();
        let mut rays2 = Vec::new();
        for i in 0..30 {
            // Points on the plane n.X = d seen in front of both cameras.
            let dir = Vector3::new((i % 6) as f64 * 0.1 - 0.25, (i / 6) as f64 * 0.1 - 0.2, 1.0);
            let x1 = dir * (distance / normal.dot(&dir));
            let x2 = rotation * x1 + t;
            rays1.push(x1.normalize());
            rays2.push(x2.normalize());
        }
        let (pose, points) = pose_from_homography(&h, &k, &k, &rays1, &rays2).expect("pose");
        assert_eq!(points.len(), 30);
        let truth = nalgebra::UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
        let angle = pose.rotation.rotation_to(&truth).angle();
        assert!(angle < 1e-8, "rotation error {angle}");
        let t_est = pose.translation.vector;
        assert!((t_est.normalize() - t.normalize()).norm() < 1e-8, "{t_est} vs {t}");
    }
}
