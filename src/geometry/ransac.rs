//! LO-RANSAC as COLMAP's `optim/loransac.h`: random minimal samples, the
//! inlier-count-then-residual-sum support (`InlierSupportMeasurer`), local
//! optimisation of every new best model by re-fitting on its inliers, and the
//! dynamic stopping criterion of Schönberger, Larsson and Pollefeys (2025).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// COLMAP's `RANSACOptions`.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacOptions {
    /// Largest error (pixels, not squared) of an inlier.
    pub max_error: f64,
    /// A priori minimum inlier ratio; caps the number of trials.
    pub min_inlier_ratio: f64,
    /// Probability that at least one sample was outlier free when stopping.
    pub confidence: f64,
    /// Factor on the dynamically computed number of trials.
    pub dyn_num_trials_multiplier: f64,
    /// Trials always run.
    pub min_num_trials: usize,
    /// Trials never exceeded.
    pub max_num_trials: usize,
    /// Seed of the sampler. `None` draws one from the operating system (COLMAP's -1).
    pub random_seed: Option<u64>,
}

impl Default for RansacOptions {
    /// COLMAP's defaults inside `TwoViewGeometryOptions`.
    fn default() -> Self {
        Self {
            max_error: 4.0,
            min_inlier_ratio: 0.25,
            confidence: 0.999,
            dyn_num_trials_multiplier: 3.0,
            min_num_trials: 100,
            max_num_trials: 10000,
            random_seed: Some(0),
        }
    }
}

/// A model estimator: minimal or non-minimal fit, and squared residuals of all data.
pub trait Estimator {
    /// One datum of the first image.
    type X: Copy;
    /// The corresponding datum of the second image.
    type Y: Copy;
    /// The estimated model.
    type Model: Clone;
    /// Smallest number of data the estimator fits.
    const MIN_NUM_SAMPLES: usize;
    /// Fits models to `x`, `y` (at least `MIN_NUM_SAMPLES`), appending them to `models`.
    fn estimate(&mut self, x: &[Self::X], y: &[Self::Y], models: &mut Vec<Self::Model>);
    /// Local optimisation: a model fitted to the inliers `x`, `y` of `current`.
    /// By default a fresh (non-minimal) estimate; estimators that can refine
    /// `current` in place override it, as COLMAP's `Refine`.
    fn local_fit(&mut self, x: &[Self::X], y: &[Self::Y], current: &Self::Model, models: &mut Vec<Self::Model>) {
        let _ = current;
        self.estimate(x, y, models);
    }
    /// Squared residuals of the data `x`, `y` (any contiguous run of the data
    /// set) under `model`, one per datum into `out`.
    fn partial_residuals(&mut self, x: &[Self::X], y: &[Self::Y], model: &Self::Model, out: &mut [f64]);

    /// Adjusts the residuals of the whole data set for what only all data
    /// decide together (the essential matrix's cheirality vote). It may only
    /// raise residuals, so that the partial ones bound the inlier count.
    fn finish_residuals(&mut self, x: &[Self::X], y: &[Self::Y], model: &Self::Model, residuals: &mut [f64]) {
        let _ = (x, y, model, residuals);
    }

    /// Squared residual of every datum under `model`, written into `residuals`.
    fn residuals(&mut self, x: &[Self::X], y: &[Self::Y], model: &Self::Model, residuals: &mut Vec<f64>) {
        residuals.resize(x.len(), 0.0);
        self.partial_residuals(x, y, model, residuals);
        self.finish_residuals(x, y, model, residuals);
    }

    /// The support of `model`, with all its residuals in `residuals`, when it
    /// is better than `to_beat`; `None` (residuals incomplete) otherwise.
    ///
    /// COLMAP scores every datum of every model. Here the residuals come in
    /// chunks and the scoring stops once the data so far show that the model
    /// cannot be better (too many outliers, or a tie at best with a larger
    /// residual sum): most RANSAC hypotheses are rejected after a fraction of
    /// the data, with the same outcome.
    fn support_if_better(
        &mut self,
        x: &[Self::X],
        y: &[Self::Y],
        model: &Self::Model,
        max_residual: f64,
        to_beat: &Support,
        residuals: &mut Vec<f64>,
    ) -> Option<Support> {
        residuals.resize(x.len(), 0.0);
        let mut so_far = Support { num_inliers: 0, residual_sum: 0.0 };
        for start in (0..x.len()).step_by(SCORING_CHUNK) {
            let end = (start + SCORING_CHUNK).min(x.len());
            let chunk = &mut residuals[start..end];
            self.partial_residuals(&x[start..end], &y[start..end], model, chunk);
            so_far.add(chunk, max_residual);
            if !so_far.can_still_beat(x.len() - end, to_beat) {
                return None;
            }
        }
        self.finish_residuals(x, y, model, residuals);
        let support = Support::evaluate(residuals, max_residual);
        support.is_better_than(to_beat).then_some(support)
    }
}

