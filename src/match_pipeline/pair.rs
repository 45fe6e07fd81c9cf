//! One pair, start to finish in memory: dual-softmax matching, then
//! COLMAP's geometric verification on the pair's cameras.
use crate::colmap::ImageId;
use crate::geometry::{estimate_two_view_geometry, TwoViewGeometry, TwoViewGeometryOptions};
use crate::matching::{DualSoftmaxMatcher, PointSet, SemiDenseMatcher};
use crate::pairs::ImagePair;

use super::cache::{FeatureCache, ImageFeatures};
use super::collection::Collection;
use super::error::MatchPipelineError;

/// What one pair gives the database: its matches and, when verifying, its
/// two-view geometry, both oriented from `id1` (the smaller id) to `id2`.
pub struct PairResult {
    pub id1: ImageId,
    pub id2: ImageId,
    pub matches: Vec<[u32; 2]>,
    pub geometry: Option<TwoViewGeometry>,
}

/// Matches and verifies pairs of one collection.
pub struct PairProcessor<'a> {
    pub collection: &'a Collection,
    pub cache: &'a FeatureCache<'a>,
    pub matcher: DualSoftmaxMatcher,
    /// `None`: matches only (`--no-verify`).
    pub verification: Option<TwoViewGeometryOptions>,
    /// RDD*'s semi-dense matching; `None`: the sparse keypoints only.
    pub semi_dense: Option<SemiDenseMatcher>,
}

impl PairProcessor<'_> {
    /// Matches the images of `pair` (collection indices, smaller first) and
    /// verifies the matches.
    pub fn process(&self, (a, b): ImagePair) -> Result<PairResult, MatchPipelineError> {
        let (image1, image2) = (&self.collection.images[a], &self.collection.images[b]);
        let (f1, f2) = (self.cache.get(a)?, self.cache.get(b)?);
        let dim = self.collection.dim;
        let (set1, set2) = (self.point_set(&f1, a), self.point_set(&f2, b));
        let matches = match &self.semi_dense {
            Some(semi_dense) => semi_dense.match_pair(&set1, &set2, dim),
            None => self
                .matcher
                .match_descriptors(
                    &f1.descriptors[..set1.sparse * dim],
                    set1.sparse,
                    &f2.descriptors[..set2.sparse * dim],
                    set2.sparse,
                    dim,
                )
                .map(|found| found.into_iter().map(|m| [m.i, m.j]).collect()),
        }
        .map_err(|source| MatchPipelineError::Match { image1: image1.name.clone(), image2: image2.name.clone(), source })?;
        let geometry = match &self.verification {
            None => None,
            Some(options) => {
                let (camera1, camera2) = (self.collection.camera(a), self.collection.camera(b));
                let verified = estimate_two_view_geometry(camera1, &f1.points, camera2, &f2.points, &matches, options)
                    .map_err(|source| MatchPipelineError::Geometry { image1: image1.name.clone(), image2: image2.name.clone(), source })?;
                Some(verified)
            }
        };
        Ok(PairResult { id1: image1.image_id, id2: image2.image_id, matches, geometry })
    }

    /// The points of image `index`, split into keypoints and dense points.
    fn point_set<'f>(&self, f: &'f ImageFeatures, index: usize) -> PointSet<'f> {
        PointSet { points: &f.points, descriptors: &f.descriptors, sparse: self.collection.sparse_points(index, f.points.len()) }
    }
}
