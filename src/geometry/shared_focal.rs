//! Relative pose of two views that share one unknown focal length (COLMAP
//! 4.x's `RelativePoseSharedFocalEstimator`): a 6-point minimal solver, the
//! pixel Sampson error of `F = K^-1 E K^-1`, and a Levenberg-Marquardt
//! refinement of pose and focal on the inliers. Points are pixels relative to
//! the principal point.

use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::essential::{decompose_essential, essential_from_pose, pose_from_essential};
use super::fundamental::{epipolar_row, sampson_error_squared};
use super::linear::{add_constraint, null_space, to_matrix3, Matrix9};
use super::pose::{cheiral_indices, rigid_from_parts};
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

/// A polynomial in the null-space coordinates `x`, `y` (degree <= 3 each) and
/// the squared inverse focal `w` (degree <= 2): coefficient of `x^i y^j w^k`
/// at `[i][j][k]`.
#[derive(Clone, Copy, Default)]
struct Poly([[[f64; 3]; 4]; 4]);

impl Poly {
    fn linear(x: f64, y: f64, constant: f64) -> Self {
        let mut p = Poly::default();
        p.0[1][0][0] = x;
        p.0[0][1][0] = y;
        p.0[0][0][0] = constant;
        p
    }

    /// Multiplies by `w`.
    fn times_w(&self) -> Self {
        let mut p = Poly::default();
        for (i, j, k) in Self::indices().filter(|&(_, _, k)| k < 2) {
            p.0[i][j][k + 1] = self.0[i][j][k];
        }
        p
    }

    fn indices() -> impl Iterator<Item = (usize, usize, usize)> {
        (0..4).flat_map(|i| (0..4).flat_map(move |j| (0..3).map(move |k| (i, j, k))))
    }

    /// The product; the constraints below never exceed the degree bounds.
    fn mul(&self, other: &Poly) -> Poly {
        let mut p = Poly::default();
        for (i, j, k) in Self::indices().filter(|&(i, j, k)| self.0[i][j][k] != 0.0) {
            for (a, b, c) in Self::indices().filter(|&(a, b, c)| i + a < 4 && j + b < 4 && k + c < 3) {
                p.0[i + a][j + b][k + c] += self.0[i][j][k] * other.0[a][b][c];
            }
        }
        p
    }

    fn add(&self, other: &Poly, scale: f64) -> Poly {
        let mut p = *self;
        for (i, j, k) in Self::indices() {
            p.0[i][j][k] += scale * other.0[i][j][k];
        }
        p
    }
}

/// The ten monomials `x^i y^j` of degree <= 3, ending with `x`, `y`, `1`.
const MONOMIALS: [(usize, usize); 10] = [(3, 0), (2, 1), (1, 2), (0, 3), (2, 0), (1, 1), (0, 2), (1, 0), (0, 1), (0, 0)];

type Poly3 = [[Poly; 3]; 3];

fn mat_mul(a: &Poly3, b: &Poly3) -> Poly3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).fold(Poly::default(), |sum, s| sum.add(&a[r][s].mul(&b[s][c]), 1.0))))
}

/// The coefficient matrices `M0, M1, M2` of `M(w) = M0 + w M1 + w^2 M2`, whose
/// rows are `det F = 0` and the nine entries of the essential-matrix
/// constraint `2 F Q F^T Q F - tr(F Q F^T Q) F = 0`, `Q = diag(1, 1, w)`, on
/// the ten monomials in `x`, `y` of `F = x F0 + y F1 + F2`.
fn constraint_matrices(basis: &[Matrix3<f64>; 3]) -> [SMatrix<f64, 10, 10>; 3] {
    let f: Poly3 = std::array::from_fn(|r| std::array::from_fn(|c| Poly::linear(basis[0][(r, c)], basis[1][(r, c)], basis[2][(r, c)])));
    let f_t: Poly3 = std::array::from_fn(|r| std::array::from_fn(|c| f[c][r]));
    let times_q =
        |m: &Poly3| -> Poly3 { std::array::from_fn(|r| std::array::from_fn(|c| if c == 2 { m[r][c].times_w() } else { m[r][c] })) };
    let fqftq = times_q(&mat_mul(&times_q(&f), &f_t));
    let cubic = mat_mul(&fqftq, &f);
    let trace = (0..3).fold(Poly::default(), |sum, i| sum.add(&fqftq[i][i], 1.0));
    let mut rows = vec![determinant(&f)];
    for r in 0..3 {
        for c in 0..3 {
            rows.push(cubic[r][c].add(&trace.mul(&f[r][c]), -0.5));
        }
    }
    std::array::from_fn(|k| SMatrix::from_fn(|row, col| rows[row].0[MONOMIALS[col].0][MONOMIALS[col].1][k]))
}

