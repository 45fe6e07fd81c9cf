//! Essential matrix: the 5-point solver (Nister 2004, in Stewenius' Gauss-Jordan
//! form as COLMAP's `EssentialMatrixFivePointEstimator`), used both on minimal
//! samples and, least-squares, on all inliers for local optimisation; the
//! Sampson error in pixels with the cheirality test (COLMAP's tangent Sampson
//! error with cheirality); and the decomposition into a relative pose.

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::levenberg_marquardt::{minimise, LeastSquares};
use super::linear::{add_constraint, null_space, Matrix9, Vector9};
use super::polynomial::{accumulate, multiply, real_roots};
use super::pose::{cheiral_indices, is_in_front, rigid_from_parts, Rigid3};
use super::ransac::Estimator;

/// An observation prepared for the essential-matrix estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CamPoint {
    /// Normalised image point `(x, y, 1)`.
    pub normalized: Vector3<f64>,
    /// The same direction with unit norm, for the cheirality test.
    pub ray: Vector3<f64>,
    /// `d normalized / d pixel`, to express the epipolar error in pixels.
    pub jacobian: Matrix2<f64>,
}

impl CamPoint {
    /// From normalised coordinates and the Jacobian of the undistortion at the pixel.
    pub fn new(x: f64, y: f64, jacobian: Matrix2<f64>) -> Self {
        let normalized = Vector3::new(x, y, 1.0);
        Self { normalized, ray: normalized.normalize(), jacobian }
    }
}

// ---------------------------------------------------------------------------
// Polynomials in the null-space coordinates (x, y, z) of degree <= 3.

/// The 20 monomials `x^a y^b z^c` of degree <= 3 in Nister's order: the first ten
/// are eliminated by Gauss-Jordan, rows 4..9 (x^2 z, x^2, y^2 z, y^2, xyz, xy)
/// then pair up into the 3x3 polynomial matrix in z.
const MONOMIALS: [[u8; 3]; 20] = [
    [3, 0, 0],
    [0, 3, 0],
    [2, 1, 0],
    [1, 2, 0],
    [2, 0, 1],
    [2, 0, 0],
    [0, 2, 1],
    [0, 2, 0],
    [1, 1, 1],
    [1, 1, 0],
    [1, 0, 2],
    [1, 0, 1],
    [1, 0, 0],
    [0, 1, 2],
    [0, 1, 1],
    [0, 1, 0],
    [0, 0, 3],
    [0, 0, 2],
    [0, 0, 1],
    [0, 0, 0],
];

/// A polynomial in (x, y, z) of degree <= 3, coefficients in [`MONOMIALS`] order.
type Poly = [f64; 20];

fn monomial_index(e: [u8; 3]) -> usize {
    MONOMIALS.iter().position(|m| *m == e).expect("monomial of degree <= 3")
}

/// Product of two polynomials whose degrees add up to at most 3.
fn poly_mul(a: &Poly, b: &Poly) -> Poly {
    let mut product = [0.0; 20];
    for (i, &ai) in a.iter().enumerate() {
        if ai == 0.0 {
            continue;
        }
        for (j, &bj) in b.iter().enumerate() {
            if bj == 0.0 {
                continue;
            }
            let (ma, mb) = (MONOMIALS[i], MONOMIALS[j]);
            let index = monomial_index([ma[0] + mb[0], ma[1] + mb[1], ma[2] + mb[2]]);
            product[index] += ai * bj;
        }
    }
    product
}

fn poly_add(a: &Poly, b: &Poly, scale: f64) -> Poly {
    std::array::from_fn(|i| a[i] + scale * b[i])
}

