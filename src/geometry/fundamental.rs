//! Fundamental matrix: the 7-point minimal solver, the normalised 8-point
//! solver for local optimisation, and the Sampson error in pixels (COLMAP's
//! `FundamentalMatrixSevenPointEstimator` / `FundamentalMatrixEightPointEstimator`).

use nalgebra::{Matrix3, Vector2, Vector3};

use super::linear::{add_constraint, center_and_normalize, enforce_rank2, null_space, to_matrix3, Matrix9};
use super::polynomial::real_roots;
use super::ransac::Estimator;

/// One epipolar constraint `q^T F p = 0` as a row on the stacked (row-major) `F`.
fn epipolar_row(p: &Vector2<f64>, q: &Vector2<f64>) -> [f64; 9] {
    [q.x * p.x, q.x * p.y, q.x, q.y * p.x, q.y * p.y, q.y, p.x, p.y, 1.0]
}

/// The up to three fundamental matrices through 7 correspondences.
///
/// The constraints leave a pencil `F = l F1 + (1 - l) F2`; `det F = 0` is a cubic in `l`.
pub fn fundamental_seven_point(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Vec<Matrix3<f64>> {
    let (n1, t1) = center_and_normalize(points1);
    let (n2, t2) = center_and_normalize(points2);
    let mut normal = Matrix9::zeros();
    for (p, q) in n1.iter().zip(&n2) {
        add_constraint(&mut normal, &epipolar_row(p, q));
    }
    let [f1, f2] = null_space::<2>(&normal);
    let (f1, f2) = (to_matrix3(&f1), to_matrix3(&f2));
    let cubic = det_pencil_coefficients(&(f1 - f2), &f2);
    real_roots(&cubic)
        .into_iter()
        .map(|l| {
            let f = t2.transpose() * (f1 * l + f2 * (1.0 - l)) * t1;
            f / f.norm()
        })
        .collect()
}

/// Ascending coefficients of `det(A l + B)`, a cubic in `l`.
fn det_pencil_coefficients(a: &Matrix3<f64>, b: &Matrix3<f64>) -> [f64; 4] {
    // det is multilinear in the columns: expand each column as l a_i + b_i.
    let det = |c0: Vector3<f64>, c1: Vector3<f64>, c2: Vector3<f64>| c0.dot(&c1.cross(&c2));
    let (a0, a1, a2) = (a.column(0).into_owned(), a.column(1).into_owned(), a.column(2).into_owned());
    let (b0, b1, b2) = (b.column(0).into_owned(), b.column(1).into_owned(), b.column(2).into_owned());
    [
        det(b0, b1, b2),
        det(a0, b1, b2) + det(b0, a1, b2) + det(b0, b1, a2),
        det(a0, a1, b2) + det(a0, b1, a2) + det(b0, a1, a2),
        det(a0, a1, a2),
    ]
}

/// Least-squares fundamental matrix of 8 or more correspondences (Hartley's
/// normalised 8-point algorithm with the rank-2 constraint enforced).
pub fn fundamental_eight_point(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    let (n1, t1) = center_and_normalize(points1);
    let (n2, t2) = center_and_normalize(points2);
    let mut normal = Matrix9::zeros();
    for (p, q) in n1.iter().zip(&n2) {
        add_constraint(&mut normal, &epipolar_row(p, q));
    }
    let [f] = null_space::<1>(&normal);
    let f = t2.transpose() * enforce_rank2(&to_matrix3(&f)) * t1;
    let norm = f.norm();
    (norm > 0.0 && norm.is_finite()).then(|| f / norm)
}

/// Squared Sampson error of `q^T F p = 0` (in the units of the points).
#[inline]
pub fn sampson_error_squared(f: &Matrix3<f64>, p: &Vector2<f64>, q: &Vector2<f64>) -> f64 {
    // F p and F^T q, written out: this is the innermost loop of RANSAC.
    let fp0 = f[(0, 0)] * p.x + f[(0, 1)] * p.y + f[(0, 2)];
    let fp1 = f[(1, 0)] * p.x + f[(1, 1)] * p.y + f[(1, 2)];
    let fp2 = f[(2, 0)] * p.x + f[(2, 1)] * p.y + f[(2, 2)];
    let ftq0 = f[(0, 0)] * q.x + f[(1, 0)] * q.y + f[(2, 0)];
    let ftq1 = f[(0, 1)] * q.x + f[(1, 1)] * q.y + f[(2, 1)];
    let num = q.x * fp0 + q.y * fp1 + fp2;
    let denom = fp0 * fp0 + fp1 * fp1 + ftq0 * ftq0 + ftq1 * ftq1;
    if denom == 0.0 {
        return f64::MAX;
    }
    num * num / denom
}

fn sampson_residuals(f: &Matrix3<f64>, x: &[Vector2<f64>], y: &[Vector2<f64>], out: &mut [f64]) {
    for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
        *r = sampson_error_squared(f, p, q);
    }
}

