//! Levenberg-Marquardt as COLMAP's refinements run it through Ceres: a
//! damping of `lambda` times J^T J's diagonal, tenfold up on a rejected step
//! and down on an accepted one, stopping when a step gains less than Ceres'
//! default function tolerance or none is accepted.
use nalgebra::{SMatrix, SVector};

/// A least-squares problem whose state moves by steps of `N` parameters.
pub(crate) trait LeastSquares<const N: usize> {
    type State;

    /// The residuals at `state` into `out` (cleared first).
    fn residuals(&self, state: &Self::State, out: &mut Vec<f64>);

    /// `(J^T J, J^T r)` at `state`, `r` its `residuals`, `J` along the steps of [`Self::step`].
    fn normal_equations(&self, state: &Self::State, residuals: &[f64]) -> (SMatrix<f64, N, N>, SVector<f64, N>);

    /// `state` moved by `delta`.
    fn step(&self, state: &Self::State, delta: &SVector<f64, N>) -> Self::State;
}

/// Ceres' default function tolerance: a relative gain below it ends the run.
const FUNCTION_TOLERANCE: f64 = 1e-6;

/// The state after at most `max_iterations` accepted steps from `start`.
pub(crate) fn minimise<const N: usize, P: LeastSquares<N>>(problem: &P, start: P::State, max_iterations: usize) -> P::State {
    let mut state = start;
    let (mut current, mut trial) = (Vec::new(), Vec::new());
    problem.residuals(&state, &mut current);
    let mut cost: f64 = current.iter().map(|r| r * r).sum();
    let mut lambda = 1e-4;
    for _ in 0..max_iterations {
        let (jtj, jtr) = problem.normal_equations(&state, &current);
        let mut improved = false;
        while lambda < 1e10 {
            let mut damped = jtj;
            for i in 0..N {
                damped[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(delta) = damped.cholesky().map(|c| c.solve(&-jtr)) else { break };
            let next = problem.step(&state, &delta);
            problem.residuals(&next, &mut trial);
            let trial_cost: f64 = trial.iter().map(|v| v * v).sum();
            if trial_cost < cost {
                improved = cost - trial_cost >= FUNCTION_TOLERANCE * cost;
                (state, cost) = (next, trial_cost);
                std::mem::swap(&mut current, &mut trial);
                lambda = (lambda / 10.0).max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    state
}

/// `(J^T J, J^T r)` of `problem` at `state` with `J` by central differences
/// along each of the `N` steps (`residuals` are those at `state`): for
/// refinements whose analytic Jacobian is not worth its algebra.
pub(crate) fn numerical_normal_equations<const N: usize, P: LeastSquares<N>>(
    problem: &P,
    state: &P::State,
    residuals: &[f64],
) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
    const STEP: f64 = 1e-6;
    let (mut plus, mut minus) = (Vec::new(), Vec::new());
    let mut jacobian = vec![SVector::<f64, N>::zeros(); residuals.len()];
    for d in 0..N {
        let delta = SVector::<f64, N>::from_fn(|i, _| if i == d { STEP } else { 0.0 });
        problem.residuals(&problem.step(state, &delta), &mut plus);
        problem.residuals(&problem.step(state, &-delta), &mut minus);
        for (row, (a, b)) in jacobian.iter_mut().zip(plus.iter().zip(&minus)) {
            row[d] = (a - b) / (2.0 * STEP);
        }
    }
    let jtj: SMatrix<f64, N, N> = jacobian.iter().map(|j| j * j.transpose()).sum();
    let jtr: SVector<f64, N> = jacobian.iter().zip(residuals).map(|(j, r)| j * *r).sum();
    (jtj, jtr)
}