/// The ten cubic constraints on `E = x E0 + y E1 + z E2 + E3`:
/// `det E = 0` and `2 E E^T E - trace(E E^T) E = 0`.
// Indices as in the matrix algebra (e_rk e_ck, eet_rk e_kc): iterators would hide it.
#[allow(clippy::needless_range_loop)]
fn essential_constraints(basis: &[Vector9; 4]) -> SMatrix<f64, 10, 20> {
    let (ix, iy, iz, i1) = (monomial_index([1, 0, 0]), monomial_index([0, 1, 0]), monomial_index([0, 0, 1]), 19);
    let e: [[Poly; 3]; 3] = std::array::from_fn(|r| {
        std::array::from_fn(|c| {
            let mut p = [0.0; 20];
            let k = 3 * r + c;
            p[ix] = basis[0][k];
            p[iy] = basis[1][k];
            p[iz] = basis[2][k];
            p[i1] = basis[3][k];
            p
        })
    });
    let mut eet = [[[0.0; 20]; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            for k in 0..3 {
                eet[r][c] = poly_add(&eet[r][c], &poly_mul(&e[r][k], &e[c][k]), 1.0);
            }
        }
    }
    let trace = poly_add(&poly_add(&eet[0][0], &eet[1][1], 1.0), &eet[2][2], 1.0);
    let mut rows = SMatrix::<f64, 10, 20>::zeros();
    let det = (0..3).fold([0.0; 20], |acc, c| {
        let minor = poly_add(&poly_mul(&e[1][(c + 1) % 3], &e[2][(c + 2) % 3]), &poly_mul(&e[1][(c + 2) % 3], &e[2][(c + 1) % 3]), -1.0);
        poly_add(&acc, &poly_mul(&e[0][c], &minor), 1.0)
    });
    rows.row_mut(0).copy_from_slice(&det);
    for r in 0..3 {
        for c in 0..3 {
            let mut p = poly_mul(&trace, &e[r][c]);
            p.iter_mut().for_each(|v| *v *= -0.5);
            for k in 0..3 {
                p = poly_add(&p, &poly_mul(&eet[r][k], &e[k][c]), 1.0);
            }
            rows.row_mut(1 + 3 * r + c).copy_from_slice(&p);
        }
    }
    rows
}

/// Essential matrices through the correspondences: exactly 5 (minimal) or more
/// (least-squares null space). Each is of unit norm, row-major layout `q^T E p = 0`.
pub fn essential_five_point(points1: &[CamPoint], points2: &[CamPoint]) -> Vec<Matrix3<f64>> {
    let mut normal = Matrix9::zeros();
    for (p, q) in points1.iter().zip(points2) {
        let (p, q) = (p.normalized, q.normalized);
        add_constraint(&mut normal, &[q.x * p.x, q.x * p.y, q.x * p.z, q.y * p.x, q.y * p.y, q.y * p.z, q.z * p.x, q.z * p.y, q.z * p.z]);
    }
    // The smallest singular vector takes the fixed coefficient 1: with more than
    // five (nearly) consistent points it alone is (almost) E.
    let [n0, n1, n2, n3] = null_space::<4>(&normal);
    let basis = [n3, n2, n1, n0];
    let constraints = essential_constraints(&basis);
    // Gauss-Jordan: express the first ten monomials in the last ten.
    let lead = constraints.fixed_view::<10, 10>(0, 0).into_owned();
    let rest = constraints.fixed_view::<10, 10>(0, 10).into_owned();
    let Some(reduced) = lead.lu().solve(&rest) else { return Vec::new() };
    if !reduced.iter().all(|v| v.is_finite()) {
        return Vec::new();
    }
    let b = hidden_variable_matrix(&reduced);
    let det = polynomial_matrix_determinant(&b);
    let mut models = Vec::new();
    for z in real_roots(&det) {
        let bz = Matrix3::from_fn(|r, c| evaluate(&b[r][c], z));
        let svd = bz.svd(false, true);
        let Some(v_t) = svd.v_t else { continue };
        let smallest = svd.singular_values.imin();
        let v = v_t.row(smallest);
        if v[2].abs() < 1e-10 {
            continue;
        }
        let (x, y) = (v[0] / v[2], v[1] / v[2]);
        let e = basis[0] * x + basis[1] * y + basis[2] * z + basis[3];
        let e = e / e.norm();
        models.push(Matrix3::new(e[0], e[1], e[2], e[3], e[4], e[5], e[6], e[7], e[8]));
    }
    models
}

