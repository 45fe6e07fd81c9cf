//! Cameras, rigs, images and frames (COLMAP's `cameras`, `rigs`, `images`,
//! `frames` and `frame_data` tables).
//!
//! In a modern database every camera is the reference sensor of its own
//! rig, and every image the only data of its own frame of that rig: these
//! are the rows COLMAP 4's feature extractor writes (`ImageReader::Next`
//! writes a rig `(ref_sensor_id = camera_id, ref_sensor_type = CAMERA)` for
//! a camera without one; `FeatureWriterThread` writes a frame of that rig
//! with one `frame_data (data_id = image_id, sensor_id = camera_id,
//! sensor_type = CAMERA)` row). Grouping cameras into multi-sensor rigs is
//! left to COLMAP's `rig_configurator`, as with COLMAP's own extraction.
//! A legacy database has none of these tables.
use std::path::Path;

use rusqlite::{params, OptionalExtension, Row};

use super::camera::{Camera, CameraId};
use super::camera_model::CameraModel;
use super::database::Database;
use super::error::{ColmapError, Result};
use super::schema::SchemaGeneration;

/// COLMAP's `image_t`: the `images.image_id` column.
pub type ImageId = u32;

/// COLMAP's `SensorType::CAMERA` (`INVALID = -1, CAMERA = 0, IMU = 1`).
const SENSOR_TYPE_CAMERA: i64 = 0;

/// One row of the `images` table.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageRow {
    pub image_id: ImageId,
    /// Path relative to the image folder, with `/` separators.
    pub name: String,
    pub camera_id: CameraId,
}

/// The camera of an image being added: one already in the database, or a
/// new one to write in the same transaction.
#[derive(Clone, Copy, Debug)]
pub enum CameraRef<'a> {
    Existing(CameraId),
    New(&'a Camera),
}

impl Database {
    /// Write a new camera (its `camera_id` field is ignored) and, in a modern
    /// database that keeps rigs, its rig. Returns the new id.
    pub fn add_camera(&self, camera: &Camera) -> Result<CameraId> {
        camera.verify_params()?;
        let tx = self.begin()?;
        let with_rig = self.keeps_rigs_and_frames()?;
        self.conn
            .execute(
                "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) VALUES(NULL, ?1, ?2, ?3, ?4, ?5)",
                camera_columns(camera),
            )
            .map_err(|e| self.error("write camera", e))?;
        let camera_id = self.conn.last_insert_rowid() as CameraId;
        if with_rig {
            self.ensure_rig(camera_id)?;
        }
        tx.commit()?;
        Ok(camera_id)
    }

    /// Copy the cameras and images of `source` into this empty legacy
    /// database under their own ids, in one transaction: a database that
    /// receives matches between `source`'s images (a sharded `match`)
    /// then names them as `source` does. Features are not copied.
    pub fn copy_images_of(&self, source: &Database) -> Result<()> {
        if self.schema() != SchemaGeneration::Legacy || self.num_images()? > 0 {
            return Err(self.bad_row("images", "copying images needs an empty legacy database"));
        }
        let tx = self.begin()?;
        for camera in source.cameras()? {
            let (model, width, height, params_blob, prior) = camera_columns(&camera);
            self.conn
                .execute(
                    "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
                    params![camera.camera_id, model, width, height, params_blob, prior],
                )
                .map_err(|e| self.error("copy camera", e))?;
        }
        for image in source.images()? {
            self.conn
                .execute(
                    "INSERT INTO images(image_id, name, camera_id) VALUES(?1, ?2, ?3)",
                    params![image.image_id, image.name, image.camera_id],
                )
                .map_err(|e| self.error(&format!("copy image {}", image.name), e))?;
        }
        tx.commit()
    }

    /// Overwrite model, size, parameters and prior flag of camera
    /// `camera.camera_id`.
    pub fn update_camera(&self, camera: &Camera) -> Result<()> {
        camera.verify_params()?;
        let (model, width, height, params_blob, prior) = camera_columns(camera);
        let changed = self
            .conn
            .execute(
                "UPDATE cameras SET model = ?1, width = ?2, height = ?3, params = ?4, prior_focal_length = ?5 WHERE camera_id = ?6",
                params![model, width, height, params_blob, prior, camera.camera_id],
            )
            .map_err(|e| self.error("update camera", e))?;
        if changed == 0 {
            return Err(self.bad_row(format!("camera {}", camera.camera_id), "no such camera to update"));
        }
        Ok(())
    }

    /// The camera with id `camera_id`, if any.
    pub fn camera(&self, camera_id: CameraId) -> Result<Option<Camera>> {
        self.conn
            .query_row(
                "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras WHERE camera_id = ?1",
                [camera_id],
                raw_camera,
            )
            .optional()
            .map_err(|e| self.error("read camera", e))?
            .map(|raw| self.camera_from_raw(raw))
            .transpose()
    }

