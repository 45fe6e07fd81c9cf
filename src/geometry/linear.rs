//! Linear algebra shared by the DLT-style solvers: Hartley normalisation and
//! null spaces of stacked linear constraints.

use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector2};

/// 9x9 matrix, the normal matrix `A^T A` of constraints on a 3x3 model.
pub type Matrix9 = SMatrix<f64, 9, 9>;
/// A 3x3 model stacked row by row.
pub type Vector9 = SVector<f64, 9>;

/// Centres points on their centroid and scales their RMS distance to sqrt(2)
/// (COLMAP's `CenterAndNormalizeImagePoints`). Returns the points and `normed_from_orig`.
pub fn center_and_normalize(points: &[Vector2<f64>]) -> (Vec<Vector2<f64>>, Matrix3<f64>) {
    let n = points.len().max(1) as f64;
    let centroid = points.iter().fold(Vector2::zeros(), |s, p| s + p) / n;
    let rms = (points.iter().map(|p| (p - centroid).norm_squared()).sum::<f64>() / n).sqrt();
    let scale = if rms > 0.0 { std::f64::consts::SQRT_2 / rms } else { 1.0 };
    let transform = Matrix3::new(scale, 0.0, -scale * centroid.x, 0.0, scale, -scale * centroid.y, 0.0, 0.0, 1.0);
    let normed = points.iter().map(|p| (p - centroid) * scale).collect();
    (normed, transform)
}

/// Adds the constraint row `a` (one linear equation `a . m = 0` on the stacked
/// model `m`) to the normal matrix.
pub fn add_constraint(normal: &mut Matrix9, a: &[f64; 9]) {
    for i in 0..9 {
        if a[i] == 0.0 {
            continue;
        }
        for j in i..9 {
            normal[(i, j)] += a[i] * a[j];
        }
    }
}

/// The `K` eigenvectors of the smallest eigenvalues of the (upper-triangle filled)
/// normal matrix, smallest first: the (least-squares) null space of the constraints.
pub fn null_space<const K: usize>(normal: &Matrix9) -> [Vector9; K] {
    let symmetric = Matrix9::from_fn(|i, j| if i <= j { normal[(i, j)] } else { normal[(j, i)] });
    let eigen = SymmetricEigen::new(symmetric);
    let mut order: [usize; 9] = std::array::from_fn(|i| i);
    order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
    std::array::from_fn(|k| eigen.eigenvectors.column(order[k]).into_owned())
}

/// A stacked 3x3 model (row major) as a matrix.
pub fn to_matrix3(m: &Vector9) -> Matrix3<f64> {
    Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8])
}

/// The closest matrix of rank two (smallest singular value set to zero).
pub fn enforce_rank2(m: &Matrix3<f64>) -> Matrix3<f64> {
    let mut svd = m.svd(true, true);
    let smallest = svd.singular_values.imin();
    svd.singular_values[smallest] = 0.0;
    svd.recompose().unwrap_or(*m)
}