/// The 3x3 matrix of polynomials in z (columns: coefficient of x, of y, of 1)
/// from row pairs (x^2 z, x^2), (y^2 z, y^2), (xyz, xy): `row_k - z row_{k+1}`
/// cancels the leading monomial and leaves only x, y, 1 times powers of z.
fn hidden_variable_matrix(reduced: &SMatrix<f64, 10, 10>) -> [[Vec<f64>; 3]; 3] {
    // Trailing monomials: xz^2, xz, x, yz^2, yz, y, z^3, z^2, z, 1 (columns 0..9).
    let parts = |r: usize| -> [Vec<f64>; 3] {
        let a = reduced.row(r);
        [vec![a[2], a[1], a[0]], vec![a[5], a[4], a[3]], vec![a[9], a[8], a[7], a[6]]]
    };
    std::array::from_fn(|i| {
        let (upper, lower) = (parts(4 + 2 * i), parts(5 + 2 * i));
        std::array::from_fn(|c| {
            let mut entry = upper[c].clone();
            accumulate(&mut entry, &multiply(&lower[c], &[0.0, 1.0]), -1.0);
            entry
        })
    })
}

fn polynomial_matrix_determinant(m: &[[Vec<f64>; 3]; 3]) -> Vec<f64> {
    let mut det = vec![0.0];
    for c in 0..3 {
        let (c1, c2) = ((c + 1) % 3, (c + 2) % 3);
        let mut minor = multiply(&m[1][c1], &m[2][c2]);
        accumulate(&mut minor, &multiply(&m[1][c2], &m[2][c1]), -1.0);
        accumulate(&mut det, &multiply(&m[0][c], &minor), 1.0);
    }
    det
}

fn evaluate(coeffs: &[f64], z: f64) -> f64 {
    coeffs.iter().rev().fold(0.0, |acc, c| acc * z + c)
}

// ---------------------------------------------------------------------------
// Decomposition and cheirality.

/// The two rotations and the translation direction of `E = [t]x R`
/// (COLMAP's `DecomposeEssentialMatrix`).
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<(Matrix3<f64>, Matrix3<f64>, Vector3<f64>)> {
    let svd = e.svd(true, true);
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    // nalgebra does not sort the singular values; the null direction must come last.
    let smallest = svd.singular_values.imin();
    if smallest != 2 {
        u.swap_columns(smallest, 2);
        v_t.swap_rows(smallest, 2);
    }
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * v_t;
    let r2 = u * w.transpose() * v_t;
    let t = u.column(2).normalize();
    Some((r1, r2, t))
}

/// The pose of `E` that puts most rays in front of both cameras (later
/// candidates win ties, as in COLMAP), with the indices of those rays.
pub fn pose_from_essential(e: &Matrix3<f64>, rays1: &[Vector3<f64>], rays2: &[Vector3<f64>]) -> Option<(Rigid3, Vec<usize>)> {
    let (r1, r2, t) = decompose_essential(e)?;
    let mut best: Option<(Rigid3, Vec<usize>)> = None;
    for (r, t) in [(r1, t), (r2, t), (r1, -t), (r2, -t)] {
        let valid = cheiral_indices(&r, &t, rays1, rays2);
        if best.as_ref().is_none_or(|(_, b)| valid.len() >= b.len()) {
            best = Some((rigid_from_parts(&r, &t), valid));
        }
    }
    best
}

/// Essential matrix of a pose: `[t/|t|]x R`.
pub fn essential_from_pose(pose: &Rigid3) -> Matrix3<f64> {
    let t = pose.translation.vector.normalize();
    t.cross_matrix() * pose.rotation.to_rotation_matrix().into_inner()
}

