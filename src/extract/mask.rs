//! Masks, as COLMAP's feature extractor uses them (`--ImageReader.mask_path`,
//! `--ImageReader.camera_mask_path`): a keypoint is dropped where the mask
//! is black, or outside the mask. An image's mask is `MASK_DIR/NAME.png`
//! (its COLMAP name plus `.png`); an image without one keeps all its
//! keypoints. As in COLMAP, masking follows detection (so an image keeps up
//! to `--max-keypoints` minus the masked ones) and reads the mask at the
//! image file's own size, at pixel (int(x), int(y)) of each keypoint.
use std::path::{Path, PathBuf};

use super::network::ColmapFeatures;

/// A grey mask: zero drops keypoints.
#[derive(Clone, Debug)]
pub struct Mask {
    width: u32,
    height: u32,
    grey: Vec<u8>,
}

impl Mask {
    /// The mask in `path`, converted to grey (as COLMAP reads it).
    pub fn read(path: &Path) -> Result<Self, String> {
        let decoded = image::open(path).map_err(|e| format!("cannot read the mask {}: {e}", path.display()))?;
        let grey = decoded.to_luma8();
        Ok(Mask { width: grey.width(), height: grey.height(), grey: grey.into_raw() })
    }

    /// Whether a keypoint at `[x, y]` (COLMAP pixel coordinates) is kept.
    pub fn keeps(&self, [x, y]: [f32; 2]) -> bool {
        // C++'s static_cast<int>, as COLMAP: truncation toward zero.
        let (column, row) = (x as i64, y as i64);
        (0..i64::from(self.width)).contains(&column)
            && (0..i64::from(self.height)).contains(&row)
            && self.grey[row as usize * self.width as usize + column as usize] != 0
    }
}

/// The mask file of image `name` under `mask_dir`.
pub fn mask_file(mask_dir: &Path, name: &str) -> PathBuf {
    mask_dir.join(format!("{name}.png"))
}

/// The mask of image `name`, if `mask_dir` has one.
pub fn image_mask(mask_dir: &Path, name: &str) -> Result<Option<Mask>, String> {
    let path = mask_file(mask_dir, name);
    if path.is_file() {
        Mask::read(&path).map(Some)
    } else {
        Ok(None)
    }
}

/// `features` without the keypoints (and their descriptors) that one of
/// `masks` drops.
pub fn apply_masks(mut features: ColmapFeatures, masks: &[&Mask]) -> ColmapFeatures {
    if masks.is_empty() {
        return features;
    }
    let keep: Vec<bool> = features.keypoints.iter().map(|&p| masks.iter().all(|m| m.keeps(p))).collect();
    features.sparse = features.sparse.map(|n| keep[..n].iter().filter(|&&k| k).count());
    let mut flags = keep.iter();
    features.keypoints.retain(|_| *flags.next().unwrap_or(&false));
    features.descriptors.retain_rows(&keep);
    features
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::Descriptors;

    #[test]
    fn drops_keypoints_on_black_and_outside_as_colmap() {
        // 4 x 2: the left half black.
        let mask = Mask { width: 4, height: 2, grey: vec![0, 0, 255, 9, 0, 0, 255, 9] };
        assert!(!mask.keeps([1.9, 0.5]), "int(1.9) = 1 is black");
        assert!(mask.keeps([2.0, 1.99]));
        assert!(!mask.keeps([4.0, 0.5]) && !mask.keeps([2.5, 2.0]), "outside");
        assert!(!mask.keeps([-0.5, 0.5]), "int(-0.5) = 0 is black");
        let features = ColmapFeatures {
            keypoints: vec![[0.5, 0.5], [2.5, 0.5], [3.5, 1.5]],
            descriptors: Descriptors::new(2, vec![1.0, 0.0, 0.0, 1.0, 0.6, 0.8]).unwrap(),
            sparse: Some(2),
        };
        let kept = apply_masks(features, &[&mask]);
        assert_eq!(kept.keypoints, [[2.5, 0.5], [3.5, 1.5]]);
        assert_eq!(kept.descriptors.as_slice(), [0.0, 1.0, 0.6, 0.8]);
        assert_eq!(kept.sparse, Some(1), "one of the two sparse keypoints is left, then the dense point");
    }
}
