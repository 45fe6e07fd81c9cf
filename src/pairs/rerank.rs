//! Re-ranking of a retrieval shortlist by local matches, as COLMAP's
//! vocabulary-tree matcher re-ranks its retrieved images by spatial
//! verification (`num_images_after_verification`).
//!
//! A global descriptor says which images look alike; how many matches two
//! images share is what the mapper needs, and it is what an oracle of true
//! inlier counts ranks by. Each image keeps the descriptors of its strongest
//! keypoints, and every candidate pair of the shortlist is scored by the
//! mutual nearest neighbours between them that pass Lowe's ratio test both
//! ways (in high dimensions unrelated keypoints are often each other's
//! nearest by chance; they rarely pass the test). The descriptors are quantised to
//! integers in [-127, 127], so that their dot products, sums of integers
//! below 2^24, are exact in `f32` whatever the GEMM's order of summation:
//! every thread count and SIMD path gives the same scores, which the
//! processes of a sharded run rely on, each selecting the pairs itself.

use std::collections::HashMap;

use rayon::prelude::*;

use super::{canonical, ImagePair, PairsError};
use crate::matching::similarity::{scaled_dot_products, Descriptors};

/// How retrieval's shortlist is re-ranked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RerankOptions {
    /// Candidates per image taken from the global descriptors' ranking (at
    /// least the neighbours kept).
    pub shortlist: usize,
    /// Strongest keypoints an image is compared by.
    pub keypoints: usize,
}

impl Default for RerankOptions {
    fn default() -> Self {
        Self { shortlist: 50, keypoints: 256 }
    }
}

impl RerankOptions {
    /// Candidates per image when `num_neighbors` are kept: the shortlist,
    /// and never fewer than the neighbours.
    pub fn candidates(&self, num_neighbors: usize) -> usize {
        self.shortlist.max(num_neighbors)
    }
}

/// Quantisation of unit descriptors: no value of a unit vector exceeds 1 in
/// magnitude, so none is clipped.
const QUANTISATION_SCALE: f32 = 127.0;

/// The largest dimension whose quantised dot products stay below 2^24,
/// where `f32` holds every integer.
pub const MAX_DIMENSION: usize = (1 << 24) / (127 * 127);

/// Lowe's ratio of nearest to second-nearest distance, squared, as a
/// fraction: 0.8^2 = 16 / 25.
const RATIO_SQUARED: (i64, i64) = (16, 25);

/// The quantised descriptors of each image's strongest keypoints.
#[derive(Clone, Debug)]
pub struct StrongestDescriptors {
    data: Vec<i8>,
    /// Row offsets: image `k` holds rows `offsets[k]..offsets[k + 1]`.
    offsets: Vec<usize>,
    dim: usize,
}

impl StrongestDescriptors {
    /// The first `keypoints` rows of the unit descriptors (rows of `dim`,
    /// strongest keypoint first, as `extract` writes them) that `local(k)`
    /// returns for each of `count` images.
    pub fn collect<E: From<PairsError>>(
        count: usize,
        dim: usize,
        keypoints: usize,
        mut local: impl FnMut(usize) -> Result<Vec<f32>, E>,
    ) -> Result<Self, E> {
        if dim > MAX_DIMENSION {
            return Err(PairsError::RerankDimension { dim, max: MAX_DIMENSION }.into());
        }
        let mut data = Vec::new();
        let mut offsets = vec![0];
        for image in 0..count {
            let descriptors = local(image)?;
            if dim == 0 || !descriptors.len().is_multiple_of(dim) {
                return Err(PairsError::DescriptorShape { image, len: descriptors.len(), dim }.into());
            }
            let rows = (descriptors.len() / dim).min(keypoints);
            data.extend(descriptors[..rows * dim].iter().map(|&x| (x * QUANTISATION_SCALE).round().clamp(-127.0, 127.0) as i8));
            offsets.push(offsets[image] + rows);
        }
        Ok(Self { data, offsets, dim })
    }

    /// Image `image`'s quantised rows.
    fn rows(&self, image: usize) -> &[i8] {
        &self.data[self.offsets[image] * self.dim..self.offsets[image + 1] * self.dim]
    }