/// Squared Sampson error of `q^T E p = 0`, in pixels through the undistortion Jacobians.
#[inline]
pub fn sampson_error_squared_px(e: &Matrix3<f64>, p: &CamPoint, q: &CamPoint) -> f64 {
    let ep = e * p.normalized;
    let etq = e.transpose() * q.normalized;
    let num = q.normalized.dot(&ep);
    let (j1, j2) = (&p.jacobian, &q.jacobian);
    let g1x = j1[(0, 0)] * etq.x + j1[(1, 0)] * etq.y;
    let g1y = j1[(0, 1)] * etq.x + j1[(1, 1)] * etq.y;
    let g2x = j2[(0, 0)] * ep.x + j2[(1, 0)] * ep.y;
    let g2y = j2[(0, 1)] * ep.x + j2[(1, 1)] * ep.y;
    let denom = g1x * g1x + g1y * g1y + g2x * g2x + g2y * g2y;
    if denom == 0.0 {
        return f64::MAX;
    }
    num * num / denom
}

/// The 5-point estimator. Minimal samples keep only models under which all five
/// points are in front of both cameras; residuals are the pixel Sampson error,
/// infinite for points behind a camera of the model's best pose.
#[derive(Debug, Default, Clone)]
pub struct EssentialFivePoint {
    /// Per datum, bit k set when it is in front for candidate pose k.
    cheirality: Vec<u8>,
}

impl Estimator for EssentialFivePoint {
    type X = CamPoint;
    type Y = CamPoint;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 5;

    fn estimate(&mut self, x: &[CamPoint], y: &[CamPoint], models: &mut Vec<Matrix3<f64>>) {
        let candidates = essential_five_point(x, y);
        if x.len() > Self::MIN_NUM_SAMPLES {
            models.extend(candidates);
            return;
        }
        let rays1: Vec<Vector3<f64>> = x.iter().map(|p| p.ray).collect();
        let rays2: Vec<Vector3<f64>> = y.iter().map(|p| p.ray).collect();
        for e in candidates {
            if let Some((_, valid)) = pose_from_essential(&e, &rays1, &rays2) {
                if valid.len() == x.len() {
                    models.push(e);
                }
            }
        }
    }

    /// Refines the current model on its inliers (falls back to the least-squares
    /// 5-point solver when it has no pose).
    fn local_fit(&mut self, x: &[CamPoint], y: &[CamPoint], current: &Matrix3<f64>, models: &mut Vec<Matrix3<f64>>) {
        match refine_essential(current, x, y) {
            Some(e) => models.push(e),
            None => self.estimate(x, y, models),
        }
    }

    fn partial_residuals(&mut self, x: &[CamPoint], y: &[CamPoint], e: &Matrix3<f64>, out: &mut [f64]) {
        for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
            *r = sampson_error_squared_px(e, p, q);
        }
    }

    /// Points behind a camera of E's pose get an infinite residual. The pose is
    /// the decomposition that puts most points in front, voted by all points,
    /// as COLMAP's `ComputeSquaredTangentSampsonErrorWithCheirality`.
    fn finish_residuals(&mut self, x: &[CamPoint], y: &[CamPoint], e: &Matrix3<f64>, residuals: &mut [f64]) {
        let Some((r1, r2, t)) = decompose_essential(e) else {
            residuals.fill(f64::MAX);
            return;
        };
        self.cheirality.clear();
        let mut counts = [0usize; 4];
        for (p, q) in x.iter().zip(y) {
            // (R, -t) flips both depths of (R, t), so two tests give all four poses.
            let mut bits = 0u8;
            for (k, r) in [r1, r2].iter().enumerate() {
                let ray1_in_cam2 = r * p.ray;
                if is_in_front(&ray1_in_cam2, &q.ray, &t) {
                    bits |= 1 << k;
                } else if is_in_front(&ray1_in_cam2, &q.ray, &-t) {
                    bits |= 1 << (k + 2);
                }
            }
            for (k, count) in counts.iter_mut().enumerate() {
                *count += ((bits >> k) & 1) as usize;
            }
            self.cheirality.push(bits);
        }
        let best_pose = (0..4).fold(0, |best, k| if counts[k] >= counts[best] { k } else { best });
        for (r, &bits) in residuals.iter_mut().zip(&self.cheirality) {
            if bits & (1 << best_pose) == 0 {
                *r = f64::MAX;
            }
        }
    }
}