    /// All cameras, by id.
    pub fn cameras(&self) -> Result<Vec<Camera>> {
        let raws: Vec<RawCamera> = self
            .conn
            .prepare("SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras ORDER BY camera_id")
            .and_then(|mut s| s.query_map([], raw_camera)?.collect())
            .map_err(|e| self.error("read cameras", e))?;
        raws.into_iter().map(|raw| self.camera_from_raw(raw)).collect()
    }

    fn camera_from_raw(&self, raw: RawCamera) -> Result<Camera> {
        let what = || format!("camera {}", raw.camera_id);
        let model = CameraModel::from_id(raw.model).map_err(|e| self.bad_row(what(), e.to_string()))?;
        let params = f64s_from_blob(&raw.params).ok_or_else(|| self.bad_row(what(), "params blob is not a list of float64"))?;
        let camera = Camera {
            camera_id: raw.camera_id,
            model,
            width: raw.width,
            height: raw.height,
            params,
            has_prior_focal_length: raw.prior_focal_length != 0,
        };
        camera.verify_params().map_err(|e| self.bad_row(what(), e.to_string()))?;
        Ok(camera)
    }

    /// Give camera `camera_id` its own rig unless some rig already holds it
    /// (as COLMAP 4's `ImageReader` does).
    fn ensure_rig(&self, camera_id: CameraId) -> Result<()> {
        let in_rig: bool = self
            .conn
            .query_row(
                "SELECT EXISTS(SELECT 1 FROM rigs WHERE ref_sensor_id = ?1 AND ref_sensor_type = ?2)
                     OR EXISTS(SELECT 1 FROM rig_sensors WHERE sensor_id = ?1 AND sensor_type = ?2)",
                params![camera_id, SENSOR_TYPE_CAMERA],
                |r| r.get(0),
            )
            .map_err(|e| self.error("look up rig", e))?;
        if !in_rig {
            self.conn
                .execute(
                    "INSERT INTO rigs(rig_id, ref_sensor_id, ref_sensor_type) VALUES(NULL, ?1, ?2)",
                    params![camera_id, SENSOR_TYPE_CAMERA],
                )
                .map_err(|e| self.error("write rig", e))?;
        }
        Ok(())
    }

    /// The rig whose (reference or other) sensor is camera `camera_id`.
    fn rig_of_camera(&self, camera_id: CameraId) -> Result<i64> {
        self.conn
            .query_row(
                "SELECT rig_id FROM rigs WHERE ref_sensor_id = ?1 AND ref_sensor_type = ?2
                 UNION ALL SELECT rig_id FROM rig_sensors WHERE sensor_id = ?1 AND sensor_type = ?2 LIMIT 1",
                params![camera_id, SENSOR_TYPE_CAMERA],
                |r| r.get(0),
            )
            .map_err(|e| self.error(&format!("find rig of camera {camera_id}"), e))
    }

    /// Write a new image row for camera `camera_id` (which must exist); in a
    /// modern database that keeps rigs and frames also its frame. `name` is the path relative to the
    /// image folder with `/` separators (see [`image_name`]).
    pub fn add_image(&self, name: &str, camera_id: CameraId) -> Result<ImageId> {
        check_image_name(name)?;
        let tx = self.begin()?;
        let with_frame = self.keeps_rigs_and_frames()?;
        self.conn
            .execute("INSERT INTO images(image_id, name, camera_id) VALUES(NULL, ?1, ?2)", params![name, camera_id])
            .map_err(|e| self.error(&format!("write image {name}"), e))?;
        let image_id = self.conn.last_insert_rowid() as ImageId;
        if with_frame {
            self.ensure_rig(camera_id)?;
            let rig_id = self.rig_of_camera(camera_id)?;
            self.conn
                .execute("INSERT INTO frames(frame_id, rig_id) VALUES(NULL, ?1)", [rig_id])
                .map_err(|e| self.error(&format!("write frame of image {name}"), e))?;
            let frame_id = self.conn.last_insert_rowid();
            self.conn
                .execute(
                    "INSERT INTO frame_data(frame_id, data_id, sensor_id, sensor_type) VALUES(?1, ?2, ?3, ?4)",
                    params![frame_id, image_id, camera_id, SENSOR_TYPE_CAMERA],
                )
                .map_err(|e| self.error(&format!("write frame data of image {name}"), e))?;
        }
        tx.commit()?;
        Ok(image_id)
    }