/// Data scored between two checks of whether a model can still win: small
/// enough to stop early, large enough for the residual loops to vectorise.
const SCORING_CHUNK: usize = 128;

/// How well a model is supported: more inliers first, then a smaller residual sum.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Support {
    /// Number of data with residual at most the threshold.
    pub num_inliers: usize,
    /// Sum of the squared residuals of the inliers.
    pub residual_sum: f64,
}

impl Default for Support {
    fn default() -> Self {
        Self { num_inliers: 0, residual_sum: f64::MAX }
    }
}

impl Support {
    /// Support of squared `residuals` under the squared threshold `max_residual`.
    pub fn evaluate(residuals: &[f64], max_residual: f64) -> Self {
        let mut support = Support { num_inliers: 0, residual_sum: 0.0 };
        support.add(residuals, max_residual);
        support
    }

    /// Adds the inliers among the next squared `residuals`.
    fn add(&mut self, residuals: &[f64], max_residual: f64) {
        for &r in residuals {
            if r <= max_residual {
                self.num_inliers += 1;
                self.residual_sum += r;
            }
        }
    }

    /// Whether a model with this support on its first data, `num_left` data
    /// still unscored, can end up better than `other`. Residuals are never
    /// negative, so the sum can only grow (in floating point too).
    pub fn can_still_beat(&self, num_left: usize, other: &Support) -> bool {
        let most = self.num_inliers + num_left;
        most > other.num_inliers || (most == other.num_inliers && self.residual_sum < other.residual_sum)
    }

    /// COLMAP's `InlierSupportMeasurer::IsLeftBetter`.
    pub fn is_better_than(&self, other: &Support) -> bool {
        self.num_inliers > other.num_inliers || (self.num_inliers == other.num_inliers && self.residual_sum < other.residual_sum)
    }
}

/// Outcome of a robust estimation.
#[derive(Debug, Clone)]
pub struct Report<M> {
    /// Whether a model with at least a minimal sample of inliers was found.
    pub success: bool,
    /// Number of random samples drawn.
    pub num_trials: usize,
    /// Support of the best model.
    pub support: Support,
    /// One flag per datum: inlier of the best model.
    pub inlier_mask: Vec<bool>,
    /// The best model (`None` when no sample gave one).
    pub model: Option<M>,
}

impl<M> Report<M> {
    fn failure(num_trials: usize) -> Self {
        Self { success: false, num_trials, support: Support::default(), inlier_mask: Vec::new(), model: None }
    }
}

/// Number of trials after which a sample of `sample_size` was outlier free with
/// probability `confidence`, given the current inlier count.
///
/// The probability of an all-inlier sample is drawn without replacement
/// (`prod (k - i) / (n - i)`), not `ratio^sample_size`, as COLMAP does.
pub fn compute_num_trials(num_inliers: usize, num_samples: usize, sample_size: usize, confidence: f64, multiplier: f64) -> usize {
    let prob_failure = 1.0 - confidence;
    if prob_failure <= 0.0 {
        return usize::MAX;
    }
    let mut prob_inlier = 1.0;
    for i in 0..sample_size {
        prob_inlier *= (num_inliers as f64 - i as f64).max(0.0) / (num_samples as f64 - i as f64);
    }
    let prob_outlier = 1.0 - prob_inlier;
    if prob_outlier <= 0.0 {
        return 1;
    }
    if prob_outlier >= 1.0 {
        return usize::MAX;
    }
    let trials = (prob_failure.ln() / prob_outlier.ln() * multiplier).ceil();
    if trials >= usize::MAX as f64 {
        usize::MAX
    } else {
        trials as usize
    }
}

/// Draws minimal samples by a partial Fisher-Yates shuffle of a persistent index
/// permutation, as COLMAP's `RandomSampler`.
struct RandomSampler {
    indices: Vec<usize>,
    rng: ChaCha8Rng,
}

impl RandomSampler {
    fn new(num_data: usize, seed: Option<u64>) -> Self {
        let rng = match seed {
            Some(seed) => ChaCha8Rng::seed_from_u64(seed),
            None => ChaCha8Rng::from_rng(&mut rand::rng()),
        };
        Self { indices: (0..num_data).collect(), rng }
    }