/// Largest number of Levenberg-Marquardt iterations of the refinement (COLMAP's 25).
const MAX_REFINE_ITERATIONS: usize = 25;

/// Signed Sampson residuals (pixels) of the pose `(rotation, t)`.
fn pose_residuals(rotation: &Matrix3<f64>, t: &Vector3<f64>, x: &[CamPoint], y: &[CamPoint], out: &mut Vec<f64>) {
    let e = t.cross_matrix() * rotation;
    out.clear();
    out.extend(x.iter().zip(y).map(|(p, q)| {
        let squared = sampson_error_squared_px(&e, p, q);
        squared.min(1e300).sqrt() * q.normalized.dot(&(e * p.normalized)).signum()
    }));
}

/// The pose moved by `delta`: a rotation increment (axis-angle, applied on the
/// left) and a step in the tangent plane of the unit translation.
pub(super) fn perturb_pose(
    rotation: &Matrix3<f64>,
    t: &Vector3<f64>,
    tangent: &[Vector3<f64>; 2],
    delta: &SVector<f64, 5>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let step = nalgebra::Rotation3::new(Vector3::new(delta[0], delta[1], delta[2])).into_inner();
    ((step * rotation), (t + tangent[0] * delta[3] + tangent[1] * delta[4]).normalize())
}

/// Refines `E` on its inliers by minimising the pixel Sampson error over the
/// 5-DoF relative pose (Levenberg-Marquardt), as COLMAP's
/// `EssentialMatrixTangentSampsonEstimator::Refine`. `None` when E has no pose.
pub fn refine_essential(e: &Matrix3<f64>, x: &[CamPoint], y: &[CamPoint]) -> Option<Matrix3<f64>> {
    let rays1: Vec<Vector3<f64>> = x.iter().map(|p| p.ray).collect();
    let rays2: Vec<Vector3<f64>> = y.iter().map(|p| p.ray).collect();
    let (pose, valid) = pose_from_essential(e, &rays1, &rays2)?;
    if valid.is_empty() {
        return None;
    }
    let start = (pose.rotation.to_rotation_matrix().into_inner(), pose.translation.vector);
    let (rotation, t) = minimise(&PoseRefinement { x, y }, start, MAX_REFINE_ITERATIONS);
    Some(t.cross_matrix() * rotation)
}

/// The pixel Sampson error of the pose `(rotation, unit t)` on matches `x`, `y`.
struct PoseRefinement<'a> {
    x: &'a [CamPoint],
    y: &'a [CamPoint],
}

impl LeastSquares<5> for PoseRefinement<'_> {
    type State = (Matrix3<f64>, Vector3<f64>);

    fn residuals(&self, (rotation, t): &Self::State, out: &mut Vec<f64>) {
        pose_residuals(rotation, t, self.x, self.y, out);
    }

    fn normal_equations(&self, (rotation, t): &Self::State, residuals: &[f64]) -> (SMatrix<f64, 5, 5>, SVector<f64, 5>) {
        normal_equations(rotation, t, &tangent_basis(t), self.x, self.y, residuals)
    }

    fn step(&self, (rotation, t): &Self::State, delta: &SVector<f64, 5>) -> Self::State {
        perturb_pose(rotation, t, &tangent_basis(t), delta)
    }
}

/// Gauss-Newton normal equations `(J^T J, J^T r)` of the signed Sampson
/// `residuals` of the pose, `J` holding their exact derivatives along the
/// five directions of [`perturb_pose`] (COLMAP differentiates automatically too).
fn normal_equations(
    rotation: &Matrix3<f64>,
    t: &Vector3<f64>,
    tangent: &[Vector3<f64>; 2],
    x: &[CamPoint],
    y: &[CamPoint],
    residuals: &[f64],
) -> (SMatrix<f64, 5, 5>, SVector<f64, 5>) {
    let mut jtj = SMatrix::<f64, 5, 5>::zeros();
    let mut jtr = SVector::<f64, 5>::zeros();
    for ((p, q), &r) in x.iter().zip(y).zip(residuals) {
        let row = sampson_gradient(rotation, t, tangent, p, q);
        jtr += row * r;
        jtj += row * row.transpose();
    }
    (jtj, jtr)
}

