//! The images a database offers for matching: those with keypoints and RDD
//! descriptors, their cameras, and the descriptor dimension they share.
use std::collections::HashMap;

use crate::colmap::{Camera, CameraId, Database, DescriptorFormat, ImageId, ImageRow};
use crate::model::feature_model::{matching_defaults, MatchingDefaults, REFERENCE_MATCHING};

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
    /// The model that made the features, where the database records it.
    pub feature_model: Option<String>,
    /// Sparse keypoints of the images with RDD* dense points after them, by image id.
    pub sparse_counts: HashMap<ImageId, usize>,
}

impl Collection {
    /// Reads and checks the collection: RDD float descriptors only (never
    /// SIFT), one dimension, a camera row for every image.
    pub fn read(db: &Database) -> Result<Self, MatchPipelineError> {
        let dim = descriptor_dimension(db)?;
        let feature_model = feature_model(db)?;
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
        let sparse_counts = db.sparse_counts()?;
        Ok(Collection { images, cameras, dim, without_features, feature_model, sparse_counts })
    }

    /// The matcher settings of the features' model; the reference's where
    /// the database does not say.
    pub fn matching_defaults(&self) -> MatchingDefaults {
        self.feature_model.as_deref().map_or(REFERENCE_MATCHING, matching_defaults)
    }

    /// How many of the `points` of image `index` are sparse keypoints (all
    /// of them without dense points).
    pub fn sparse_points(&self, index: usize, points: usize) -> usize {
        self.sparse_counts.get(&self.images[index].image_id).map_or(points, |&n| n.min(points))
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

/// The one model recorded for the database's features, if any: the
/// descriptors of two models do not compare.
fn feature_model(db: &Database) -> Result<Option<String>, MatchPipelineError> {
    let mut models = db.feature_models()?;
    match models.len() {
        0 | 1 => Ok(models.pop()),
        _ => Err(MatchPipelineError::MixedFeatureModels { path: db.path().to_path_buf(), models }),
    }
}

/// The one float descriptor dimension of the database.
fn descriptor_dimension(db: &Database) -> Result<usize, MatchPipelineError> {
    let path = || db.path().to_path_buf();
    let mut dims = Vec::new();
    for format in db.descriptor_formats()? {
        match format {
            // Float16 rows are read back as float32 values: they match alike.
            DescriptorFormat::Float32 { dim } | DescriptorFormat::Float16 { dim } => dims.push(dim),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::{DescriptorStorage, SchemaGeneration};
    use crate::extract::plan::check_descriptors;
    use crate::extract::ExtractError;
    use crate::model::feature_model::{builtin_model_id, BUILTIN_MATCHING};
    use crate::synthetic::{MultiViewScene, MultiViewSpec, SYNTHETIC_FEATURE_MODEL};

    /// A database of a small synthetic scene and its image ids.
    fn scene_database(dir: &std::path::Path) -> (Database, Vec<crate::colmap::ImageId>) {
        let db = Database::open(dir.join("scene.db"), SchemaGeneration::Legacy).unwrap();
        let ids =
            MultiViewScene::generate(&MultiViewSpec { num_cameras: 3, num_points: 50, seed: 4, ..Default::default() }).write(&db).unwrap();
        (db, ids)
    }

    #[test]
    fn matching_defaults_follow_the_recorded_model() {
        let dir = tempfile::tempdir().unwrap();
        let (db, ids) = scene_database(dir.path());
        let collection = Collection::read(&db).unwrap();
        assert_eq!(collection.feature_model.as_deref(), Some(SYNTHETIC_FEATURE_MODEL));
        assert_eq!(collection.matching_defaults(), REFERENCE_MATCHING);

        ids.iter().for_each(|&id| db.write_feature_model(id, builtin_model_id()).unwrap());
        assert_eq!(Collection::read(&db).unwrap().matching_defaults(), BUILTIN_MATCHING);

        db.write_feature_model(ids[0], "weights:RDD-v2.pth").unwrap();
        assert!(matches!(Collection::read(&db), Err(MatchPipelineError::MixedFeatureModels { models, .. }) if models.len() == 2));

        // A database written before the table existed: the reference's settings.
        db.conn.execute_batch("DROP TABLE rdd_feature_models").unwrap();
        let collection = Collection::read(&db).unwrap();
        assert_eq!((collection.feature_model.clone(), collection.matching_defaults()), (None, REFERENCE_MATCHING));
    }

    #[test]
    fn extract_refuses_another_models_features_unless_overwriting() {
        let dir = tempfile::tempdir().unwrap();
        let (db, _) = scene_database(dir.path());
        let dim = MultiViewSpec::default().dim;
        check_descriptors(&db, (dim, DescriptorStorage::Float32), SYNTHETIC_FEATURE_MODEL, false, &mut ()).unwrap();
        let refused = check_descriptors(&db, (dim, DescriptorStorage::Float32), builtin_model_id(), false, &mut ());
        assert!(matches!(refused, Err(ExtractError::ForeignFeatures { found, .. }) if found.contains(SYNTHETIC_FEATURE_MODEL)));
        check_descriptors(&db, (dim, DescriptorStorage::Float32), builtin_model_id(), true, &mut ()).unwrap();
        assert!(db.feature_models().unwrap().is_empty());
        // Removing one image's features forgets its model.
        let again = tempfile::tempdir().unwrap();
        let (db, ids) = scene_database(again.path());
        db.delete_features(ids[0]).unwrap();
        assert_eq!(db.feature_model_of(ids[0]).unwrap(), None);
        assert!(ids[1..].iter().all(|&id| db.feature_model_of(id).unwrap().as_deref() == Some(SYNTHETIC_FEATURE_MODEL)));
    }
}
