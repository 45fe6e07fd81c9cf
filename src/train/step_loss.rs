//! A step's losses from its pairs', and its gradient.
//!
//! The step's loss is the mean of each term over the pairs that have it
//! (the descriptor loss, the matchability loss, `L_K`). Its gradient is the
//! sum of the pairs' shares (each term of a pair divided by that count),
//! each share with a backward pass of its own, in pair order. The pairs'
//! forward and backward passes then run in parallel: one pair's serial graph
//! bookkeeping (candle's op-by-op nodes and its gradient sums, on one
//! thread) overlaps another pair's kernels.
use std::collections::BTreeMap;

use candle_core::backprop::GradStore;
use candle_core::{Device, Result, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::data::TrainingPair;
use super::keypoint_losses::{keypoint_loss, KeypointLoss};
use super::losses::{stage1_loss, Stage1Loss};
use super::stage::Stage;
use crate::model::{Compute, Rdd};

/// Correspondences per pair in the dual-softmax (`N x N`).
pub const MAX_MATCHES: usize = 1024;
/// Stage 2's random points draw from the seed plus this (the pairs draw from the seed itself).
const RANDOM_POINTS_SEED_OFFSET: u64 = 0x6b65_7970_6f69_6e74;

/// One pair's losses, with their graphs: the stage's terms that apply to it.
#[derive(Debug, Clone)]
pub struct PairLoss {
    pub descriptor: Option<Stage1Loss>,
    pub keypoint: Option<KeypointLoss>,
}

/// The losses of one batch (the means of its pairs'), with their graphs.
#[derive(Debug, Clone)]
pub struct StepLoss {
    pub descriptor: Option<Stage1Loss>,
    pub keypoint: Option<KeypointLoss>,
}

impl StepLoss {
    /// The means of the pairs' terms, each over the pairs that have it.
    pub fn mean(pairs: &[PairLoss]) -> Result<Self> {
        let descriptor: Vec<Stage1Loss> = pairs.iter().filter_map(|p| p.descriptor.clone()).collect();
        let keypoint: Vec<KeypointLoss> = pairs.iter().filter_map(|p| p.keypoint.clone()).collect();
        Ok(Self {
            descriptor: if descriptor.is_empty() { None } else { Some(Stage1Loss::mean(&descriptor)?) },
            keypoint: if keypoint.is_empty() { None } else { Some(KeypointLoss::mean(&keypoint)?) },
        })
    }

    /// The loss minimised: `L_D`, `L_K` or their sum.
    pub fn total(&self) -> Result<Tensor> {
        match (&self.descriptor, &self.keypoint) {
            (Some(d), Some(k)) => d.total()? + k.total()?,
            (Some(d), None) => d.total(),
            (None, Some(k)) => k.total(),
            (None, None) => candle_core::bail!("a step without losses"),
        }
    }
}

/// What the losses of a pair depend on besides the pair.
#[derive(Clone, Copy)]
pub struct PairLosses<'a> {
    pub network: &'a Rdd,
    pub stage: Stage,
    pub compute: Compute,
    pub device: &'a Device,
    pub seed: u64,
}

impl PairLosses<'_> {
    /// The losses of pair `k` of the batch of step `index`.
    pub fn of(&self, pair: &TrainingPair, index: usize, k: usize) -> Result<PairLoss> {
        let image_a = pair.image_a.to_tensor(self.device)?;
        let image_b = pair.image_b.to_tensor(self.device)?;
        match pair.homography() {
            Some(truth) if self.stage.has_keypoint_loss() => {
                // The descriptor outputs enter L_K detached (keypoint_loss),
                // so that the descriptor branch only ever sees L_D.
                let (a, b) = (self.network.forward(&image_a)?, self.network.forward(&image_b)?);
                let descriptor = if self.stage.has_descriptor_loss() {
                    Some(stage1_loss(self.compute, &a.descriptor, &b.descriptor, pair, MAX_MATCHES)?)
                } else {
                    None
                };
                let keypoint = keypoint_loss(&a, &b, &truth.homography, &mut random_points(self.seed, index, k))?;
                Ok(PairLoss { descriptor, keypoint: Some(keypoint) })
            }
            // Stage 1, or a real pair (no keypoint ground truth; stage 2
            // refuses scenes, so its pairs all take the arm above).
            _ => {
                let (a, b) = (self.network.forward_descriptor(&image_a)?, self.network.forward_descriptor(&image_b)?);
                Ok(PairLoss { descriptor: Some(stage1_loss(self.compute, &a, &b, pair, MAX_MATCHES)?), keypoint: None })
            }
        }
    }

    /// The losses of every pair of the batch of step `index`, pairs in parallel.
    pub fn of_batch(&self, pairs: &[TrainingPair], index: usize) -> Result<Vec<PairLoss>> {
        pairs.par_iter().enumerate().map(|(k, pair)| self.of(pair, index, k)).collect()
    }
}

