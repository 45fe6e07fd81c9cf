//! Which pairs a run matches, and in which order.
//!
//! The strategy's pairs (canonical: smaller image id first, no duplicates)
//! minus those the database already has, unless overwriting: that is what
//! makes an interrupted run resume. The rest is ordered tile by tile (all
//! pairs between two blocks of images before the next blocks) so that the
//! images of consecutive pairs fit the feature cache together.
use std::collections::HashSet;

use crate::colmap::{Database, ImageId};
use crate::pairs::spatial::SpatialPriors;
use crate::pairs::{
    collection_vlad, select_pairs, GlobalDescriptors, ImagePair, PairStrategy, SpatialRule, StrongestDescriptors, VladOptions,
};

use super::collection::Collection;
use super::error::MatchPipelineError;

/// The pairs of one run.
pub struct Schedule {
    /// Pairs to match, by collection index, in cache-friendly order.
    pub pairs: Vec<ImagePair>,
    /// Pairs the strategy selected.
    pub selected: usize,
    /// Selected pairs left alone because the database has them already.
    pub already_done: usize,
}

/// The pairs of `collection` under `strategy` (features read from `db`),
/// sorted: every process that selects them from one database gets one list.
pub fn strategy_pairs(db: &Database, collection: &Collection, strategy: &PairStrategy) -> Result<Vec<ImagePair>, MatchPipelineError> {
    let priors = || {
        let mut priors = db.position_priors()?;
        let priors = collection.images.iter().map(|image| priors.remove(&image.image_id)).collect();
        Ok(SpatialPriors { priors, rule: SpatialRule::for_schema(db.schema()) })
    };
    let global = || global_descriptors(db, collection);
    let strongest = |keypoints| strongest_descriptors(db, collection, keypoints);
    let mut pairs = select_pairs(strategy, &collection.names(), global, strongest, priors)?;
    pairs.sort_unstable();
    pairs.dedup();
    Ok(pairs)
}

/// The collection's VLAD global descriptors (of the features in `db`), as retrieval uses them.
pub fn global_descriptors(db: &Database, collection: &Collection) -> Result<GlobalDescriptors, MatchPipelineError> {
    collection_vlad(collection.images.len(), collection.dim, &VladOptions::default(), |k| local_descriptors(db, collection, k))
}

/// The descriptors of each image's `keypoints` strongest keypoints (its
/// first rows, as `extract` writes them), as retrieval re-ranks by them.
pub fn strongest_descriptors(db: &Database, collection: &Collection, keypoints: usize) -> Result<StrongestDescriptors, MatchPipelineError> {
    StrongestDescriptors::collect(collection.images.len(), collection.dim, keypoints, |k| {
        let mut descriptors = local_descriptors(db, collection, k)?;
        descriptors.truncate(collection.sparse_points(k, descriptors.len() / collection.dim.max(1)) * collection.dim);
        Ok(descriptors)
    })
}

/// All descriptors of image `k` of the collection (none if it has none).
fn local_descriptors(db: &Database, collection: &Collection, k: usize) -> Result<Vec<f32>, MatchPipelineError> {
    let descriptors = db.descriptors(collection.images[k].image_id)?;
    Ok(descriptors.map(|d| d.as_slice().to_vec()).unwrap_or_default())
}

impl Schedule {
    /// The pairs of `all` (by collection index) that `written` lacks. A pair
    /// counts as done when it has a two-view geometry (`verify`) or matches
    /// (not).
    pub fn new(
        all: Vec<ImagePair>,
        written: &Database,
        collection: &Collection,
        verify: bool,
        overwrite: bool,
        tile: usize,
    ) -> Result<Self, MatchPipelineError> {
        let selected = all.len();
        let done: HashSet<(ImageId, ImageId)> = match (overwrite, verify) {
            (true, _) => HashSet::new(),
            (false, true) => written.verified_pairs()?.into_iter().collect(),
            (false, false) => written.matched_pairs()?.into_iter().collect(),
        };
        let ids = |&(a, b): &ImagePair| (collection.images[a].image_id, collection.images[b].image_id);
        let mut pairs: Vec<ImagePair> = all.into_iter().filter(|p| !done.contains(&ids(p))).collect();
        order_by_tiles(&mut pairs, tile);
        Ok(Schedule { already_done: selected - pairs.len(), pairs, selected })
    }
}

/// Images a tile may have so that two tiles fit `budget_bytes`, given the
/// average bytes of one image's features (a quarter of the budget is kept
/// for the batch that straddles two tiles).
pub fn tile_size(budget_bytes: usize, image_bytes: usize, num_images: usize) -> usize {
    (budget_bytes * 3 / 8 / image_bytes.max(1)).clamp(1, num_images.max(1))
}

/// Sorts pairs by (tile of the first image, tile of the second, then the
/// images): each tile pair is finished before the next one starts.
pub fn order_by_tiles(pairs: &mut [ImagePair], tile: usize) {
    let tile = tile.max(1);
    pairs.sort_unstable_by_key(|&(a, b)| (a / tile, b / tile, a, b));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_finish_one_block_pair_before_the_next() {
        let mut pairs = crate::pairs::exhaustive_pairs(6);
        order_by_tiles(&mut pairs, 2);
        let blocks: Vec<(usize, usize)> = pairs.iter().map(|&(a, b)| (a / 2, b / 2)).collect();
        let mut sorted = blocks.clone();
        sorted.sort();
        assert_eq!(blocks, sorted);
        assert_eq!(pairs[..3], [(0, 1), (0, 2), (0, 3)]);
        assert_eq!(tile_size(1000, 10, 500), 37);
        assert_eq!(tile_size(1000, 10_000, 500), 1);
        assert_eq!(tile_size(1 << 30, 10, 50), 50);
    }
}