    /// Keypoints of images `a` and `b` that are each other's nearest (ties
    /// to the lower index) and pass the ratio test from both sides;
    /// symmetric in `a` and `b`.
    pub fn distinctive_mutual_matches(&self, a: usize, b: usize) -> usize {
        let (rows_a, rows_b) = (self.rows(a), self.rows(b));
        let (na, nb) = (rows_a.len() / self.dim, rows_b.len() / self.dim);
        if na == 0 || nb == 0 {
            return 0;
        }
        let as_f32 = |rows: &[i8]| rows.iter().map(|&x| f32::from(x)).collect::<Vec<f32>>();
        let (fa, fb) = (as_f32(rows_a), as_f32(rows_b));
        let mut similarities = vec![0.0f32; na * nb];
        let descriptors = |data, count| Descriptors { data, count, dim: self.dim };
        scaled_dot_products(descriptors(&fa, na), descriptors(&fb, nb), 1.0, &mut similarities);
        let (norms_a, norms_b) = (squared_norms(rows_a, self.dim), squared_norms(rows_b, self.dim));
        let mut nearest_of_col = vec![Nearest::default(); nb];
        let mut nearest_of_row = Vec::with_capacity(na);
        for (i, row) in similarities.chunks_exact(nb).enumerate() {
            let mut nearest = Nearest::default();
            for (j, &s) in row.iter().enumerate() {
                // Exact: `s` is an integer below 2^24.
                let distance = norms_a[i] + norms_b[j] - 2 * s as i64;
                nearest.offer(distance, j);
                nearest_of_col[j].offer(distance, i);
            }
            nearest_of_row.push(nearest);
        }
        nearest_of_row
            .iter()
            .enumerate()
            .filter(|&(i, row)| {
                let col = &nearest_of_col[row.index];
                col.index == i && row.distinctive() && col.distinctive()
            })
            .count()
    }
}

/// The squared norm of each row, exact.
fn squared_norms(rows: &[i8], dim: usize) -> Vec<i64> {
    rows.chunks_exact(dim).map(|row| row.iter().map(|&x| i64::from(x) * i64::from(x)).sum()).collect()
}

/// The nearest and second-nearest squared distances seen, and the index of
/// the nearest (the first seen of equal distances).
#[derive(Clone, Copy)]
struct Nearest {
    first: i64,
    second: i64,
    index: usize,
}

impl Default for Nearest {
    fn default() -> Self {
        Self { first: i64::MAX, second: i64::MAX, index: 0 }
    }
}

impl Nearest {
    fn offer(&mut self, distance: i64, index: usize) {
        if distance < self.first {
            (self.second, self.first, self.index) = (self.first, distance, index);
        } else if distance < self.second {
            self.second = distance;
        }
    }

    /// Lowe's ratio test: the nearest clearly nearer than the second.
    fn distinctive(&self) -> bool {
        let (num, den) = RATIO_SQUARED;
        self.first.saturating_mul(den) < self.second.saturating_mul(num)
    }
}