/// Stage 2's random points of pair `k` of step `index`: the step's stream,
/// each pair at a stretch of its own (a pair draws a few thousand words), so
/// that a pair draws the same points whatever runs before it.
fn random_points(seed: u64, index: usize, k: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_add(RANDOM_POINTS_SEED_OFFSET));
    rng.set_stream(index as u64);
    rng.set_word_pos((k as u128) << 40);
    rng
}

/// The gradient of [`StepLoss::total`] of `pairs` for `vars`: each pair's
/// share with its own backward pass, pairs in parallel, the shares' gradients
/// added in pair order.
pub fn step_gradient(pairs: &[PairLoss], vars: &BTreeMap<String, Var>) -> Result<GradStore> {
    let count = |has: fn(&PairLoss) -> bool| pairs.iter().filter(|p| has(p)).count().max(1) as f64;
    let counts = Counts {
        descriptor: count(|p| p.descriptor.is_some()),
        matchability: count(|p| p.descriptor.as_ref().is_some_and(|d| d.matchability.is_some())),
        keypoint: count(|p| p.keypoint.is_some()),
    };
    let stores: Vec<GradStore> = pairs.par_iter().map(|pair| counts.share(pair)?.backward()).collect::<Result<_>>()?;
    let mut stores = stores.into_iter();
    let Some(mut total) = stores.next() else { candle_core::bail!("a step without pairs") };
    for store in stores {
        for var in vars.values() {
            let Some(grad) = store.get(var.as_tensor()) else { continue };
            let sum = match total.get(var.as_tensor()) {
                Some(sum) => (sum + grad)?,
                None => grad.clone(),
            };
            total.insert(var.as_tensor(), sum);
        }
    }
    Ok(total)
}

/// How many pairs of a step have each term.
struct Counts {
    descriptor: f64,
    matchability: f64,
    keypoint: f64,
}

impl Counts {
    /// A pair's share of the step's loss: its terms, each divided by the
    /// number of pairs that have it (the shares add up to the means' total).
    fn share(&self, pair: &PairLoss) -> Result<Tensor> {
        let mut terms = Vec::with_capacity(3);
        if let Some(d) = &pair.descriptor {
            terms.push((&d.descriptor / self.descriptor)?);
            if let Some(m) = &d.matchability {
                terms.push((m / self.matchability)?);
            }
        }
        if let Some(k) = &pair.keypoint {
            terms.push((k.total()? / self.keypoint)?);
        }
        let mut terms = terms.into_iter();
        let Some(first) = terms.next() else { candle_core::bail!("a pair without losses") };
        terms.try_fold(first, |sum, term| sum + term)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Losses of one variable `x` (`[2]`): a homography pair with every
    /// term, a real pair with the descriptor loss alone, and a homography
    /// pair of stage 2's keypoint loss alone, so that each term has its own count.
    fn pairs(x: &Var) -> Result<Vec<PairLoss>> {
        let x = x.as_tensor();
        let term = |scale: f64, power: i32| -> Result<Tensor> { (x.powf(power as f64)? * scale)?.sum_all() };
        let keypoint = |s: f64| -> Result<KeypointLoss> {
            Ok(KeypointLoss { reprojection: term(s, 2)?, reliability: term(0.5 * s, 3)?, peaky: term(2.0 * s, 1)?, matches: 3.0 })
        };
        Ok(vec![
            PairLoss {
                descriptor: Some(Stage1Loss { descriptor: term(1.0, 2)?, matchability: Some(term(3.0, 1)?) }),
                keypoint: Some(keypoint(1.0)?),
            },
            PairLoss { descriptor: Some(Stage1Loss { descriptor: term(-2.0, 3)?, matchability: None }), keypoint: None },
            PairLoss { descriptor: None, keypoint: Some(keypoint(-1.5)?) },
        ])
    }

    #[test]
    fn the_pairs_shares_give_the_gradient_of_the_means() -> Result<()> {
        let x = Var::new(&[0.7f32, -1.3], &Device::Cpu)?;
        let vars = BTreeMap::from([("x".to_string(), x.clone())]);
        let losses = pairs(&x)?;
        let shares = step_gradient(&losses, &vars)?;
        let means = StepLoss::mean(&losses)?.total()?.backward()?;
        let (got, want) =
            (shares.get(x.as_tensor()).expect("gradient").to_vec1::<f32>()?, means.get(x.as_tensor()).expect("gradient").to_vec1::<f32>()?);
        // Sums of a few f32 terms of order 10.
        for (g, w) in got.iter().zip(&want) {
            assert!((g - w).abs() <= 1e-5 * w.abs().max(1.0), "{got:?} vs {want:?}");
        }
        Ok(())
    }
}
