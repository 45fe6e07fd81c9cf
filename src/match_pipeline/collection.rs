//! The images a database offers for matching: those with keypoints and RDD
//! descriptors, their cameras, and the descriptor dimension they share.
use std::collections::HashMap;

use crate::colmap::{Camera, CameraId, Database, DescriptorFormat, ImageRow};

use super::error::MatchPipelineError;

/// The matchable images of a database, sorted by image id, so that a pair
/// of indices with the smaller first is also COLMAP's ordered pair.
pub struct Collection {
    pub images: Vec<ImageRow>,
    pub cameras: HashMap<CameraId, Camera>,
    /// Descriptor dimension C of every image.
    pub dim: usize,
    /// Images in the database without keypoints or descriptors (left out).
    pub without_features: usize,
}

impl Collection {
    /// Reads and checks the collection: RDD float descriptors only (never
    /// SIFT), one dimension, a camera row for every image.
    pub fn read(db: &Database) -> Result<Self, MatchPipelineError> {
        let dim = descriptor_dimension(db)?;
        let cameras: HashMap<CameraId, Camera> = db.cameras()?.into_iter().map(|c| (c.camera_id, c)).collect();
        let mut images = Vec::new();
        let mut without_features = 0;
        for image in db.images()? {
            if !cameras.contains_key(&image.camera_id) {
                return Err(MatchPipelineError::MissingCamera { image: image.name, camera_id: image.camera_id });
            }
            if db.has_keypoints(image.image_id)? && db.has_descriptors(image.image_id)? {
                images.push(image);
            } else {
                without_features += 1;
            }
        }
        if images.is_empty() {
            return Err(MatchPipelineError::NoFeatures(db.path().to_path_buf()));
        }
        Ok(Collection { images, cameras, dim, without_features })
    }

    /// The names of the images, by index.
    pub fn names(&self) -> Vec<String> {
        self.images.iter().map(|i| i.name.clone()).collect()
    }

    /// The camera of image `index`.
    pub fn camera(&self, index: usize) -> &Camera {
        &self.cameras[&self.images[index].camera_id]
    }
}

/// The one float descriptor dimension of the database.
fn descriptor_dimension(db: &Database) -> Result<usize, MatchPipelineError> {
    let path = || db.path().to_path_buf();
    let mut dims = Vec::new();
    for format in db.descriptor_formats()? {
        match format {
            DescriptorFormat::Float32 { dim } => dims.push(dim),
            DescriptorFormat::Sift => {
                return Err(MatchPipelineError::ForeignDescriptors { path: path(), found: "COLMAP SIFT (128 uint8 columns)".into() })
            }
            DescriptorFormat::Other { cols, type_id } => {
                let found = format!("{cols}-column (type {type_id:?})");
                return Err(MatchPipelineError::ForeignDescriptors { path: path(), found });
            }
        }
    }
    dims.sort_unstable();
    dims.dedup();
    match dims[..] {
        [] => Err(MatchPipelineError::NoFeatures(path())),
        [dim] => Ok(dim),
        _ => Err(MatchPipelineError::MixedDimensions { path: path(), dims }),
    }
}
