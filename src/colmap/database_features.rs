//! Keypoints and descriptors (COLMAP's `keypoints` and `descriptors` tables).
//!
//! # Keypoints
//!
//! One row per image: `rows = N`, `cols = 2`, `data` = N x 2 float32
//! (little-endian, row-major: x0 y0 x1 y1 ...). COLMAP's convention: the
//! origin is the top-left corner of the image, so the centre of the top-left
//! pixel is (0.5, 0.5). A detector that reports pixel-index coordinates
//! (the centre of the top-left pixel at (0, 0), as RDD does) must add 0.5
//! before writing. COLMAP reads 2-, 4- and 6-column keypoints; so do we
//! (keeping x, y).
//!
//! # Descriptors
//!
//! RDD descriptors are N x C unit float32 vectors (C = 64..256). They are
//! stored losslessly as their raw bytes, viewed as an N x (4 C) uint8 matrix:
//! `rows = N`, `cols = 4 * C`, `data` = the float32 values, little-endian,
//! row-major. This is the layout COLMAP 4 itself uses for float descriptors
//! (ALIKED: `FeatureDescriptors::FromFloat`), so COLMAP's readers load the
//! blob as the uint8 matrix it declares and never choke on it. In a modern
//! database `descriptors.type` is [`RDD_DESCRIPTOR_TYPE`] (COLMAP's
//! `FeatureExtractorType::UNDEFINED` = -1: not one of COLMAP's own
//! extractors, so COLMAP's SIFT/ALIKED matchers do not take them for
//! theirs). SIFT rows (`cols = 128`, uint8; `type = 0` in a modern database)
//! are recognised so that the two kinds are never mixed; for the same reason
//! C = 32 (whose 128 byte columns would look like SIFT in a legacy database)
//! is refused.
use rusqlite::{params, OptionalExtension};

use super::camera::CameraId;
use super::database::Database;
use super::database_images::{CameraRef, ImageId};
use super::error::{ColmapError, Result};
use super::pair_id::MAX_NUM_IMAGES;

/// `descriptors.type` we write in a modern database: COLMAP's
/// `FeatureExtractorType::UNDEFINED`.
pub const RDD_DESCRIPTOR_TYPE: i64 = -1;

/// COLMAP's `FeatureExtractorType::SIFT`.
const SIFT_DESCRIPTOR_TYPE: i64 = 0;

/// Columns of a SIFT descriptor row (128 uint8).
const SIFT_COLS: i64 = 128;

/// One image's float descriptors: `len()` rows of `dim` values, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Descriptors {
    dim: usize,
    data: Vec<f32>,
}

impl Descriptors {
    /// Wrap `data` (row-major, `data.len()` a multiple of `dim`).
    pub fn new(dim: usize, data: Vec<f32>) -> Result<Self> {
        let invalid = |reason: String| ColmapError::Invalid { what: "descriptors".into(), reason };
        if dim == 0 || !data.len().is_multiple_of(dim) {
            return Err(invalid(format!("{} values do not make rows of {dim}", data.len())));
        }
        if dim * 4 == SIFT_COLS as usize {
            return Err(invalid("32-dimensional float descriptors would be read as SIFT by COLMAP".into()));
        }
        Ok(Descriptors { dim, data })
    }

    /// Descriptor dimension C.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of descriptors N.
    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    /// Whether there are no descriptors.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Descriptor `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }

    /// All values, row-major.
    pub fn as_slice(&self) -> &[f32] {
        &self.data
    }
}

/// What kind of descriptors a database holds (one entry per distinct kind).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DescriptorFormat {
    /// COLMAP's SIFT: 128 uint8 columns.
    Sift,
    /// Float32 descriptors of dimension `dim`, as we write them.
    Float32 { dim: usize },
    /// Anything else (e.g. COLMAP 4's ALIKED); `type_id` is
    /// `descriptors.type` where the schema has it.
    Other { cols: usize, type_id: Option<i64> },
}

impl DescriptorFormat {
    fn classify(cols: i64, type_id: Option<i64>) -> Self {
        // COLMAP 4 migrates a legacy database by giving every row type 0
        // (SIFT), ours too: there the column count tells them apart, since
        // SIFT rows are 128 uint8 columns and ours never are.
        match type_id {
            Some(SIFT_DESCRIPTOR_TYPE) | None if cols == SIFT_COLS => DescriptorFormat::Sift,
            Some(RDD_DESCRIPTOR_TYPE | SIFT_DESCRIPTOR_TYPE) | None if cols % 4 == 0 && cols > 0 => {
                DescriptorFormat::Float32 { dim: cols as usize / 4 }
            }
            _ => DescriptorFormat::Other { cols: cols as usize, type_id },
        }
    }
}

