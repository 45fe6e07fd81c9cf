//! Which network made each image's features: `rdd_feature_models`, a table
//! of our own (`image_id`, `model`), written in the transaction of the
//! image's keypoints and descriptors. COLMAP reads only its own tables, so
//! both generations of its tools ignore it; `match` reads it to choose the
//! dual-softmax settings measured best for that model, and `extract`
//! refuses to mix the descriptors of two models, which do not compare.
use rusqlite::OptionalExtension;

use super::database::Database;
use super::database_images::ImageId;
use super::error::Result;

const TABLE: &str = "rdd_feature_models";

impl Database {
    /// Record that `model` made the features of image `image_id`.
    pub(crate) fn write_feature_model(&self, image_id: ImageId, model: &str) -> Result<()> {
        self.conn
            .execute_batch(&format!("CREATE TABLE IF NOT EXISTS {TABLE} (image_id INTEGER PRIMARY KEY NOT NULL, model TEXT NOT NULL)"))
            .map_err(|e| self.error("create the feature model table", e))?;
        self.conn
            .execute(&format!("INSERT OR REPLACE INTO {TABLE} (image_id, model) VALUES (?1, ?2)"), rusqlite::params![image_id, model])
            .map_err(|e| self.error(&format!("record the feature model of image {image_id}"), e))?;
        Ok(())
    }

    /// The distinct models recorded for the images that have features,
    /// sorted; empty for a database written before the table existed or by
    /// another tool.
    pub fn feature_models(&self) -> Result<Vec<String>> {
        if !self.has_feature_model_table()? {
            return Ok(Vec::new());
        }
        let sql = format!("SELECT DISTINCT m.model FROM {TABLE} m JOIN descriptors d ON d.image_id = m.image_id ORDER BY m.model");
        self.conn
            .prepare(&sql)
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| self.error("read the feature models", e))
    }

    /// The model recorded for image `image_id`, if any.
    pub fn feature_model_of(&self, image_id: ImageId) -> Result<Option<String>> {
        if !self.has_feature_model_table()? {
            return Ok(None);
        }
        self.conn
            .query_row(&format!("SELECT model FROM {TABLE} WHERE image_id = ?1"), [image_id], |r| r.get(0))
            .optional()
            .map_err(|e| self.error(&format!("read the feature model of image {image_id}"), e))
    }

    /// Forget the model of image `image_id`, or of every image with `None`
    /// (their features are being removed).
    pub(crate) fn delete_feature_model(&self, image_id: Option<ImageId>) -> Result<()> {
        if !self.has_feature_model_table()? {
            return Ok(());
        }
        let removed = match image_id {
            Some(id) => self.conn.execute(&format!("DELETE FROM {TABLE} WHERE image_id = ?1"), [id]),
            None => self.conn.execute(&format!("DELETE FROM {TABLE}"), []),
        };
        removed.map(drop).map_err(|e| self.error("delete feature models", e))
    }

    fn has_feature_model_table(&self) -> Result<bool> {
        self.has_table(TABLE)
    }
}