/// Each query's `k` candidates of most distinctive mutual matches, canonical.
/// `shortlist` holds `(query, candidate)` with each query's candidates in the
/// global ranking's order, which breaks ties.
pub fn reranked(shortlist: &[(usize, usize)], k: usize, strongest: &StrongestDescriptors) -> Vec<ImagePair> {
    let unique = canonical(shortlist.iter().copied());
    let scores: HashMap<ImagePair, usize> = unique.par_iter().map(|&(a, b)| ((a, b), strongest.distinctive_mutual_matches(a, b))).collect();
    let score = |q: usize, c: usize| scores.get(&(q.min(c), q.max(c))).copied().unwrap_or(0);
    let mut kept = Vec::new();
    for query_candidates in shortlist.chunk_by(|x, y| x.0 == y.0) {
        let mut candidates = query_candidates.to_vec();
        // A stable sort: equal scores keep the global ranking's order.
        candidates.sort_by_key(|&(q, c)| std::cmp::Reverse(score(q, c)));
        kept.extend(candidates.into_iter().take(k));
    }
    canonical(kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Unit rows: row `k` of image `image` is the `dim`-vector with its mass
    /// on coordinate `(k + shift) % dim`.
    fn basis_rows(count: usize, dim: usize, shift: usize) -> Vec<f32> {
        (0..count).flat_map(|k| (0..dim).map(move |d| if d == (k + shift) % dim { 1.0 } else { 0.0 })).collect()
    }

    fn strongest(images: &[Vec<f32>], dim: usize, keypoints: usize) -> StrongestDescriptors {
        StrongestDescriptors::collect::<PairsError>(images.len(), dim, keypoints, |k| Ok(images[k].clone())).unwrap()
    }

    #[test]
    fn distinctive_mutual_matches_count_the_shared_keypoints() {
        let dim = 8;
        // Image 1 holds image 0's rows 2..8 (shifted by 2), image 2 is image 0's first 4 rows.
        let images = [basis_rows(8, dim, 0), basis_rows(6, dim, 2), basis_rows(4, dim, 0)];
        let s = strongest(&images, dim, 8);
        assert_eq!(s.distinctive_mutual_matches(0, 0), 8);
        assert_eq!(s.distinctive_mutual_matches(0, 1), 6);
        assert_eq!(s.distinctive_mutual_matches(1, 0), 6);
        assert_eq!(s.distinctive_mutual_matches(0, 2), 4);
        // Only keypoints 2 and 3 of image 2 are in image 1.
        assert_eq!(s.distinctive_mutual_matches(1, 2), 2);
        // Kept to the 3 strongest keypoints, image 0 shares only keypoint 2 with image 1.
        assert_eq!(strongest(&images, dim, 3).distinctive_mutual_matches(0, 1), 1);
    }

    #[test]
    fn a_nearest_neighbour_as_near_as_the_second_is_no_match() {
        // Image 1's two keypoints are equally near image 0's; image 2's first is clearly nearest.
        let images =
            [vec![1.0, 0.0, 0.0, 0.0], vec![0.8, 0.6, 0.0, 0.0, 0.8, -0.6, 0.0, 0.0], vec![0.8, 0.6, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]];
        let s = strongest(&images, 4, 16);
        assert_eq!(s.distinctive_mutual_matches(0, 1), 0);
        assert_eq!(s.distinctive_mutual_matches(0, 2), 1);
        assert_eq!(s.distinctive_mutual_matches(2, 0), 1);
    }

    #[test]
    fn an_image_without_keypoints_has_no_neighbours() {
        let s = strongest(&[basis_rows(4, 4, 0), Vec::new()], 4, 16);
        assert_eq!(s.distinctive_mutual_matches(0, 1), 0);
        assert!(matches!(
            StrongestDescriptors::collect::<PairsError>(1, 4, 16, |_| Ok(vec![0.0; 6])),
            Err(PairsError::DescriptorShape { image: 0, len: 6, dim: 4 })
        ));
    }

    #[test]
    fn reranking_keeps_the_candidates_with_most_shared_keypoints() {
        let dim = 16;
        // Image 0 shares 12, 4, 8 and 4 keypoints with images 1, 2, 3 and 4.
        let images = [basis_rows(16, dim, 0), basis_rows(12, dim, 0), basis_rows(4, dim, 0), basis_rows(8, dim, 8), basis_rows(4, dim, 4)];
        let s = strongest(&images, dim, 16);
        assert_eq!(s.distinctive_mutual_matches(2, 3), 0, "orthogonal keypoints are no matches");
        // The global ranking put image 2 first for image 0.
        assert_eq!(reranked(&[(0, 2), (0, 1), (0, 3)], 2, &s), vec![(0, 1), (0, 3)]);
        // A tie keeps the global ranking's order.
        assert_eq!(reranked(&[(0, 4), (0, 2)], 1, &s), vec![(0, 4)]);
        assert_eq!(reranked(&[(0, 2), (0, 4)], 1, &s), vec![(0, 2)]);
        // Queries are re-ranked each on its own; the union is canonical.
        assert_eq!(reranked(&[(0, 2), (0, 1), (3, 2), (3, 1)], 1, &s), vec![(0, 1), (1, 3)]);
    }
}