impl Database {
    /// Write the keypoints of image `image_id` (COLMAP pixel coordinates,
    /// see the module docs), replacing any it had.
    pub fn write_keypoints(&self, image_id: ImageId, keypoints: &[[f32; 2]]) -> Result<()> {
        let blob: Vec<u8> = keypoints.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        self.conn
            .execute(
                "INSERT OR REPLACE INTO keypoints(image_id, rows, cols, data) VALUES(?1, ?2, 2, ?3)",
                params![image_id, keypoints.len() as i64, blob],
            )
            .map_err(|e| self.error(&format!("write keypoints of image {image_id}"), e))?;
        Ok(())
    }

    /// The keypoints of image `image_id` (x, y), or `None` if it has none.
    pub fn keypoints(&self, image_id: ImageId) -> Result<Option<Vec<[f32; 2]>>> {
        let Some((rows, cols, data)) = self.matrix_row("keypoints", image_id)? else { return Ok(None) };
        let what = || format!("keypoints of image {image_id}");
        if ![2, 4, 6].contains(&cols) || data.len() != rows * cols * 4 {
            return Err(self.bad_row(what(), format!("{rows} x {cols} with {} bytes is not COLMAP's float32 keypoint matrix", data.len())));
        }
        let values: Vec<f32> = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(Some(values.chunks_exact(cols).map(|kp| [kp[0], kp[1]]).collect()))
    }

    /// Whether image `image_id` has a keypoints row.
    pub fn has_keypoints(&self, image_id: ImageId) -> Result<bool> {
        self.has_row("keypoints", image_id)
    }

    /// Whether image `image_id` has a descriptors row.
    pub fn has_descriptors(&self, image_id: ImageId) -> Result<bool> {
        self.has_row("descriptors", image_id)
    }

    /// Write the float descriptors of image `image_id` (layout in the module
    /// docs), replacing any it had.
    pub fn write_descriptors(&self, image_id: ImageId, descriptors: &Descriptors) -> Result<()> {
        let blob: Vec<u8> = descriptors.as_slice().iter().flat_map(|v| v.to_le_bytes()).collect();
        let (rows, cols) = (descriptors.len() as i64, (descriptors.dim() * 4) as i64);
        let written = if self.descriptors_have_type {
            self.conn.execute(
                "INSERT OR REPLACE INTO descriptors(image_id, rows, cols, data, type) VALUES(?1, ?2, ?3, ?4, ?5)",
                params![image_id, rows, cols, blob, RDD_DESCRIPTOR_TYPE],
            )
        } else {
            self.conn.execute(
                "INSERT OR REPLACE INTO descriptors(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
                params![image_id, rows, cols, blob],
            )
        };
        written.map_err(|e| self.error(&format!("write descriptors of image {image_id}"), e))?;
        Ok(())
    }

    /// The float descriptors of image `image_id`, or `None` if it has none.
    /// Fails for SIFT or other foreign descriptors.
    pub fn descriptors(&self, image_id: ImageId) -> Result<Option<Descriptors>> {
        let Some((rows, cols, data)) = self.matrix_row("descriptors", image_id)? else { return Ok(None) };
        let what = || format!("descriptors of image {image_id}");
        let type_id = self.descriptor_type(image_id)?;
        let DescriptorFormat::Float32 { dim } = DescriptorFormat::classify(cols as i64, type_id) else {
            return Err(self
                .bad_row(what(), format!("{cols} columns (type {type_id:?}) are not float32 descriptors written by rdd-colmap (SIFT?)")));
        };
        if data.len() != rows * cols {
            return Err(self.bad_row(what(), format!("{} bytes for {rows} x {cols}", data.len())));
        }
        let values = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        Ok(Some(Descriptors { dim, data: values }))
    }

    fn descriptor_type(&self, image_id: ImageId) -> Result<Option<i64>> {
        if !self.descriptors_have_type {
            return Ok(None);
        }
        self.conn
            .query_row("SELECT type FROM descriptors WHERE image_id = ?1", [image_id], |r| r.get(0))
            .map_err(|e| self.error("read descriptor type", e))
    }

    /// The distinct kinds of descriptors in the database.
    pub fn descriptor_formats(&self) -> Result<Vec<DescriptorFormat>> {
        let sql = if self.descriptors_have_type {
            "SELECT DISTINCT cols, type FROM descriptors"
        } else {
            "SELECT DISTINCT cols, NULL FROM descriptors"
        };
        let kinds: Vec<(i64, Option<i64>)> = self
            .conn
            .prepare(sql)
            .and_then(|mut s| s.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?.collect())
            .map_err(|e| self.error("read descriptor formats", e))?;
        let mut formats: Vec<DescriptorFormat> = kinds.into_iter().map(|(c, t)| DescriptorFormat::classify(c, t)).collect();
        formats.dedup();
        Ok(formats)
    }

