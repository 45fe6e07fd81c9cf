//! Real roots of univariate polynomials, as the minimal solvers need them
//! (the cubic of the 7-point solver, the degree-10 polynomial of the 5-point solver).

use nalgebra::{DMatrix, Schur};

/// Roots whose imaginary part is below this are taken as real (as COLMAP's 5-point solver).
const MAX_ROOT_IMAG: f64 = 1e-10;

/// Bound on the QR sweeps of one companion matrix, per degree: Francis steps
/// split off an eigenvalue in a handful of sweeps, and nalgebra's default (no
/// bound) can spin forever on data a minimal sample makes ill-conditioned.
const MAX_SCHUR_SWEEPS_PER_DEGREE: usize = 50;

/// Real roots of `c[0] + c[1] x + ... + c[n] x^n` (ascending coefficients).
///
/// The roots are the eigenvalues of the companion matrix; leading coefficients that
/// vanish (relative to the largest one) lower the degree first. No roots when the
/// eigenvalue iteration does not converge.
pub fn real_roots(coeffs: &[f64]) -> Vec<f64> {
    let scale = coeffs.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if scale == 0.0 || !scale.is_finite() {
        return Vec::new();
    }
    let mut degree = coeffs.len() - 1;
    while degree > 0 && coeffs[degree].abs() <= 1e-14 * scale {
        degree -= 1;
    }
    match degree {
        0 => Vec::new(),
        1 => vec![-coeffs[0] / coeffs[1]],
        _ => companion_eigenvalues(&coeffs[..=degree]),
    }
}

fn companion_eigenvalues(coeffs: &[f64]) -> Vec<f64> {
    let degree = coeffs.len() - 1;
    let lead = coeffs[degree];
    let mut companion = DMatrix::<f64>::zeros(degree, degree);
    for i in 1..degree {
        companion[(i, i - 1)] = 1.0;
    }
    for i in 0..degree {
        companion[(i, degree - 1)] = -coeffs[i] / lead;
    }
    let Some(schur) = Schur::try_new(companion, f64::EPSILON, MAX_SCHUR_SWEEPS_PER_DEGREE * degree) else { return Vec::new() };
    schur.complex_eigenvalues().iter().filter(|z| z.im.abs() <= MAX_ROOT_IMAG && z.re.is_finite()).map(|z| z.re).collect()
}

/// Product of two ascending-coefficient polynomials.
pub fn multiply(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut product = vec![0.0; a.len() + b.len() - 1];
    for (i, &ai) in a.iter().enumerate() {
        for (j, &bj) in b.iter().enumerate() {
            product[i + j] += ai * bj;
        }
    }
    product
}

/// `a += sign * b`, growing `a` when `b` is longer.
pub fn accumulate(a: &mut Vec<f64>, b: &[f64], sign: f64) {
    if a.len() < b.len() {
        a.resize(b.len(), 0.0);
    }
    for (ai, &bi) in a.iter_mut().zip(b) {
        *ai += sign * bi;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_roots_are_found() {
        // (x - 1)(x + 2)(x - 3) = x^3 - 2x^2 - 5x + 6
        let mut roots = real_roots(&[6.0, -5.0, -2.0, 1.0]);
        roots.sort_by(f64::total_cmp);
        let expected = [-2.0, 1.0, 3.0];
        for (r, e) in roots.iter().zip(expected) {
            assert!((r - e).abs() < 1e-10, "{roots:?}");
        }
        assert_eq!(roots.len(), 3);
    }

    #[test]
    fn complex_roots_are_dropped() {
        // (x^2 + 1)(x - 0.5)
        let roots = real_roots(&multiply(&[1.0, 0.0, 1.0], &[-0.5, 1.0]));
        assert_eq!(roots.len(), 1);
        assert!((roots[0] - 0.5).abs() < 1e-12);
    }
}