    /// The first `size` entries of the shuffled permutation.
    fn sample(&mut self, size: usize) -> &[usize] {
        let n = self.indices.len();
        for i in 0..size {
            let j = self.rng.random_range(i..n);
            self.indices.swap(i, j);
        }
        &self.indices[..size]
    }
}

/// LO-RANSAC with a minimal estimator `E` and a local (non-minimal) estimator `L`.
pub struct LoRansac<E, L> {
    options: RansacOptions,
    /// Minimal-sample estimator.
    pub estimator: E,
    /// Estimator re-fitting a model on all of its inliers.
    pub local_estimator: L,
}

/// Largest number of re-fits of one local optimisation (COLMAP's `kMaxNumLocalTrials`).
const MAX_NUM_LOCAL_TRIALS: usize = 10;

/// Scratch buffers of one estimation, allocated once.
struct Buffers<X, Y, M> {
    residuals: Vec<f64>,
    best_local_residuals: Vec<f64>,
    x_sample: Vec<X>,
    y_sample: Vec<Y>,
    x_inliers: Vec<X>,
    y_inliers: Vec<Y>,
    models: Vec<M>,
    local_models: Vec<M>,
}

impl<E, L> LoRansac<E, L>
where
    E: Estimator,
    L: Estimator<X = E::X, Y = E::Y, Model = E::Model>,
{
    /// Caps `max_num_trials` by the trials that `min_inlier_ratio` implies, as COLMAP's constructor.
    pub fn new(options: &RansacOptions, estimator: E, local_estimator: L) -> Self {
        const NUM_SAMPLES: usize = 100_000;
        let mut options = options.clone();
        let implied = compute_num_trials(
            (options.min_inlier_ratio * NUM_SAMPLES as f64) as usize,
            NUM_SAMPLES,
            E::MIN_NUM_SAMPLES,
            options.confidence,
            options.dyn_num_trials_multiplier,
        );
        options.max_num_trials = options.max_num_trials.min(implied);
        Self { options, estimator, local_estimator }
    }

    /// Robustly fits a model to the correspondences `x[i] <-> y[i]`.
    pub fn estimate(&mut self, x: &[E::X], y: &[E::Y]) -> Report<E::Model> {
        assert_eq!(x.len(), y.len(), "LO-RANSAC needs as many data in both images");
        let num_data = x.len();
        if num_data < E::MIN_NUM_SAMPLES {
            return Report::failure(0);
        }
        let max_residual = self.options.max_error * self.options.max_error;
        let mut sampler = RandomSampler::new(num_data, self.options.random_seed);
        let mut buf = Buffers {
            residuals: Vec::with_capacity(num_data),
            best_local_residuals: Vec::with_capacity(num_data),
            x_sample: Vec::with_capacity(E::MIN_NUM_SAMPLES),
            y_sample: Vec::with_capacity(E::MIN_NUM_SAMPLES),
            x_inliers: Vec::with_capacity(num_data),
            y_inliers: Vec::with_capacity(num_data),
            models: Vec::new(),
            local_models: Vec::new(),
        };
        let mut best_support = Support::default();
        let mut best_model: Option<(E::Model, bool)> = None;
        let mut dyn_max_num_trials = self.options.max_num_trials;
        let mut num_trials = 0;

        'trials: while num_trials < self.options.max_num_trials {
            let trial = num_trials;
            num_trials += 1;
            buf.x_sample.clear();
            buf.y_sample.clear();
            for &i in sampler.sample(E::MIN_NUM_SAMPLES) {
                buf.x_sample.push(x[i]);
                buf.y_sample.push(y[i]);
            }
            buf.models.clear();
            self.estimator.estimate(&buf.x_sample, &buf.y_sample, &mut buf.models);
            let models = std::mem::take(&mut buf.models);
            for model in &models {
                let scored = self.estimator.support_if_better(x, y, model, max_residual, &best_support, &mut buf.residuals);
                if let Some(support) = scored {
                    let (local_support, local_model, is_local) = self.optimize_locally(x, y, model, support, max_residual, &mut buf);
                    if local_support.is_better_than(&best_support) {
                        best_support = local_support;
                        best_model = Some((local_model, is_local));
                        dyn_max_num_trials = compute_num_trials(
                            best_support.num_inliers,
                            num_data,
                            E::MIN_NUM_SAMPLES,
                            self.options.confidence,
                            self.options.dyn_num_trials_multiplier,
                        );
                    }
                }
                if trial >= dyn_max_num_trials && trial >= self.options.min_num_trials {
                    buf.models = models;
                    break 'trials;
                }
            }
            buf.models = models;
        }
        self.report(x, y, best_model, best_support, num_trials, max_residual)
    }

    /// Re-fits `model` on its inliers while that improves the support.
    /// `buf.residuals` holds the residuals of `model` on entry.
    fn optimize_locally(
        &mut self,
        x: &[E::X],
        y: &[E::Y],
        model: &E::Model,
        support: Support,
        max_residual: f64,
        buf: &mut Buffers<E::X, E::Y, E::Model>,
    ) -> (Support, E::Model, bool) {
        let mut best = (support, model.clone(), false);
        if support.num_inliers <= E::MIN_NUM_SAMPLES || support.num_inliers < L::MIN_NUM_SAMPLES {
            return best;
        }
        for _ in 0..MAX_NUM_LOCAL_TRIALS {
            buf.x_inliers.clear();
            buf.y_inliers.clear();
            for (i, &r) in buf.residuals.iter().enumerate() {
                if r <= max_residual {
                    buf.x_inliers.push(x[i]);
                    buf.y_inliers.push(y[i]);
                }
            }
            buf.local_models.clear();
            self.local_estimator.local_fit(&buf.x_inliers, &buf.y_inliers, &best.1, &mut buf.local_models);
            let mut improved = false;
            let local_models = std::mem::take(&mut buf.local_models);
            for local_model in &local_models {
                let scored = self.local_estimator.support_if_better(x, y, local_model, max_residual, &best.0, &mut buf.residuals);
                if let Some(local_support) = scored {
                    best = (local_support, local_model.clone(), true);
                    improved = true;
                    std::mem::swap(&mut buf.residuals, &mut buf.best_local_residuals);
                }
            }
            buf.local_models = local_models;
            if !improved {
                break;
            }
            // The next re-fit takes the inliers of the best local model.
            std::mem::swap(&mut buf.residuals, &mut buf.best_local_residuals);
        }
        best
    }

    fn report(
        &mut self,
        x: &[E::X],
        y: &[E::Y],
        best_model: Option<(E::Model, bool)>,
        support: Support,
        num_trials: usize,
        max_residual: f64,
    ) -> Report<E::Model> {
        let Some((model, is_local)) = best_model else {
            return Report::failure(num_trials);
        };
        let success = support.num_inliers >= E::MIN_NUM_SAMPLES;
        let mut inlier_mask = Vec::new();
        if success {
            let mut residuals = Vec::with_capacity(x.len());
            if is_local {
                self.local_estimator.residuals(x, y, &model, &mut residuals);
            } else {
                self.estimator.residuals(x, y, &model, &mut residuals);
            }
            inlier_mask = residuals.iter().map(|&r| r <= max_residual).collect();
        }
        Report { success, num_trials, support, inlier_mask, model: Some(model) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trials_follow_the_sampling_without_replacement_formula() {
        // All inliers: a single trial is enough.
        assert_eq!(compute_num_trials(100, 100, 5, 0.999, 3.0), 1);
        // Fewer inliers than a sample: never confident.
        assert_eq!(compute_num_trials(3, 100, 5, 0.999, 3.0), usize::MAX);
        let p: f64 = (0..4).map(|i| (50.0 - i as f64) / (100.0 - i as f64)).product();
        let expected = ((0.001f64).ln() / (1.0 - p).ln() * 3.0).ceil() as usize;
        assert_eq!(compute_num_trials(50, 100, 4, 0.999, 3.0), expected);
    }

    #[test]
    fn support_prefers_more_inliers_then_smaller_residuals() {
        let a = Support { num_inliers: 10, residual_sum: 5.0 };
        let b = Support { num_inliers: 10, residual_sum: 4.0 };
        let c = Support { num_inliers: 11, residual_sum: 50.0 };
        assert!(b.is_better_than(&a));
        assert!(c.is_better_than(&b));
        assert!(!a.is_better_than(&a));
        assert!(a.is_better_than(&Support::default()));
    }

    #[test]
    fn sampler_draws_distinct_indices_reproducibly() {
        let mut s1 = RandomSampler::new(20, Some(7));
        let mut s2 = RandomSampler::new(20, Some(7));
        for _ in 0..50 {
            let a = s1.sample(5).to_vec();
            assert_eq!(a, s2.sample(5));
            let mut sorted = a.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), 5);
        }
    }
}