/// Derivative of the signed pixel Sampson residual `num / sqrt(denom)` of
/// `E = [t]x R` at `(p, q)` along the rotation increments `e_k` (applied on
/// the left) and the tangent steps of `t`. With `a = R p` and `v = q x t`:
/// `E p = t x a`, `E^T q = R^T v`; a rotation `w` moves them by `t x (w x a)`
/// and `-R^T (w x v)`, a tangent step `b` by `b x a` and `R^T (q x b)`.
fn sampson_gradient(rotation: &Matrix3<f64>, t: &Vector3<f64>, tangent: &[Vector3<f64>; 2], p: &CamPoint, q: &CamPoint) -> SVector<f64, 5> {
    let (j1, j2) = (&p.jacobian, &q.jacobian);
    // Pixel gradients of the epipolar lines: J^T times the first two coordinates.
    let pixel = |j: &Matrix2<f64>, v: &Vector3<f64>| Vector2::new(j[(0, 0)] * v.x + j[(1, 0)] * v.y, j[(0, 1)] * v.x + j[(1, 1)] * v.y);
    let a = rotation * p.normalized;
    let v = q.normalized.cross(t);
    let (ep, etq) = (t.cross(&a), rotation.tr_mul(&v));
    let (g1, g2) = (pixel(j1, &etq), pixel(j2, &ep));
    let denom = g1.norm_squared() + g2.norm_squared();
    if denom == 0.0 {
        return SVector::zeros();
    }
    let num = q.normalized.dot(&ep);
    let s = denom.sqrt();
    let derivative = |d_ep: Vector3<f64>, d_etq: Vector3<f64>| {
        let d_num = q.normalized.dot(&d_ep);
        let d_denom = 2.0 * (g1.dot(&pixel(j1, &d_etq)) + g2.dot(&pixel(j2, &d_ep)));
        d_num / s - 0.5 * num * d_denom / (s * denom)
    };
    let mut gradient = SVector::<f64, 5>::zeros();
    for k in 0..3 {
        let w = Vector3::ith(k, 1.0);
        gradient[k] = derivative(t.cross(&w.cross(&a)), -rotation.tr_mul(&w.cross(&v)));
    }
    for (k, b) in tangent.iter().enumerate() {
        gradient[3 + k] = derivative(b.cross(&a), rotation.tr_mul(&q.normalized.cross(b)));
    }
    gradient
}

