//! The writer stage: one thread that owns the database and writes each
//! image in one transaction (its camera if new, its image row and, in a
//! modern database, frame, its keypoints and descriptors), so that a
//! `kill -9` at any moment leaves every image complete or absent.
//!
//! Cameras are assigned here, in image name order, as COLMAP's
//! `ImageReader` assigns them (see [`CameraAssigner`]).
use super::network::ColmapFeatures;
use super::outcome::{Outcome, Unusable};
use super::plan::Job;
use crate::colmap::{
    Camera, CameraAssigner, CameraChoice, CameraId, CameraKey, CameraRef, ColmapError, CoordinateSystem, Database, ExifRule, ImageExif,
    ImageId, ImageRow, PositionPrior, Result,
};

/// What reaches the writer for one job, in name order.
pub enum ToWrite {
    /// Features of an image, of `size` (width, height) pixels in its file.
    Features {
        job: Job,
        size: (u32, u32),
        exif: ImageExif,
        features: ColmapFeatures,
    },
    /// An image complete already.
    Kept {
        job: Job,
        exif: ImageExif,
    },
    Failed(Unusable),
}

/// `Err(reason)` when this image (alone) cannot be written.
type ImageWritten = std::result::Result<(), String>;

/// Writes the images of one batch.
pub struct Writer<'db> {
    db: &'db Database,
    cameras: CameraAssigner,
    /// Recorded with each image's features.
    feature_model: &'db str,
}

impl<'db> Writer<'db> {
    pub fn new(db: &'db Database, cameras: CameraAssigner, feature_model: &'db str) -> Self {
        Writer { db, cameras, feature_model }
    }

    /// Write one item. A problem of this image alone (its size does not fit
    /// its camera) is its [`Outcome::Failed`]; an `Err` is a database
    /// failure that stops the batch.
    pub fn write(&mut self, item: ToWrite) -> Result<Outcome> {
        match item {
            ToWrite::Failed(unusable) => Ok(Outcome::Failed(unusable)),
            ToWrite::Kept { job, exif } => {
                if let Some(row) = &job.row {
                    if let Some(camera) = self.db.camera(row.camera_id)? {
                        self.cameras.adopt(&row.name, &camera, &exif.camera);
                    }
                }
                Ok(Outcome::AlreadyDone { name: job.file.name })
            }
            ToWrite::Features { job, size, exif, features } => {
                let keypoints = features.keypoints.len();
                let written = match &job.row {
                    None => self.add_image(&job, size, &exif, &features)?,
                    Some(row) => self.refill_image(row, size, &exif, &features)?,
                };
                Ok(match written {
                    Ok(()) => Outcome::Extracted { name: job.file.name, keypoints },
                    Err(reason) => Outcome::Failed(Unusable::new(job.file.path, reason)),
                })
            }
        }
    }

    /// A new image: camera (shared or new), image row and features at once.
    fn add_image(&mut self, job: &Job, (w, h): (u32, u32), exif: &ImageExif, f: &ColmapFeatures) -> Result<ImageWritten> {
        let decision = match self.cameras.assign(&job.file.name, w, h, &exif.camera) {
            Ok(decision) => decision,
            Err(ColmapError::Invalid { reason, .. }) => return Ok(Err(reason)),
            Err(e) => return Err(e),
        };
        let camera = match &decision.choice {
            CameraChoice::Existing(id) => CameraRef::Existing(*id),
            CameraChoice::New(camera) => CameraRef::New(camera),
        };
        let key = CameraKey { sharing: self.cameras.sharing(), exif_key: decision.exif_key().map(str::to_string) };
        let tx = self.db.begin()?;
        let (camera_id, image_id) = tx.add_image_with_features(&job.file.name, camera, &f.keypoints, &f.descriptors, self.feature_model)?;
        tx.write_camera_key(image_id, &key)?;
        self.write_gps(image_id, camera_id, exif)?;
        if let Some(sparse) = f.sparse {
            tx.write_sparse_count(image_id, sparse)?;
        }
        tx.commit()?;
        self.cameras.confirm(decision, camera_id);
        Ok(Ok(()))
    }

    /// An image row already there (without features, or `--overwrite`): new
    /// features, replacing any old ones and the matches that pointed into
    /// them, for the camera it has.
    fn refill_image(&mut self, row: &ImageRow, (w, h): (u32, u32), exif: &ImageExif, f: &ColmapFeatures) -> Result<ImageWritten> {
        let Some(camera) = self.db.camera(row.camera_id)? else {
            return Ok(Err(format!("its image row names camera {}, which the database lacks", row.camera_id)));
        };
        if (camera.width, camera.height) != (w, h) {
            return Ok(Err(size_mismatch(w, h, &camera)));
        }
        let tx = self.db.begin()?;
        self.db.delete_features(row.image_id)?;
        self.db.write_features(row.image_id, &f.keypoints, &f.descriptors, self.feature_model)?;
        self.db.write_camera_key(row.image_id, &CameraKey { sharing: self.cameras.sharing(), exif_key: exif.camera.camera_key(w, h) })?;
        self.write_gps(row.image_id, row.camera_id, exif)?;
        if let Some(sparse) = f.sparse {
            self.db.write_sparse_count(row.image_id, sparse)?;
        }
        tx.commit()?;
        self.cameras.adopt(&row.name, &camera, &exif.camera);
        Ok(Ok(()))
    }

    /// The photo's GPS position as the image's position prior, as COLMAP's
    /// image reader records it for the database's schema.
    fn write_gps(&self, image_id: ImageId, camera_id: CameraId, exif: &ImageExif) -> Result<()> {
        let Some(gps) = &exif.gps else { return Ok(()) };
        let position = gps.position(ExifRule::for_schema(self.db.schema()));
        self.db.write_position_prior(image_id, camera_id, &PositionPrior { position, coordinate_system: CoordinateSystem::Wgs84 })
    }
}

fn size_mismatch(w: u32, h: u32, camera: &Camera) -> String {
    format!("is {w}x{h} px but its camera {} in the database is {}x{}", camera.camera_id, camera.width, camera.height)
}
