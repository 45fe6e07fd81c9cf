//! Which of an image's keypoints are RDD* dense points: `rdd_dense_points`,
//! a table of our own (`image_id`, the number of sparse keypoints) that
//! COLMAP ignores. `extract --dense N` stores an image's dense points as
//! ordinary keypoints and descriptors after its sparse ones, so that COLMAP
//! can track them; this table tells `match` where they start.
use std::collections::HashMap;

use super::database::Database;
use super::database_images::ImageId;
use super::error::Result;

const TABLE: &str = "rdd_dense_points";

impl Database {
    /// Record that the first `sparse` keypoints of image `image_id` are sparse, the rest dense.
    pub fn write_sparse_count(&self, image_id: ImageId, sparse: usize) -> Result<()> {
        self.conn
            .execute_batch(&format!("CREATE TABLE IF NOT EXISTS {TABLE} (image_id INTEGER PRIMARY KEY NOT NULL, sparse INTEGER NOT NULL)"))
            .map_err(|e| self.error("create the dense point table", e))?;
        self.conn
            .execute(
                &format!("INSERT OR REPLACE INTO {TABLE} (image_id, sparse) VALUES (?1, ?2)"),
                rusqlite::params![image_id, sparse as i64],
            )
            .map_err(|e| self.error(&format!("record the dense points of image {image_id}"), e))?;
        Ok(())
    }

    /// The sparse keypoint counts of the images that have dense points.
    pub fn sparse_counts(&self) -> Result<HashMap<ImageId, usize>> {
        if !self.has_table(TABLE)? {
            return Ok(HashMap::new());
        }
        let rows: Vec<(ImageId, i64)> = self
            .conn
            .prepare(&format!("SELECT image_id, sparse FROM {TABLE}"))
            .and_then(|mut s| s.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?.collect())
            .map_err(|e| self.error("read the dense point counts", e))?;
        Ok(rows.into_iter().map(|(id, n)| (id, n.max(0) as usize)).collect())
    }

    /// Forget the dense points of `image_id`, or of every image.
    pub(crate) fn delete_sparse_count(&self, image_id: Option<ImageId>) -> Result<()> {
        if !self.has_table(TABLE)? {
            return Ok(());
        }
        let done = match image_id {
            Some(id) => self.conn.execute(&format!("DELETE FROM {TABLE} WHERE image_id = ?1"), [id]),
            None => self.conn.execute(&format!("DELETE FROM {TABLE}"), []),
        };
        done.map(drop).map_err(|e| self.error("delete dense point counts", e))
    }
}