/// The 7-point minimal estimator of `F` (`x2^T F x1 = 0`, pixels).
#[derive(Debug, Default, Clone, Copy)]
pub struct FundamentalSevenPoint;

impl Estimator for FundamentalSevenPoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 7;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        models.extend(fundamental_seven_point(x, y));
    }

    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], f: &Matrix3<f64>, out: &mut [f64]) {
        sampson_residuals(f, x, y, out);
    }
}

/// The normalised 8-point estimator of `F`, used to re-fit on inliers.
#[derive(Debug, Default, Clone, Copy)]
pub struct FundamentalEightPoint;

impl Estimator for FundamentalEightPoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 8;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        models.extend(fundamental_eight_point(x, y));
    }

    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], f: &Matrix3<f64>, out: &mut [f64]) {
        sampson_residuals(f, x, y, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// Exact correspondences of a general 3D scene under a known F.
    fn scene() -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
        let r = Rotation3::from_euler_angles(0.05, 0.2, -0.1).into_inner();
        let t = Vector3::new(1.0, 0.2, 0.1);
        let k = Matrix3::new(700.0, 0.0, 320.0, 0.0, 650.0, 240.0, 0.0, 0.0, 1.0);
        let mut p1 = Vec::new();
        let mut p2 = Vec::new();
        for i in 0..20 {
            let x = Vector3::new((i * 7 % 11) as f64 - 5.0, (i * 5 % 9) as f64 - 4.0, 10.0 + (i * 3 % 7) as f64);
            let a = k * x;
            let b = k * (r * x + t);
            p1.push(a.xy() / a.z);
            p2.push(b.xy() / b.z);
        }
        (p1, p2)
    }

    fn max_error(f: &Matrix3<f64>, p1: &[Vector2<f64>], p2: &[Vector2<f64>]) -> f64 {
        p1.iter().zip(p2).map(|(p, q)| sampson_error_squared(f, p, q).sqrt()).fold(0.0, f64::max)
    }

    #[test]
    fn seven_point_is_exact_on_exact_data() {
        let (p1, p2) = scene();
        let models = fundamental_seven_point(&p1[..7], &p2[..7]);
        assert!(!models.is_empty());
        let best = models.iter().map(|f| max_error(f, &p1, &p2)).fold(f64::MAX, f64::min);
        assert!(best < 1e-7, "best 7-point model has Sampson error {best} px on all points");
        for f in &models {
            assert!(max_error(f, &p1[..7], &p2[..7]) < 1e-7);
            assert!(f.determinant().abs() < 1e-10);
        }
    }

    #[test]
    fn eight_point_is_exact_on_exact_data() {
        let (p1, p2) = scene();
        let f = fundamental_eight_point(&p1, &p2).expect("F");
        assert!(max_error(&f, &p1, &p2) < 1e-7);
    }
}
