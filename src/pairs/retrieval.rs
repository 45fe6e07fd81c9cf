//! Pairs by image retrieval, as hloc's `pairs_from_retrieval`: each image
//! with its `K` most similar images by the dot product of global descriptors.
//!
//! As hloc, an image is never its own neighbour. Unlike hloc, which drops
//! neighbours of negative similarity (`min_score=0`, natural for NetVLAD's
//! mostly positive similarities), every image gets its `K` neighbours: our
//! VLAD is built on a codebook of the collection itself, so similarities
//! centre near zero, and the threshold dropped true neighbours (Herz-Jesus-P8,
//! K = 5: 9 pairs selected, 9 of the 18 pairs with 50 or more inliers).
//!
//! By default a longer shortlist is re-ranked by local matches
//! ([`rerank`](super::rerank)), which hloc does not do.

use rayon::prelude::*;

use super::rerank::{reranked, RerankOptions, StrongestDescriptors};
use super::{canonical, ImagePair, PairsError};
use crate::matching::similarity::{scaled_dot_products, Descriptors};

/// Queries whose similarities to the whole collection are held at once.
const QUERY_BLOCK: usize = 256;

/// One global descriptor (a row of `dim` values) per image.
#[derive(Clone, Debug)]
pub struct GlobalDescriptors {
    data: Vec<f32>,
    dim: usize,
}

impl GlobalDescriptors {
    /// Rows of `dim` values, one an image.
    pub fn new(data: Vec<f32>, dim: usize) -> Result<Self, PairsError> {
        if dim == 0 || !data.len().is_multiple_of(dim) {
            return Err(PairsError::GlobalDescriptorShape { len: data.len(), dim });
        }
        Ok(Self { data, dim })
    }

    /// Number of images.
    pub fn count(&self) -> usize {
        self.data.len() / self.dim
    }

    /// Values a descriptor has.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The descriptor of image `k`.
    pub fn row(&self, k: usize) -> &[f32] {
        &self.data[k * self.dim..(k + 1) * self.dim]
    }

    fn as_descriptors(&self) -> Descriptors<'_> {
        Descriptors { data: &self.data, count: self.count(), dim: self.dim }
    }
}

/// What `--pairs retrieval` selects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RetrievalOptions {
    /// Neighbours kept per image.
    pub num_neighbors: usize,
    /// Re-ranking of a longer shortlist by local matches; `None` keeps the
    /// global descriptors' ranking.
    pub rerank: Option<RerankOptions>,
}

impl RetrievalOptions {
    /// `num_neighbors` per image, re-ranked with the default options.
    pub fn new(num_neighbors: usize) -> Self {
        Self { num_neighbors, rerank: Some(RerankOptions::default()) }
    }
}

/// Every image with the `num_neighbors` images of most distinctive mutual
/// matches among its most similar images, as many as `rerank` takes,
/// canonical; `strongest` holds the `rerank.keypoints` of each image.
pub fn reranked_retrieval_pairs(
    global: &GlobalDescriptors,
    strongest: &StrongestDescriptors,
    num_neighbors: usize,
    rerank: &RerankOptions,
) -> Vec<ImagePair> {
    let queries: Vec<usize> = (0..global.count()).collect();
    let shortlist = top_neighbors(global, &queries, rerank.candidates(num_neighbors), |q, db| q == db);
    reranked(&shortlist, num_neighbors, strongest)
}

/// Every image with its `num_neighbors` most similar images, canonical.
pub fn retrieval_pairs(global: &GlobalDescriptors, num_neighbors: usize) -> Vec<ImagePair> {
    let queries: Vec<usize> = (0..global.count()).collect();
    canonical(top_neighbors(global, &queries, num_neighbors, |q, db| q == db))
}

/// `(query, neighbour)` for each of `queries` and each of its `k` most
/// similar images that are not `excluded(query, image)`; the most similar
/// first, ties to the lower index.
pub fn top_neighbors(
    global: &GlobalDescriptors,
    queries: &[usize],
    k: usize,
    excluded: impl Fn(usize, usize) -> bool + Sync,
) -> Vec<(usize, usize)> {
    let n = global.count();
    let mut out = Vec::new();
    let mut similarities = Vec::new();
    for block in queries.chunks(QUERY_BLOCK) {
        let rows: Vec<f32> = block.iter().flat_map(|&q| global.row(q).iter().copied()).collect();
        let block_descriptors = Descriptors { data: &rows, count: block.len(), dim: global.dim };
        similarities.resize(block.len() * n, 0.0);
        scaled_dot_products(block_descriptors, global.as_descriptors(), 1.0, &mut similarities);
        let neighbours: Vec<Vec<usize>> =
            similarities.par_chunks(n).zip(block).map(|(scores, &q)| best_k(scores, k, |db| excluded(q, db))).collect();
        for (&q, found) in block.iter().zip(neighbours) {
            out.extend(found.into_iter().map(|db| (q, db)));
        }
    }
    out
}

/// Indices of the `k` largest `scores` that are not excluded.
fn best_k(scores: &[f32], k: usize, excluded: impl Fn(usize) -> bool) -> Vec<usize> {
    let mut candidates: Vec<usize> = (0..scores.len()).filter(|&j| !excluded(j)).collect();
    let order = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b));
    if candidates.len() > k && k > 0 {
        candidates.select_nth_unstable_by(k - 1, order);
    }
    candidates.truncate(k);
    candidates.sort_by(order);
    candidates
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_k_takes_the_largest_allowed_scores() {
        let scores = [0.5, 0.9, -0.1, 0.9, 0.2, 0.7];
        assert_eq!(best_k(&scores, 3, |j| j == 5), vec![1, 3, 0]);
        assert_eq!(best_k(&scores, 10, |_| false), vec![1, 3, 5, 0, 4, 2]);
        assert!(best_k(&scores, 0, |_| false).is_empty());
    }
}
