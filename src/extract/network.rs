//! The network stage: RDD keypoints and descriptors of one decoded image,
//! in COLMAP's conventions.
use crate::colmap::{DescriptorStorage, Descriptors};
use crate::images::NetworkImage;
use crate::model::{ExtractOptions, Rdd};

/// One image's features as COLMAP stores them.
pub struct ColmapFeatures {
    /// In the file's pixels, COLMAP's convention (top-left corner at 0, 0).
    pub keypoints: Vec<[f32; 2]>,
    pub descriptors: Descriptors,
}

/// Run the network on `image` and keep at most `max_keypoints` keypoints.
/// Keypoints come back in network-input pixels with the first pixel's
/// centre at (0, 0); they are mapped to the file's pixels and shifted by
/// half a pixel, as COLMAP puts that centre at (0.5, 0.5).
pub fn colmap_features(
    model: &Rdd,
    image: &NetworkImage,
    max_keypoints: usize,
    storage: DescriptorStorage,
) -> Result<ColmapFeatures, String> {
    let features = model.features(&image.tensor, &ExtractOptions::new(max_keypoints)).map_err(|e| format!("network failed: {e}"))?;
    let sparse = features.sparse;
    let keypoints = sparse.keypoints.iter().map(|&p| image.to_original(p).map(|v| v + 0.5)).collect();
    let descriptors =
        Descriptors::new(sparse.dim, sparse.descriptors).and_then(|d| d.stored_as(storage)).map_err(|e| format!("network output: {e}"))?;
    Ok(ColmapFeatures { keypoints, descriptors })
}
