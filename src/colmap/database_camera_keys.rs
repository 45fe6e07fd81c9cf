//! Why each image has the camera it has: `rdd_camera_keys`, a table of our
//! own (`image_id`, the sharing mode, the image's EXIF camera key), written
//! with the image. COLMAP ignores it. It lets `merge` share cameras between
//! databases extracted apart exactly as one `extract` run would have shared
//! them, which the cameras table alone cannot tell (two images of one size
//! and focal length share a camera by EXIF, not by their parameters).
use std::collections::HashMap;

use super::camera_sharing::CameraSharing;
use super::database::Database;
use super::database_images::ImageId;
use super::error::Result;

const TABLE: &str = "rdd_camera_keys";

/// The inputs of [`crate::colmap::CameraAssigner`]'s decision for one image,
/// besides its name and size.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraKey {
    pub sharing: CameraSharing,
    /// [`crate::colmap::ExifCamera::camera_key`] of the image; `None` without EXIF.
    pub exif_key: Option<String>,
}

impl Database {
    /// Record the camera key of image `image_id`.
    pub fn write_camera_key(&self, image_id: ImageId, key: &CameraKey) -> Result<()> {
        self.conn
            .execute_batch(&format!(
                "CREATE TABLE IF NOT EXISTS {TABLE} (image_id INTEGER PRIMARY KEY NOT NULL, sharing TEXT NOT NULL, exif_key TEXT)"
            ))
            .map_err(|e| self.error("create the camera key table", e))?;
        self.conn
            .execute(
                &format!("INSERT OR REPLACE INTO {TABLE} (image_id, sharing, exif_key) VALUES (?1, ?2, ?3)"),
                rusqlite::params![image_id, key.sharing.name(), key.exif_key],
            )
            .map_err(|e| self.error(&format!("record the camera key of image {image_id}"), e))?;
        Ok(())
    }

    /// The recorded camera keys by image; empty for a database that another
    /// tool (or an older rdd-colmap) wrote.
    pub fn camera_keys(&self) -> Result<HashMap<ImageId, CameraKey>> {
        if !self.has_table(TABLE)? {
            return Ok(HashMap::new());
        }
        let rows: Vec<(ImageId, String, Option<String>)> = self
            .conn
            .prepare(&format!("SELECT image_id, sharing, exif_key FROM {TABLE}"))
            .and_then(|mut s| s.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))?.collect())
            .map_err(|e| self.error("read the camera keys", e))?;
        rows.into_iter()
            .map(|(id, sharing, exif_key)| {
                let sharing = CameraSharing::from_name(&sharing)
                    .ok_or_else(|| self.bad_row(format!("camera key of image {id}"), format!("`{sharing}` is not a sharing mode")))?;
                Ok((id, CameraKey { sharing, exif_key }))
            })
            .collect()
    }
}
