//! COLMAP's image pair ids (`ImagePairToPairId` in `src/colmap/util/types.h`):
//! `pair_id = 2147483647 * min(id1, id2) + max(id1, id2)`, so a pair has one
//! id whatever the order, and the data of a pair is stored for the ordered
//! pair (smaller id first).
use super::database_images::ImageId;
use super::error::{ColmapError, Result};

/// COLMAP's `kMaxNumImages` (`INT32_MAX`), the pair id multiplier.
pub const MAX_NUM_IMAGES: u64 = 2_147_483_647;

/// COLMAP's `image_pair_t`.
pub type PairId = u64;

/// Whether COLMAP stores the pair (id1, id2) swapped, i.e. as (id2, id1).
pub fn should_swap(id1: ImageId, id2: ImageId) -> bool {
    id1 > id2
}

/// The pair id of images `id1` and `id2`, in either order.
pub fn pair_id(id1: ImageId, id2: ImageId) -> Result<PairId> {
    for id in [id1, id2] {
        if u64::from(id) >= MAX_NUM_IMAGES {
            return Err(ColmapError::Invalid {
                what: format!("image id {id}"),
                reason: format!("COLMAP allows at most {MAX_NUM_IMAGES} images"),
            });
        }
    }
    let (small, large) = if should_swap(id1, id2) { (id2, id1) } else { (id1, id2) };
    Ok(MAX_NUM_IMAGES * u64::from(small) + u64::from(large))
}

/// The two image ids of a pair id, smaller first.
pub fn image_ids_from_pair_id(pair_id: PairId) -> (ImageId, ImageId) {
    let id2 = pair_id % MAX_NUM_IMAGES;
    let id1 = pair_id / MAX_NUM_IMAGES;
    (id1 as ImageId, id2 as ImageId)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_ids_are_colmaps() {
        assert_eq!(pair_id(1, 2).unwrap(), 2_147_483_649);
        assert_eq!(pair_id(2, 1).unwrap(), 2_147_483_649);
        assert_eq!(image_ids_from_pair_id(2_147_483_649), (1, 2));
        assert_eq!(image_ids_from_pair_id(pair_id(70_000, 3).unwrap()), (3, 70_000));
        assert!(pair_id(2_147_483_647, 1).is_err());
        assert!(should_swap(5, 4) && !should_swap(4, 5));
    }
}