    /// Whether new cameras get rigs and new images frames: in a modern
    /// database, unless it has cameras or images but neither rig nor frame.
    /// That is a legacy database COLMAP 4 has migrated: its readers make a
    /// rig for each camera only where no rig exists and a frame for each
    /// image only where no frame exists (frames for some images only stop
    /// them), so such a database stays without.
    fn keeps_rigs_and_frames(&self) -> Result<bool> {
        if self.schema() != SchemaGeneration::Modern {
            return Ok(false);
        }
        Ok(self.has_rows("rigs")? || self.has_rows("frames")? || !(self.has_rows("cameras")? || self.has_rows("images")?))
    }

    /// Write a new image and, if `camera` is new, its camera, in one step.
    pub fn add_image_with_camera(&self, name: &str, camera: CameraRef<'_>) -> Result<(CameraId, ImageId)> {
        let tx = self.begin()?;
        let camera_id = match camera {
            CameraRef::Existing(id) => id,
            CameraRef::New(camera) => self.add_camera(camera)?,
        };
        let image_id = self.add_image(name, camera_id)?;
        tx.commit()?;
        Ok((camera_id, image_id))
    }

    /// All images, by id.
    pub fn images(&self) -> Result<Vec<ImageRow>> {
        self.conn
            .prepare("SELECT image_id, name, camera_id FROM images ORDER BY image_id")
            .and_then(|mut s| s.query_map([], image_row)?.collect())
            .map_err(|e| self.error("read images", e))
    }

    /// The image named `name`, if any.
    pub fn image_by_name(&self, name: &str) -> Result<Option<ImageRow>> {
        self.conn
            .query_row("SELECT image_id, name, camera_id FROM images WHERE name = ?1", [name], image_row)
            .optional()
            .map_err(|e| self.error(&format!("read image {name}"), e))
    }

    /// Number of rows in `cameras`.
    pub fn num_cameras(&self) -> Result<usize> {
        self.count("cameras")
    }

    /// Number of rows in `images`.
    pub fn num_images(&self) -> Result<usize> {
        self.count("images")
    }
}

/// COLMAP's image name for `path` under `image_root`: the relative path with
/// `/` separators (COLMAP's `GetNormalizedRelativePath`). Fails for a path
/// outside the root or one that is not valid UTF-8 (SQLite's text is UTF-8).
pub fn image_name(image_root: &Path, path: &Path) -> Result<String> {
    let invalid = |reason: &str| ColmapError::Invalid { what: format!("image path {}", path.display()), reason: reason.to_string() };
    let relative = path.strip_prefix(image_root).map_err(|_| invalid("not inside the image folder"))?;
    let parts: Option<Vec<&str>> = relative.components().map(|c| c.as_os_str().to_str()).collect();
    let name = parts.ok_or_else(|| invalid("file name is not valid UTF-8"))?.join("/");
    check_image_name(&name)?;
    Ok(name)
}

fn check_image_name(name: &str) -> Result<()> {
    let invalid = |reason: &str| Err(ColmapError::Invalid { what: format!("image name `{name}`"), reason: reason.to_string() });
    if name.is_empty() {
        invalid("empty")
    } else if name.contains('\\') {
        invalid("COLMAP names use `/` separators, not `\\`")
    } else if name.starts_with('/') {
        invalid("must be relative to the image folder")
    } else {
        Ok(())
    }
}

struct RawCamera {
    camera_id: CameraId,
    model: i64,
    width: u32,
    height: u32,
    params: Vec<u8>,
    prior_focal_length: i64,
}

fn raw_camera(row: &Row<'_>) -> rusqlite::Result<RawCamera> {
    Ok(RawCamera {
        camera_id: row.get(0)?,
        model: row.get(1)?,
        width: row.get(2)?,
        height: row.get(3)?,
        params: row.get::<_, Option<Vec<u8>>>(4)?.unwrap_or_default(),
        prior_focal_length: row.get(5)?,
    })
}

fn image_row(row: &Row<'_>) -> rusqlite::Result<ImageRow> {
    Ok(ImageRow { image_id: row.get(0)?, name: row.get(1)?, camera_id: row.get(2)? })
}

/// Little-endian float64 bytes, COLMAP's `params` blob.
pub(crate) fn f64_blob(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

pub(crate) fn f64s_from_blob(blob: &[u8]) -> Option<Vec<f64>> {
    blob.len().is_multiple_of(8).then(|| blob.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect())
}

/// The `cameras` columns after `camera_id` (model, width, height, params,
/// prior_focal_length), as COLMAP stores them.
fn camera_columns(camera: &Camera) -> (i64, u32, u32, Vec<u8>, i64) {
    (camera.model.id(), camera.width, camera.height, f64_blob(&camera.params), camera.has_prior_focal_length as i64)
}