fn determinant(f: &Poly3) -> Poly {
    let minor = |a: usize, b: usize, c: usize, d: usize| f[1][a].mul(&f[2][b]).add(&f[1][c].mul(&f[2][d]), -1.0);
    f[0][0].mul(&minor(1, 2, 2, 1)).add(&f[0][1].mul(&minor(0, 2, 2, 0)), -1.0).add(&f[0][2].mul(&minor(0, 1, 1, 0)), 1.0)
}

/// Real positive roots `w` of `det M(w) = 0`, through the eigenvalues of the
/// companion linearisation in `mu = 1 / w` (`M0` is regular for general data,
/// `M2` is not: the determinant row does not depend on `w`).
fn focal_roots(m: &[SMatrix<f64, 10, 10>; 3]) -> Vec<f64> {
    let Some(m0_inv) = m[0].try_inverse() else { return Vec::new() };
    let mut companion = SMatrix::<f64, 20, 20>::zeros();
    companion.fixed_view_mut::<10, 10>(0, 10).fill_with_identity();
    companion.fixed_view_mut::<10, 10>(10, 0).copy_from(&(-m0_inv * m[2]));
    companion.fixed_view_mut::<10, 10>(10, 10).copy_from(&(-m0_inv * m[1]));
    companion.complex_eigenvalues().iter().filter(|mu| mu.re > 0.0 && mu.im.abs() <= 1e-8 * mu.re.max(1.0)).map(|mu| 1.0 / mu.re).collect()
}

/// The null-space coordinates `(x, y)` at a root `w`: the null vector of
/// `M(w)` is the monomial vector.
fn coordinates(m: &[SMatrix<f64, 10, 10>; 3], w: f64) -> Option<(f64, f64)> {
    let svd = (m[0] + m[1] * w + m[2] * (w * w)).svd(false, true);
    let v = svd.v_t?.row(svd.singular_values.imin()).into_owned();
    (v[9].abs() > 1e-12 * v.norm()).then(|| (v[7] / v[9], v[8] / v[9]))
}

