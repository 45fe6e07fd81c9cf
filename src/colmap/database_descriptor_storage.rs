//! Which images' descriptors are stored as float16: `rdd_descriptor_storage`,
//! a table of our own (`image_id`, `storage`), written with the
//! descriptors. Images without a row are float32, as every database
//! written before the table existed. COLMAP ignores it.
use rusqlite::OptionalExtension;

use super::database::Database;
use super::database_features::DescriptorStorage;
use super::database_images::ImageId;
use super::error::Result;

const TABLE: &str = "rdd_descriptor_storage";

impl Database {
    /// Record how image `image_id`'s descriptors are stored (float32 leaves
    /// no row, and no table in a database that never held float16).
    pub(crate) fn write_descriptor_storage(&self, image_id: ImageId, storage: DescriptorStorage) -> Result<()> {
        if storage == DescriptorStorage::Float32 {
            return self.delete_descriptor_storage(Some(image_id));
        }
        self.conn
            .execute_batch(&format!("CREATE TABLE IF NOT EXISTS {TABLE} (image_id INTEGER PRIMARY KEY NOT NULL, storage TEXT NOT NULL)"))
            .map_err(|e| self.error("create the descriptor storage table", e))?;
        self.conn
            .execute(
                &format!("INSERT OR REPLACE INTO {TABLE} (image_id, storage) VALUES (?1, ?2)"),
                rusqlite::params![image_id, storage.name()],
            )
            .map_err(|e| self.error(&format!("record the descriptor storage of image {image_id}"), e))?;
        Ok(())
    }

    /// The storage recorded for image `image_id`; `None` without a record.
    pub(crate) fn descriptor_storage(&self, image_id: ImageId) -> Result<Option<DescriptorStorage>> {
        if self.descriptor_storage_table()?.is_none() {
            return Ok(None);
        }
        let name: Option<String> = self
            .conn
            .query_row(&format!("SELECT storage FROM {TABLE} WHERE image_id = ?1"), [image_id], |r| r.get(0))
            .optional()
            .map_err(|e| self.error(&format!("read the descriptor storage of image {image_id}"), e))?;
        name.map(|n| {
            DescriptorStorage::from_name(&n)
                .ok_or_else(|| self.bad_row(format!("descriptor storage of image {image_id}"), format!("`{n}` is neither f32 nor f16")))
        })
        .transpose()
    }

    /// The table's name where the database has it.
    pub(crate) fn descriptor_storage_table(&self) -> Result<Option<&'static str>> {
        Ok(self.has_table(TABLE)?.then_some(TABLE))
    }

    /// Forget the storage of image `image_id`, or of every image with `None`.
    pub(crate) fn delete_descriptor_storage(&self, image_id: Option<ImageId>) -> Result<()> {
        if self.descriptor_storage_table()?.is_none() {
            return Ok(());
        }
        let removed = match image_id {
            Some(id) => self.conn.execute(&format!("DELETE FROM {TABLE} WHERE image_id = ?1"), [id]),
            None => self.conn.execute(&format!("DELETE FROM {TABLE}"), []),
        };
        removed.map(drop).map_err(|e| self.error("delete descriptor storage records", e))
    }
}

#[cfg(test)]
mod tests {
    use crate::colmap::{Camera, CameraModel, CameraRef, Database, DescriptorFormat, DescriptorStorage, Descriptors, SchemaGeneration};

    fn descriptors(dim: usize, rows: usize) -> Descriptors {
        let data = (0..dim * rows).map(|i| ((i * 37 % 101) as f32 - 50.0) / 97.0).collect();
        Descriptors::new(dim, data).unwrap()
    }

    #[test]
    fn float16_rows_are_half_the_bytes_and_read_back_as_stored() {
        for schema in [SchemaGeneration::Legacy, SchemaGeneration::Modern] {
            let dir = tempfile::tempdir().unwrap();
            let db = Database::open(dir.path().join("db.db"), schema).unwrap();
            let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 100.0, 80, 60);
            let full = descriptors(128, 3);
            let half = full.clone().stored_as(DescriptorStorage::Float16).unwrap();
            assert_ne!(half.as_slice(), full.as_slice(), "rounded to float16");
            let (_, id) = db.add_image_with_features("a.png", CameraRef::New(&camera), &[[1.0, 2.0]; 3], &half, "m").unwrap();
            let (rows, cols): (i64, i64) =
                db.conn.query_row("SELECT rows, cols FROM descriptors", [], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
            assert_eq!((rows, cols), (3, 256), "{schema:?}");
            assert_eq!(db.descriptors(id).unwrap().unwrap(), half, "bit for bit what was written");
            assert_eq!(db.descriptor_formats().unwrap(), [DescriptorFormat::Float16 { dim: 128 }]);
            // Rewritten as float32, the record goes and the row is 4 bytes a value again.
            db.write_descriptors(id, &full).unwrap();
            assert_eq!(db.descriptors(id).unwrap().unwrap(), full);
            assert_eq!(db.descriptor_formats().unwrap(), [DescriptorFormat::Float32 { dim: 128 }]);
        }
    }

    #[test]
    fn float16_of_64_dimensions_would_look_like_sift() {
        let err = descriptors(64, 1).stored_as(DescriptorStorage::Float16).unwrap_err();
        assert!(err.to_string().contains("128 bytes a row"), "{err}");
        assert!(Descriptors::new(32, vec![0.5; 32]).is_err(), "nor 32-d float32");
    }
}
