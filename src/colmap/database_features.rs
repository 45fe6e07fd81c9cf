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

/// How descriptor values are stored: float32, or float16 (half the bytes;
/// recorded per image in a table of ours, since the column count alone
/// cannot tell a C-dimensional float16 row from a C/2-dimensional float32 one).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum DescriptorStorage {
    #[default]
    Float32,
    Float16,
}

impl DescriptorStorage {
    /// Bytes of one stored value.
    pub fn bytes(self) -> usize {
        match self {
            DescriptorStorage::Float32 => 4,
            DescriptorStorage::Float16 => 2,
        }
    }

    /// `f32` / `f16`, as the database records it and `--descriptor-dtype` takes it.
    pub fn name(self) -> &'static str {
        match self {
            DescriptorStorage::Float32 => "f32",
            DescriptorStorage::Float16 => "f16",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [DescriptorStorage::Float32, DescriptorStorage::Float16].into_iter().find(|s| s.name() == name)
    }
}

/// One image's float descriptors: `len()` rows of `dim` values, row-major,
/// and the precision they are (to be) stored in.
#[derive(Clone, Debug, PartialEq)]
pub struct Descriptors {
    dim: usize,
    data: Vec<f32>,
    storage: DescriptorStorage,
}

impl Descriptors {
    /// Wrap `data` (row-major, `data.len()` a multiple of `dim`).
    pub fn new(dim: usize, data: Vec<f32>) -> Result<Self> {
        let invalid = |reason: String| ColmapError::Invalid { what: "descriptors".into(), reason };
        if dim == 0 || !data.len().is_multiple_of(dim) {
            return Err(invalid(format!("{} values do not make rows of {dim}", data.len())));
        }
        check_not_sift_sized(dim, DescriptorStorage::Float32)?;
        Ok(Descriptors { dim, data, storage: DescriptorStorage::Float32 })
    }

    /// These descriptors as `storage` keeps them: rounded to the nearest
    /// float16 for [`DescriptorStorage::Float16`], so that they equal what
    /// the database gives back.
    pub fn stored_as(mut self, storage: DescriptorStorage) -> Result<Self> {
        check_not_sift_sized(self.dim, storage)?;
        if storage == DescriptorStorage::Float16 {
            self.data.iter_mut().for_each(|v| *v = half::f16::from_f32(*v).to_f32());
        }
        self.storage = storage;
        Ok(self)
    }

    /// Keep the rows `i` where `keep[i]` (rows past `keep`'s end go).
    pub fn retain_rows(&mut self, keep: &[bool]) {
        let dim = self.dim;
        let kept: Vec<f32> = self.data.chunks_exact(dim).zip(keep).filter(|(_, &k)| k).flat_map(|(row, _)| row.iter().copied()).collect();
        self.data = kept;
    }

    /// The precision these descriptors are stored in.
    pub fn storage(&self) -> DescriptorStorage {
        self.storage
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

/// Rows of 128 bytes would be read as SIFT by COLMAP (32-d float32, 64-d float16).
fn check_not_sift_sized(dim: usize, storage: DescriptorStorage) -> Result<()> {
    if dim * storage.bytes() == SIFT_COLS as usize {
        return Err(ColmapError::Invalid {
            what: "descriptors".into(),
            reason: format!("{dim}-dimensional {} descriptors are 128 bytes a row, which COLMAP reads as SIFT", storage.name()),
        });
    }
    Ok(())
}

/// What kind of descriptors a database holds (one entry per distinct kind).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DescriptorFormat {
    /// COLMAP's SIFT: 128 uint8 columns.
    Sift,
    /// Float32 descriptors of dimension `dim`, as we write them.
    Float32 { dim: usize },
    /// Float16 descriptors of dimension `dim` (`extract --descriptor-dtype f16`).
    Float16 { dim: usize },
    /// Anything else (e.g. COLMAP 4's ALIKED); `type_id` is
    /// `descriptors.type` where the schema has it.
    Other { cols: usize, type_id: Option<i64> },
}

impl DescriptorFormat {
    /// The format of float descriptors of `dim` stored as `storage`.
    pub fn of(dim: usize, storage: DescriptorStorage) -> Self {
        match storage {
            DescriptorStorage::Float32 => DescriptorFormat::Float32 { dim },
            DescriptorStorage::Float16 => DescriptorFormat::Float16 { dim },
        }
    }

