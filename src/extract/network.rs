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
    /// With RDD* dense points (after the sparse keypoints): how many keypoints are sparse.
    pub sparse: Option<usize>,
}

/// What the network gives each image.
#[derive(Clone, Copy, Debug)]
pub struct FeatureOptions {
    pub max_keypoints: usize,
    /// RDD* dense points at most, stored after the keypoints.
    pub dense: Option<usize>,
    pub storage: DescriptorStorage,
}

/// Run the network on `image` and keep at most `max_keypoints` keypoints
/// (and the dense points asked for after them). Points come back in
/// network-input pixels with the first pixel's centre at (0, 0); they are
/// mapped to the file's pixels and shifted by half a pixel, as COLMAP puts
/// that centre at (0.5, 0.5).
pub fn colmap_features(model: &Rdd, image: &NetworkImage, options: &FeatureOptions) -> Result<ColmapFeatures, String> {
    let extract = ExtractOptions { dense: options.dense, ..ExtractOptions::new(options.max_keypoints) };
    let features = model.features(&image.tensor, &extract).map_err(|e| format!("network failed: {e}"))?;
    let dim = features.sparse.dim;
    let mut points = features.sparse;
    let sparse = features.dense.map(|dense| {
        let count = points.keypoints.len();
        points.keypoints.extend(dense.keypoints);
        points.descriptors.extend(dense.descriptors);
        count
    });
    let keypoints = points.keypoints.iter().map(|&p| image.to_original(p).map(|v| v + 0.5)).collect();
    let descriptors =
        Descriptors::new(dim, points.descriptors).and_then(|d| d.stored_as(options.storage)).map_err(|e| format!("network output: {e}"))?;
    Ok(ColmapFeatures { keypoints, descriptors, sparse })
}
