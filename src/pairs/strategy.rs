//! Which pairs to match: the `--pairs` choices of `rdd-colmap match`.

use std::path::PathBuf;

use super::spatial::{prior_positions, SpatialPriors};
use super::{
    exhaustive_pairs, pairs_from_file, reranked_retrieval_pairs, retrieval_pairs, sequential_pairs, spatial_pairs, GlobalDescriptors,
    ImagePair, PairsError, RetrievalOptions, SequentialOptions, SpatialOptions, StrongestDescriptors,
};

/// Collections up to this many images are matched exhaustively by `auto`
/// (the RDD authors' SfM demo uses 30).
pub const DEFAULT_EXHAUSTIVE_IF_FEWER: usize = 30;
/// Neighbours per image of `auto` above that size.
pub const DEFAULT_NUM_NEIGHBORS: usize = 20;

/// A pair selection policy.
#[derive(Clone, Debug)]
pub enum PairStrategy {
    /// All pairs.
    Exhaustive,
    /// Neighbours in name order, with optional loop closure.
    Sequential(SequentialOptions),
    /// Each image with its most similar images by VLAD, re-ranked by local matches.
    Retrieval(RetrievalOptions),
    /// Each image with its nearest images by position prior.
    Spatial(SpatialOptions),
    /// The pairs of an hloc pairs file.
    File(PathBuf),
    /// Exhaustive up to `exhaustive_if_fewer` images, retrieval above.
    Auto { exhaustive_if_fewer: usize, retrieval: RetrievalOptions },
}

impl Default for PairStrategy {
    fn default() -> Self {
        Self::Auto { exhaustive_if_fewer: DEFAULT_EXHAUSTIVE_IF_FEWER, retrieval: RetrievalOptions::new(DEFAULT_NUM_NEIGHBORS) }
    }
}

impl PairStrategy {
    /// What the policy amounts to for `count` images: `auto` resolved.
    pub fn resolve(&self, count: usize) -> PairStrategy {
        match self {
            Self::Auto { exhaustive_if_fewer, .. } if count <= *exhaustive_if_fewer => Self::Exhaustive,
            Self::Auto { retrieval, .. } => Self::Retrieval(*retrieval),
            other => other.clone(),
        }
    }

    /// Whether selecting pairs for `count` images needs global descriptors.
    pub fn needs_global_descriptors(&self, count: usize) -> bool {
        match self.resolve(count) {
            Self::Retrieval(_) => true,
            Self::Sequential(options) => options.loop_closure.is_some(),
            _ => false,
        }
    }
}

/// The canonical pairs of the images named `names` under `strategy`;
/// `global` computes the global descriptors, `strongest(n)` reads the
/// descriptors of each image's `n` strongest keypoints and `priors` the
/// position priors, each only if the strategy needs them.
pub fn select_pairs<E: From<PairsError>>(
    strategy: &PairStrategy,
    names: &[String],
    global: impl FnOnce() -> Result<GlobalDescriptors, E>,
    strongest: impl FnOnce(usize) -> Result<StrongestDescriptors, E>,
    priors: impl FnOnce() -> Result<SpatialPriors, E>,
) -> Result<Vec<ImagePair>, E> {
    let count = names.len();
    Ok(match strategy.resolve(count) {
        PairStrategy::Exhaustive | PairStrategy::Auto { .. } => exhaustive_pairs(count),
        PairStrategy::Sequential(options) => {
            let global = match options.loop_closure {
                Some(_) => Some(global()?),
                None => None,
            };
            sequential_pairs(names, &options, global.as_ref())
        }
        PairStrategy::Retrieval(RetrievalOptions { num_neighbors, rerank: None }) => retrieval_pairs(&global()?, num_neighbors),
        PairStrategy::Retrieval(RetrievalOptions { num_neighbors, rerank: Some(rerank) }) => {
            reranked_retrieval_pairs(&global()?, &strongest(rerank.keypoints)?, num_neighbors, &rerank)
        }
        PairStrategy::Spatial(options) => {
            let priors = priors()?;
            spatial_pairs(&prior_positions(&priors, &options), &options, priors.rule)
        }
        PairStrategy::File(path) => pairs_from_file(&path, names)?,
    })
}
