//! Image pair selection, mirroring hloc's `pairs_from_*` modules.
//!
//! Every selector returns canonical pairs of image indices (into the
//! caller's list of images): the smaller index first, no self pairs, no
//! duplicates, sorted.
//!
//! - [`exhaustive`]: all pairs (`pairs_from_exhaustive`);
//! - [`sequential`]: neighbours in name order, optional loop closure
//!   (`pairs_from_sequential`);
//! - [`retrieval`]: the most similar images by a global descriptor
//!   (`pairs_from_retrieval`);
//! - [`spatial`]: the nearest images by position prior (COLMAP's
//!   `spatial_matcher`);
//! - [`file`]: hloc's `name1 name2` text format;
//! - [`rerank`]: retrieval's shortlist re-ranked by local matches (COLMAP's
//!   vocabulary-tree matcher's spatial verification);
//! - [`vlad`] and [`kmeans`]: the global descriptor, VLAD over the RDD
//!   descriptors themselves with a codebook learned from the collection;
//! - [`strategy`]: the choice between them, including `auto`;
//! - [`error`] holds [`PairsError`].
pub mod error;
pub mod exhaustive;
pub mod file;
pub mod kmeans;
pub mod rerank;
pub mod retrieval;
pub mod sequential;
pub mod spatial;
pub mod strategy;
pub mod vlad;

pub use error::PairsError;
pub use exhaustive::exhaustive_pairs;
pub use file::pairs_from_file;
pub use rerank::{RerankOptions, StrongestDescriptors};
pub use retrieval::{reranked_retrieval_pairs, retrieval_pairs, GlobalDescriptors, RetrievalOptions};
pub use sequential::{sequential_pairs, LoopClosure, SequentialOptions};
pub use spatial::{spatial_pairs, SpatialOptions, SpatialRule};
pub use strategy::{select_pairs, PairStrategy};
pub use vlad::{collection_vlad, Vlad, VladOptions};

/// Two images by their indices in the caller's list, smaller index first.
pub type ImagePair = (usize, usize);

/// The canonical form of a list of pairs: each ordered smaller index first,
/// self pairs dropped, sorted and deduplicated.
pub fn canonical(pairs: impl IntoIterator<Item = (usize, usize)>) -> Vec<ImagePair> {
    let mut out: Vec<ImagePair> = pairs.into_iter().filter(|(a, b)| a != b).map(|(a, b)| (a.min(b), a.max(b))).collect();
    out.sort_unstable();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn canonical_orders_deduplicates_and_drops_self_pairs() {
        let pairs = super::canonical([(3, 1), (1, 3), (2, 2), (0, 5), (1, 3)]);
        assert_eq!(pairs, vec![(0, 5), (1, 3)]);
    }
}