/// Two unit vectors spanning the plane orthogonal to the unit vector `t`.
pub(super) fn tangent_basis(t: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if t.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let a = t.cross(&helper).normalize();
    [a, t.cross(&a)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, UnitQuaternion};

    fn scene(n: usize) -> (Matrix3<f64>, Vector3<f64>, Vec<CamPoint>, Vec<CamPoint>) {
        let r = Rotation3::from_euler_angles(0.1, -0.15, 0.2).into_inner();
        let t = Vector3::new(-0.8, 0.3, 0.2);
        let jac = Matrix2::identity() / 600.0;
        let (mut p1, mut p2) = (Vec::new(), Vec::new());
        for i in 0..n {
            let x = Vector3::new((i * 7 % 13) as f64 * 0.4 - 2.5, (i * 5 % 11) as f64 * 0.3 - 1.5, 6.0 + (i * 3 % 7) as f64);
            let y = r * x + t;
            p1.push(CamPoint::new(x.x / x.z, x.y / x.z, jac));
            p2.push(CamPoint::new(y.x / y.z, y.y / y.z, jac));
        }
        (r, t, p1, p2)
    }

    fn max_error(e: &Matrix3<f64>, p1: &[CamPoint], p2: &[CamPoint]) -> f64 {
        p1.iter().zip(p2).map(|(p, q)| sampson_error_squared_px(e, p, q).sqrt()).fold(0.0, f64::max)
    }

    #[test]
    fn five_point_is_exact_on_exact_data() {
        let (r, t, p1, p2) = scene(30);
        let models = essential_five_point(&p1[..5], &p2[..5]);
        assert!(!models.is_empty());
        for e in &models {
            assert!(max_error(e, &p1[..5], &p2[..5]) < 1e-8, "sample error {}", max_error(e, &p1[..5], &p2[..5]));
        }
        let truth = essential_from_pose(&rigid_from_parts(&r, &t)) / 2f64.sqrt();
        let closest = models.iter().map(|e| (e - truth).norm().min((e + truth).norm())).fold(f64::MAX, f64::min);
        assert!(closest < 1e-8, "no model matches the true E ({closest})");
    }

    #[test]
    fn non_minimal_five_point_and_pose_recovery() {
        let (r, t, p1, p2) = scene(30);
        let models = essential_five_point(&p1, &p2);
        let e = models.iter().min_by(|a, b| max_error(a, &p1, &p2).total_cmp(&max_error(b, &p1, &p2))).expect("model");
        assert!(max_error(e, &p1, &p2) < 1e-8, "error {}", max_error(e, &p1, &p2));
        let rays1: Vec<_> = p1.iter().map(|p| p.ray).collect();
        let rays2: Vec<_> = p2.iter().map(|p| p.ray).collect();
        let (pose, valid) = pose_from_essential(e, &rays1, &rays2).expect("pose");
        assert_eq!(valid.len(), 30);
        let truth = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
        assert!(pose.rotation.angle_to(&truth) < 1e-8);
        assert!((pose.translation.vector - t.normalize()).norm() < 1e-8);
    }

    #[test]
    fn sampson_gradient_is_the_derivative_of_the_residuals() {
        let (r, t, p1, p2) = scene(30);
        // Off the true pose, so that the residuals are not all zero.
        let rotation = Rotation3::from_euler_angles(0.01, -0.02, 0.015).into_inner() * r;
        let t = (t.normalize() + Vector3::new(0.02, -0.01, 0.03)).normalize();
        let tangent = tangent_basis(&t);
        let step = 1e-6;
        let residuals_at = |delta: SVector<f64, 5>| {
            let (r, t) = perturb_pose(&rotation, &t, &tangent, &delta);
            let mut out = Vec::new();
            pose_residuals(&r, &t, &p1, &p2, &mut out);
            out
        };
        for k in 0..5 {
            let delta = SVector::<f64, 5>::ith(k, step);
            let (plus, minus) = (residuals_at(delta), residuals_at(-delta));
            for i in 0..p1.len() {
                let numeric = (plus[i] - minus[i]) / (2.0 * step);
                let exact = sampson_gradient(&rotation, &t, &tangent, &p1[i], &p2[i])[k];
                assert!((numeric - exact).abs() <= 1e-5 * (1.0 + exact.abs()), "direction {k}, point {i}: {numeric} vs {exact}");
            }
        }
    }

    #[test]
    fn estimator_marks_points_behind_the_cameras() {
        let (r, t, mut p1, mut p2) = scene(30);
        let e = essential_five_point(&p1, &p2)[0];
        // A point behind both cameras satisfies the epipolar constraint exactly
        // but cannot be an inlier of the pose.
        let behind = Vector3::new(0.5, 0.2, -5.0);
        let in_cam2 = r * behind + t;
        let jac = p1[0].jacobian;
        p1.push(CamPoint::new(behind.x / behind.z, behind.y / behind.z, jac));
        p2.push(CamPoint::new(in_cam2.x / in_cam2.z, in_cam2.y / in_cam2.z, jac));
        assert!(sampson_error_squared_px(&e, &p1[30], &p2[30]) < 1e-12);
        let mut estimator = EssentialFivePoint::default();
        let mut residuals = Vec::new();
        estimator.residuals(&p1, &p2, &e, &mut residuals);
        assert!(residuals[..30].iter().all(|&r| r < 1e-12), "{residuals:?}");
        assert_eq!(residuals[30], f64::MAX);
    }
}