/// Models through 6 centred pixel correspondences: every real solution with a
/// positive focal, and each pose of it under which all six are in front.
pub fn shared_focal_six_point(points1: &[Vector2<f64>], points2: &[Vector2<f64>]) -> Vec<SharedFocalModel> {
    // Unit-magnitude points keep the polynomial system well conditioned, as COLMAP scales before solving.
    let scale = points1.iter().chain(points2).map(|p| p.norm()).sum::<f64>() / (points1.len() + points2.len()) as f64;
    if scale.is_nan() || scale <= 0.0 {
        return Vec::new();
    }
    let (scaled1, scaled2): (Vec<_>, Vec<_>) = points1.iter().zip(points2).map(|(p, q)| (p / scale, q / scale)).unzip();
    let mut normal = Matrix9::zeros();
    for (p, q) in scaled1.iter().zip(&scaled2) {
        add_constraint(&mut normal, &epipolar_row(p, q));
    }
    let [n0, n1, n2] = null_space::<3>(&normal);
    let basis = [to_matrix3(&n0), to_matrix3(&n1), to_matrix3(&n2)];
    let m = constraint_matrices(&basis);
    let mut models = Vec::new();
    for w in focal_roots(&m) {
        let Some((x, y)) = coordinates(&m, w) else { continue };
        let focal = 1.0 / w.sqrt();
        let k = Matrix3::from_diagonal(&Vector3::new(focal, focal, 1.0));
        let e = k * (basis[0] * x + basis[1] * y + basis[2]) * k;
        let rays = |points: &[Vector2<f64>]| -> Vec<Vector3<f64>> {
            points.iter().map(|p| Vector3::new(p.x / focal, p.y / focal, 1.0).normalize()).collect()
        };
        let (rays1, rays2) = (rays(&scaled1), rays(&scaled2));
        let Some((r1, r2, t)) = decompose_essential(&e) else { continue };
        for (r, t) in [(r1, t), (r2, t), (r1, -t), (r2, -t)] {
            if cheiral_indices(&r, &t, &rays1, &rays2).len() == points1.len() {
                models.push(SharedFocalModel { e: essential_from_pose(&rigid_from_parts(&r, &t)), focal: focal * scale });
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
    let step = nalgebra::Rotation3::new(Vector3::new(delta[0], delta[1], delta[2])).into_inner();
    let helper = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let (b1, b2) = (t.cross(&helper).normalize(), t.cross(&t.cross(&helper)).normalize());
    (step * rotation, (t + b1 * delta[3] + b2 * delta[4]).normalize(), focal * delta[5].exp())
}

/// Largest number of Levenberg-Marquardt iterations (COLMAP's 25).
const MAX_REFINE_ITERATIONS: usize = 25;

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
    let mut state = (pose.rotation.to_rotation_matrix().into_inner(), pose.translation.vector, model.focal);
    let (mut current, mut trial, mut plus, mut minus) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    residuals(&state.0, &state.1, state.2, x, y, &mut current);
    let mut cost: f64 = current.iter().map(|r| r * r).sum();
    let mut lambda = 1e-4;
    for _ in 0..MAX_REFINE_ITERATIONS {
        const STEP: f64 = 1e-6;
        let mut jacobian = vec![SVector::<f64, 6>::zeros(); x.len()];
        for d in 0..6 {
            let delta = SVector::<f64, 6>::from_fn(|i, _| if i == d { STEP } else { 0.0 });
            let (r, t, f) = perturb(&state.0, &state.1, state.2, &delta);
            residuals(&r, &t, f, x, y, &mut plus);
            let (r, t, f) = perturb(&state.0, &state.1, state.2, &-delta);
            residuals(&r, &t, f, x, y, &mut minus);
            for (row, (a, b)) in jacobian.iter_mut().zip(plus.iter().zip(&minus)) {
                row[d] = (a - b) / (2.0 * STEP);
            }
        }
        let jtj: SMatrix<f64, 6, 6> = jacobian.iter().map(|j| j * j.transpose()).sum();
        let jtr: SVector<f64, 6> = jacobian.iter().zip(&current).map(|(j, r)| j * *r).sum();
        let mut improved = false;
        while lambda < 1e10 {
            let damped = SMatrix::<f64, 6, 6>::from_fn(|i, j| jtj[(i, j)] + if i == j { lambda * jtj[(i, i)].max(1e-12) } else { 0.0 });
            let Some(delta) = damped.cholesky().map(|c| c.solve(&-jtr)) else { break };
            let next = perturb(&state.0, &state.1, state.2, &delta);
            residuals(&next.0, &next.1, next.2, x, y, &mut trial);
            let trial_cost: f64 = trial.iter().map(|v| v * v).sum();
            if trial_cost < cost {
                // Ceres' default function tolerance.
                let converged = cost - trial_cost < 1e-6 * cost;
                (state, cost) = (next, trial_cost);
                std::mem::swap(&mut current, &mut trial);
                lambda = (lambda / 10.0).max(1e-12);
                improved = !converged;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let (rotation, t, focal) = state;
    (focal.is_finite() && t.iter().all(|v| v.is_finite()))
        .then(|| SharedFocalModel { e: essential_from_pose(&rigid_from_parts(&rotation, &t)), focal })
}

/// The shared-focal estimator of LO-RANSAC: 6-point samples, refinement on inliers.
#[derive(Debug, Default, Clone, Copy)]
pub struct SharedFocalSixPoint;

impl Estimator for SharedFocalSixPoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = SharedFocalModel;
    const MIN_NUM_SAMPLES: usize = 6;

    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<SharedFocalModel>) {
        models.extend(shared_focal_six_point(x, y));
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
mod tests {
    use super::*;
    use crate::geometry::pose::Rigid3;
    use nalgebra::Rotation3;

    /// Centred pixels of a general scene seen by two cameras of focal `focal`.
    fn scene(focal: f64) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>, Rigid3) {
        let rotation = Rotation3::from_euler_angles(0.1, -0.25, 0.05).into_inner();
        let t = Vector3::new(-1.0, 0.15, 0.2);
        let (mut p1, mut p2) = (Vec::new(), Vec::new());
        for i in 0..30 {
            let x = Vector3::new((i * 7 % 11) as f64 - 5.0, (i * 5 % 9) as f64 - 4.0, 12.0 + (i * 3 % 7) as f64);
            let y = rotation * x + t;
            p1.push(x.xy() / x.z * focal);
            p2.push(y.xy() / y.z * focal);
        }
        (p1, p2, rigid_from_parts(&rotation, &t.normalize()))
    }

    #[test]
    fn six_point_solver_recovers_focal_and_pose() {
        let (p1, p2, pose) = scene(900.0);
        let models = shared_focal_six_point(&p1[..6], &p2[..6]);
        let truth = essential_from_pose(&pose);
        let best = models.iter().min_by(|a, b| (a.focal - 900.0).abs().total_cmp(&(b.focal - 900.0).abs())).expect("a model");
        assert!((best.focal - 900.0).abs() < 1e-4 * 900.0, "focal {}", best.focal);
        let e = best.e / best.e.norm() * truth.norm();
        assert!((e - truth).norm().min((e + truth).norm()) < 1e-6, "E {e} against {truth}");
        let worst = p1.iter().zip(&p2).map(|(p, q)| sampson_error_squared(&best.fundamental(), p, q)).fold(0.0, f64::max);
        assert!(worst < 1e-12, "largest squared Sampson error {worst} px^2");
    }

    #[test]
    fn refinement_restores_a_perturbed_focal() {
        let (p1, p2, pose) = scene(1200.0);
        let start = SharedFocalModel { e: essential_from_pose(&pose), focal: 1100.0 };
        let refined = refine_shared_focal(&start, &p1, &p2).expect("refined");
        assert!((refined.focal - 1200.0).abs() < 1e-3 * 1200.0, "focal {}", refined.focal);
    }
}
