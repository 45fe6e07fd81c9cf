//! The two generations of COLMAP's database schema.
//!
//! The DDL is the `sqlite_master` of a database made by the real COLMAP
//! (see `schema/*.sql`): a database we create is, table by table and index by
//! index, the one COLMAP would have created.
//!
//! - *Legacy* (COLMAP up to 3.11; Debian's COLMAP 3.8 writes it): cameras,
//!   images (with pose-prior columns), keypoints, descriptors, matches,
//!   two_view_geometries.
//! - *Modern* (COLMAP 3.12 and later, 4.x): adds rigs, rig_sensors, frames,
//!   frame_data and pose_priors, a `descriptors.type` column and
//!   `two_view_geometries.camera1/camera2`. COLMAP 4 reads (and migrates) a
//!   legacy database; COLMAP 3.8 cannot read a modern one.
use rusqlite::Connection;

/// Which COLMAP schema a database follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SchemaGeneration {
    /// COLMAP up to 3.11 (`colmap database_creator` of COLMAP 3.8).
    Legacy,
    /// COLMAP 3.12+ and 4.x (`pycolmap.Database.open` of pycolmap 4.2.1).
    Modern,
}

/// Tables every COLMAP database has, whatever its generation.
pub(crate) const CORE_TABLES: [&str; 6] = ["cameras", "images", "keypoints", "descriptors", "matches", "two_view_geometries"];

/// Tables only the modern generation has.
const RIG_TABLES: [&str; 3] = ["rigs", "frames", "frame_data"];

impl SchemaGeneration {
    /// The DDL the real COLMAP runs on a new database of this generation.
    pub fn ddl(self) -> &'static str {
        match self {
            SchemaGeneration::Legacy => include_str!("../../schema/legacy.sql"),
            SchemaGeneration::Modern => include_str!("../../schema/modern.sql"),
        }
    }

    /// `PRAGMA user_version` the real COLMAP leaves in a new database
    /// (`major * 1000000 + minor * 10000 + patch * 100 + dev`; COLMAP 3.8
    /// wrote 3800). COLMAP 4 gates its migrations on it.
    pub fn user_version(self) -> i32 {
        match self {
            SchemaGeneration::Legacy => 3800,
            SchemaGeneration::Modern => 4_020_100,
        }
    }

    /// The generation of an existing database, from its tables; `None` when
    /// the database holds no tables at all (a new file).
    pub(crate) fn detect(tables: &[String]) -> Option<Self> {
        if tables.is_empty() {
            None
        } else if RIG_TABLES.iter().all(|t| tables.iter().any(|have| have == t)) {
            Some(SchemaGeneration::Modern)
        } else {
            Some(SchemaGeneration::Legacy)
        }
    }

    /// Parse `legacy` / `modern` (the CLI's `--schema`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "legacy" => Some(SchemaGeneration::Legacy),
            "modern" => Some(SchemaGeneration::Modern),
            _ => None,
        }
    }
}

/// The names of the tables of an open database.
pub(crate) fn table_names(conn: &Connection) -> rusqlite::Result<Vec<String>> {
    let mut stmt = conn.prepare("SELECT name FROM sqlite_master WHERE type = 'table'")?;
    let names = stmt.query_map([], |row| row.get(0))?.collect();
    names
}

/// Whether `table` has a column named `column`.
pub(crate) fn has_column(conn: &Connection, table: &str, column: &str) -> rusqlite::Result<bool> {
    let mut stmt = conn.prepare(&format!("PRAGMA table_info({table})"))?;
    let names: Vec<String> = stmt.query_map([], |row| row.get(1))?.collect::<rusqlite::Result<_>>()?;
    Ok(names.iter().any(|n| n == column))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_generation_by_tables() {
        let legacy: Vec<String> = CORE_TABLES.iter().map(|s| s.to_string()).collect();
        let mut modern = legacy.clone();
        modern.extend(["rigs", "rig_sensors", "frames", "frame_data", "pose_priors"].map(String::from));
        assert_eq!(SchemaGeneration::detect(&[]), None);
        assert_eq!(SchemaGeneration::detect(&legacy), Some(SchemaGeneration::Legacy));
        assert_eq!(SchemaGeneration::detect(&modern), Some(SchemaGeneration::Modern));
    }

    #[test]
    fn ddl_creates_every_core_table() {
        for generation in [SchemaGeneration::Legacy, SchemaGeneration::Modern] {
            let conn = Connection::open_in_memory().unwrap();
            conn.execute_batch(generation.ddl()).unwrap();
            let tables = table_names(&conn).unwrap();
            for t in CORE_TABLES {
                assert!(tables.iter().any(|have| have == t), "{generation:?} lacks {t}");
            }
            assert_eq!(SchemaGeneration::detect(&tables), Some(generation));
            assert_eq!(has_column(&conn, "descriptors", "type").unwrap(), generation == SchemaGeneration::Modern);
        }
    }
}
