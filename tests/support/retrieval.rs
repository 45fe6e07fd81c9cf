//! What retrieval is measured against, shared by `tests/retrieval_real.rs`
//! and `benches/retrieval_quality.rs`: the verified inliers of exhaustive
//! matching, the true pairs among them, and an oracle that ranks each
//! image's partners by their inlier counts.

use std::collections::{BTreeSet, HashMap};

use rdd_colmap::colmap::Database;
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::pairs::{canonical, ImagePair};

/// Fewest verified inliers of a true pair.
pub const MIN_INLIERS: usize = 50;

/// Verified inliers of every pair, by collection index (smaller first).
pub fn inlier_counts(db: &Database, collection: &Collection) -> HashMap<ImagePair, usize> {
    let index: HashMap<_, _> = collection.images.iter().enumerate().map(|(k, image)| (image.image_id, k)).collect();
    db.verified_pairs()
        .expect("verified pairs")
        .into_iter()
        .filter_map(|(a, b)| {
            let geometry = db.two_view_geometry(a, b).expect("geometry")?;
            let (i, j) = (index[&a], index[&b]);
            Some(((i.min(j), i.max(j)), geometry.inlier_matches.len()))
        })
        .collect()
}

/// The pairs of at least [`MIN_INLIERS`] inliers.
pub fn true_pairs(inliers: &HashMap<ImagePair, usize>) -> BTreeSet<ImagePair> {
    inliers.iter().filter(|(_, &n)| n >= MIN_INLIERS).map(|(&p, _)| p).collect()
}

/// Each image with its `k` partners of most inliers (ties to the lower index), canonical.
pub fn oracle_pairs(inliers: &HashMap<ImagePair, usize>, n: usize, k: usize) -> BTreeSet<ImagePair> {
    let count = |a: usize, b: usize| inliers.get(&(a.min(b), a.max(b))).copied().unwrap_or(0);
    let pairs = (0..n).flat_map(|q| {
        let mut others: Vec<usize> = (0..n).filter(|&o| o != q).collect();
        others.sort_by(|&a, &b| count(q, b).cmp(&count(q, a)).then(a.cmp(&b)));
        others.into_iter().take(k).map(move |o| (q, o))
    });
    canonical(pairs).into_iter().collect()
}