    /// Whether the database holds COLMAP SIFT descriptors (which RDD features
    /// must not be mixed with).
    pub fn has_sift_descriptors(&self) -> Result<bool> {
        Ok(self.descriptor_formats()?.contains(&DescriptorFormat::Sift))
    }

    /// Keypoints and descriptors of an existing image, written together with
    /// the name of the `model` that made them.
    pub fn write_features(&self, image_id: ImageId, keypoints: &[[f32; 2]], descriptors: &Descriptors, model: &str) -> Result<()> {
        if keypoints.len() != descriptors.len() {
            return Err(ColmapError::Invalid {
                what: format!("features of image {image_id}"),
                reason: format!("{} keypoints but {} descriptors", keypoints.len(), descriptors.len()),
            });
        }
        let tx = self.begin()?;
        self.write_keypoints(image_id, keypoints)?;
        self.write_descriptors(image_id, descriptors)?;
        self.write_feature_model(image_id, model)?;
        tx.commit()
    }

    /// One whole image in one transaction: its camera if new, its image row
    /// (and frame), keypoints and descriptors. A kill at any moment leaves
    /// either all of it or none.
    pub fn add_image_with_features(
        &self,
        name: &str,
        camera: CameraRef<'_>,
        keypoints: &[[f32; 2]],
        descriptors: &Descriptors,
        model: &str,
    ) -> Result<(CameraId, ImageId)> {
        let tx = self.begin()?;
        let (camera_id, image_id) = self.add_image_with_camera(name, camera)?;
        self.write_features(image_id, keypoints, descriptors, model)?;
        tx.commit()?;
        Ok((camera_id, image_id))
    }

    /// Remove the keypoints and descriptors of image `image_id`, and the
    /// matches and geometries of its pairs (their indices point into the old
    /// keypoints). For `--overwrite`.
    pub fn delete_features(&self, image_id: ImageId) -> Result<()> {
        let tx = self.begin()?;
        for table in ["keypoints", "descriptors"] {
            self.conn
                .execute(&format!("DELETE FROM {table} WHERE image_id = ?1"), [image_id])
                .map_err(|e| self.error(&format!("delete {table} of image {image_id}"), e))?;
        }
        for table in ["matches", "two_view_geometries"] {
            self.conn
                .execute(&format!("DELETE FROM {table} WHERE pair_id / ?1 = ?2 OR pair_id % ?1 = ?2"), params![MAX_NUM_IMAGES, image_id])
                .map_err(|e| self.error(&format!("delete {table} of image {image_id}"), e))?;
        }
        self.delete_feature_model(Some(image_id))?;
        tx.commit()
    }

    /// Remove all keypoints, descriptors, matches and geometries, keeping
    /// cameras and images.
    pub fn clear_features(&self) -> Result<()> {
        let tx = self.begin()?;
        for table in ["keypoints", "descriptors", "matches", "two_view_geometries"] {
            self.conn.execute(&format!("DELETE FROM {table}"), []).map_err(|e| self.error(&format!("clear {table}"), e))?;
        }
        self.delete_feature_model(None)?;
        tx.commit()
    }

    /// Total number of keypoints over all images.
    pub fn num_keypoints(&self) -> Result<usize> {
        let n: Option<i64> =
            self.conn.query_row("SELECT SUM(rows) FROM keypoints", [], |r| r.get(0)).map_err(|e| self.error("count keypoints", e))?;
        Ok(n.unwrap_or(0) as usize)
    }

    fn has_row(&self, table: &str, image_id: ImageId) -> Result<bool> {
        self.conn
            .query_row(&format!("SELECT EXISTS(SELECT 1 FROM {table} WHERE image_id = ?1)"), [image_id], |r| r.get(0))
            .map_err(|e| self.error(&format!("look up {table} of image {image_id}"), e))
    }

    /// `(rows, cols, data)` of a COLMAP matrix row keyed by image id.
    fn matrix_row(&self, table: &str, image_id: ImageId) -> Result<Option<(usize, usize, Vec<u8>)>> {
        let row: Option<(i64, i64, Option<Vec<u8>>)> = self
            .conn
            .query_row(&format!("SELECT rows, cols, data FROM {table} WHERE image_id = ?1"), [image_id], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?))
            })
            .optional()
            .map_err(|e| self.error(&format!("read {table} of image {image_id}"), e))?;
        row.map(|(rows, cols, data)| {
            if rows < 0 || cols < 0 {
                return Err(self.bad_row(format!("{table} of image {image_id}"), format!("negative size {rows} x {cols}")));
            }
            Ok((rows as usize, cols as usize, data.unwrap_or_default()))
        })
        .transpose()
    }
}
