//! All pairs of a collection, as hloc's `pairs_from_exhaustive` and
//! COLMAP's exhaustive matcher.

use super::ImagePair;

/// Every pair `(i, j)` with `i < j < count`: `count (count - 1) / 2` pairs.
pub fn exhaustive_pairs(count: usize) -> Vec<ImagePair> {
    (0..count).flat_map(|i| (i + 1..count).map(move |j| (i, j))).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn has_all_unordered_pairs_once() {
        assert!(exhaustive_pairs(0).is_empty());
        assert!(exhaustive_pairs(1).is_empty());
        assert_eq!(exhaustive_pairs(3), vec![(0, 1), (0, 2), (1, 2)]);
        assert_eq!(exhaustive_pairs(40).len(), 40 * 39 / 2);
        assert_eq!(super::super::canonical(exhaustive_pairs(40)), exhaustive_pairs(40));
    }
}