    /// The format of a row, given the storage our table records for it.
    fn classify_stored(cols: i64, type_id: Option<i64>, storage: Option<DescriptorStorage>) -> Self {
        match (storage, Self::classify(cols, type_id)) {
            (Some(DescriptorStorage::Float16), DescriptorFormat::Float32 { .. } | DescriptorFormat::Sift) => {
                DescriptorFormat::Float16 { dim: cols as usize / 2 }
            }
            (_, format) => format,
        }
    }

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
        let storage = descriptors.storage();
        let blob: Vec<u8> = match storage {
            DescriptorStorage::Float32 => descriptors.as_slice().iter().flat_map(|v| v.to_le_bytes()).collect(),
            DescriptorStorage::Float16 => descriptors.as_slice().iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect(),
        };
        let (rows, cols) = (descriptors.len() as i64, (descriptors.dim() * storage.bytes()) as i64);
        let tx = self.begin()?;
        self.write_descriptor_storage(image_id, storage)?;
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
        tx.commit()
    }

    /// The float descriptors of image `image_id`, or `None` if it has none.
    /// Fails for SIFT or other foreign descriptors.
    pub fn descriptors(&self, image_id: ImageId) -> Result<Option<Descriptors>> {
        let Some((rows, cols, data)) = self.matrix_row("descriptors", image_id)? else { return Ok(None) };
        let what = || format!("descriptors of image {image_id}");
        let type_id = self.descriptor_type(image_id)?;
        let storage = self.descriptor_storage(image_id)?;
        let (dim, storage) = match DescriptorFormat::classify_stored(cols as i64, type_id, storage) {
            DescriptorFormat::Float32 { dim } => (dim, DescriptorStorage::Float32),
            DescriptorFormat::Float16 { dim } => (dim, DescriptorStorage::Float16),
            _ => {
                let reason = format!("{cols} columns (type {type_id:?}) are not float descriptors written by rdd-colmap (SIFT?)");
                return Err(self.bad_row(what(), reason));
            }
        };
        if data.len() != rows * cols {
            return Err(self.bad_row(what(), format!("{} bytes for {rows} x {cols}", data.len())));
        }
        let values = match storage {
            DescriptorStorage::Float32 => data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            DescriptorStorage::Float16 => data.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        };
        Ok(Some(Descriptors { dim, data: values, storage }))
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
        let type_column = if self.descriptors_have_type { "d.type" } else { "NULL" };
        let sql = match self.descriptor_storage_table()? {
            Some(table) => {
                format!("SELECT DISTINCT d.cols, {type_column}, s.storage FROM descriptors d LEFT JOIN {table} s USING (image_id)")
            }
            None => format!("SELECT DISTINCT d.cols, {type_column}, NULL FROM descriptors d"),
        };
        let kinds: Vec<(i64, Option<i64>, Option<String>)> = self
            .conn
            .prepare(&sql)
            .and_then(|mut s| s.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?.collect())
            .map_err(|e| self.error("read descriptor formats", e))?;
        let mut formats: Vec<DescriptorFormat> = kinds
            .into_iter()
            .map(|(c, t, s)| DescriptorFormat::classify_stored(c, t, s.as_deref().and_then(DescriptorStorage::from_name)))
            .collect();
        let mut distinct = Vec::new();
        for format in formats.drain(..) {
            if !distinct.contains(&format) {
                distinct.push(format);
            }
        }
        Ok(distinct)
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
        self.delete_descriptor_storage(Some(image_id))?;
        self.delete_sparse_count(Some(image_id))?;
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
        self.delete_descriptor_storage(None)?;
        self.delete_sparse_count(None)?;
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
