//! A COLMAP database: opening, creating, transactions.
//!
//! [`Database::open`] opens an existing database in whatever schema
//! generation it has, or creates a new one with the exact DDL of the real
//! COLMAP ([`SchemaGeneration`]). Table access lives next door:
//! `database_images.rs` (cameras, rigs, images, frames),
//! `database_features.rs` (keypoints, descriptors) and
//! `database_matches.rs` (matches, two-view geometries).
//!
//! # Consistency and crash safety
//!
//! The database runs in WAL mode (as COLMAP itself leaves it) with
//! `synchronous = NORMAL`: each committed transaction survives a `kill -9`
//! of the writer, a kill mid-transaction rolls it back on the next open, and
//! `PRAGMA integrity_check` passes either way. (COLMAP uses
//! `synchronous = OFF`, which is as safe against a killed process but not
//! against a power cut.) Writers take the lock up front (`BEGIN IMMEDIATE`)
//! and wait up to [`BUSY_TIMEOUT`] for another process before failing with
//! [`ColmapError::Locked`].
//!
//! Group the rows that belong together in one [`DatabaseTransaction`] (see
//! [`Database::add_image_with_features`] and [`Database::write_pair`], which
//! do it for the two common cases): a database then never holds half an
//! image or half a pair.
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, ErrorCode, OpenFlags};

use super::error::{ColmapError, Result};
use super::schema::{self, SchemaGeneration, CORE_TABLES};

/// How long a writer waits for another process's lock before giving up.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// An open COLMAP database.
pub struct Database {
    pub(crate) conn: Connection,
    path: PathBuf,
    schema: SchemaGeneration,
    /// Modern databases written by COLMAP 3.12/3.13 lack `descriptors.type`.
    pub(crate) descriptors_have_type: bool,
    /// Very old databases lack `two_view_geometries.qvec/tvec`.
    pub(crate) geometries_have_pose: bool,
    /// Nesting depth of open [`DatabaseTransaction`]s.
    transaction_depth: Cell<u32>,
}

impl Database {
    /// Open the COLMAP database at `path`, creating the file and, in an empty
    /// database, the tables of `create_schema`. An existing database keeps
    /// its own generation. Errors: a file that is not SQLite
    /// ([`ColmapError::NotSqlite`]), an SQLite file without COLMAP's tables
    /// ([`ColmapError::NotColmap`]), a database locked by another process
    /// for longer than [`BUSY_TIMEOUT`] ([`ColmapError::Locked`]).
    pub fn open(path: impl AsRef<Path>, create_schema: SchemaGeneration) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_CREATE | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(&path, flags).map_err(|e| classify(&path, "open", e))?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(|e| classify(&path, "set busy timeout", e))?;
        // The first read of the file: this is where a non-SQLite file fails.
        // A foreign SQLite file is refused before we touch its journal mode.
        let tables = schema::table_names(&conn).map_err(|e| classify(&path, "read sqlite_master", e))?;
        check_colmap_tables(&path, &tables)?;
        let mode: String =
            conn.query_row("PRAGMA journal_mode = WAL", [], |r| r.get(0)).map_err(|e| classify(&path, "set WAL journal mode", e))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(ColmapError::Invalid {
                what: format!("database {}", path.display()),
                reason: format!("SQLite refused WAL journaling (mode stays {mode}); is it on a network file system?"),
            });
        }
        conn.execute_batch("PRAGMA synchronous = NORMAL; PRAGMA foreign_keys = ON; PRAGMA temp_store = MEMORY;")
            .map_err(|e| classify(&path, "set pragmas", e))?;
        let mut db = Database::on(conn, path, create_schema);
        db.schema = db.create_or_detect(create_schema)?;
        db.read_column_flags()?;
        Ok(db)
    }

    /// Open an existing COLMAP database for reading only: nothing is created,
    /// no journal mode is set and no lock is taken on a database that no
    /// writer has open (no `-wal` file beside it), so that many processes on
    /// a shared file system can read one file at once.
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if !path.is_file() {
            let source = std::io::Error::new(std::io::ErrorKind::NotFound, "no such database file");
            return Err(ColmapError::Io { path, source });
        }
        let conn = open_reader(&path)?;
        let tables = schema::table_names(&conn).map_err(|e| classify(&path, "read sqlite_master", e))?;
        check_colmap_tables(&path, &tables)?;
        let schema = SchemaGeneration::detect(&tables)
            .ok_or_else(|| ColmapError::NotColmap { path: path.clone(), reason: "it holds no tables".into() })?;
        let mut db = Database::on(conn, path, schema);
        db.read_column_flags()?;
        Ok(db)
    }

    /// A database on `conn` before its column flags are read.
    fn on(conn: Connection, path: PathBuf, schema: SchemaGeneration) -> Self {
        Database { conn, path, schema, descriptors_have_type: false, geometries_have_pose: false, transaction_depth: Cell::new(0) }
    }

    /// Create the tables in an empty database, or find the generation of an
    /// existing one. Done under the write lock, so two processes opening a
    /// new file at once do not both create tables.
    fn create_or_detect(&self, create_schema: SchemaGeneration) -> Result<SchemaGeneration> {
        let tx = self.begin()?;
        let tables = schema::table_names(&self.conn).map_err(|e| self.error("read sqlite_master", e))?;
        let generation = match SchemaGeneration::detect(&tables) {
            Some(generation) => {
                check_colmap_tables(&self.path, &tables)?;
                generation
            }
            None => {
                self.conn.execute_batch(create_schema.ddl()).map_err(|e| self.error("create COLMAP tables", e))?;
                self.conn
                    .execute_batch(&format!("PRAGMA user_version = {}", create_schema.user_version()))
                    .map_err(|e| self.error("set user_version", e))?;
                create_schema
            }
        };
        tx.commit()?;
        Ok(generation)
    }

    fn read_column_flags(&mut self) -> Result<()> {
        let has =
            |table: &str, column: &str| schema::has_column(&self.conn, table, column).map_err(|e| self.error("read table columns", e));
        let flags = (has("descriptors", "type")?, has("two_view_geometries", "qvec")?);
        (self.descriptors_have_type, self.geometries_have_pose) = flags;
        Ok(())
    }

    /// The file this database lives in.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The schema generation of this database.
    pub fn schema(&self) -> SchemaGeneration {
        self.schema
    }

    /// Start a transaction (or, inside one, a nested savepoint). Everything
    /// written through the database until [`DatabaseTransaction::commit`] is
    /// committed at once; dropping the guard without committing rolls back.
    pub fn begin(&self) -> Result<DatabaseTransaction<'_>> {
        let depth = self.transaction_depth.get();
        let sql = if depth == 0 { "BEGIN IMMEDIATE".to_string() } else { format!("SAVEPOINT nested_{depth}") };
        self.conn.execute_batch(&sql).map_err(|e| self.error("begin transaction", e))?;
        self.transaction_depth.set(depth + 1);
        Ok(DatabaseTransaction { db: self, depth, finished: false })
    }

    /// Close the database leaving one self-contained file: its log folded
    /// in and the journal mode back to SQLite's default, so that the file can
    /// be moved or copied alone (a database that is renamed into place).
    pub fn close_self_contained(self) -> Result<()> {
        let mode: String =
            self.conn.query_row("PRAGMA journal_mode = DELETE", [], |r| r.get(0)).map_err(|e| self.error("leave WAL journaling", e))?;
        if !mode.eq_ignore_ascii_case("delete") {
            return Err(self.bad_row("journal mode", format!("SQLite kept journal mode {mode}: another connection is open")));
        }
        Ok(())
    }

    /// `PRAGMA integrity_check`: `Ok(())` when SQLite finds the file sound.
    pub fn check_integrity(&self) -> Result<()> {
        let report: Vec<String> = self
            .conn
            .prepare("PRAGMA integrity_check")
            .and_then(|mut s| s.query_map([], |r| r.get(0))?.collect())
            .map_err(|e| self.error("integrity check", e))?;
        if report == ["ok"] {
            Ok(())
        } else {
            Err(ColmapError::BadRow { path: self.path.clone(), what: "integrity check".into(), reason: report.join("; ") })
        }
    }

    /// Wrap an SQLite error with this database's path and what we were doing.
    pub(crate) fn error(&self, context: &str, e: rusqlite::Error) -> ColmapError {
        classify(&self.path, context, e)
    }

    /// An error for a row whose content COLMAP would not have written.
    pub(crate) fn bad_row(&self, what: impl Into<String>, reason: impl Into<String>) -> ColmapError {
        ColmapError::BadRow { path: self.path.clone(), what: what.into(), reason: reason.into() }
    }

    /// Whether the database has a table called `name` (our own tables are
    /// created on first write).
    pub(crate) fn has_table(&self, name: &str) -> Result<bool> {
        self.conn
            .query_row("SELECT EXISTS(SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?1)", [name], |r| r.get(0))
            .map_err(|e| self.error(&format!("look up table {name}"), e))
    }

    /// Count the rows of `table` (one of COLMAP's).
    /// Whether `table` has any row (without counting them all).
    pub(crate) fn has_rows(&self, table: &str) -> Result<bool> {
        self.conn
            .query_row(&format!("SELECT EXISTS(SELECT 1 FROM {table})"), [], |r| r.get(0))
            .map_err(|e| self.error(&format!("look into {table}"), e))
    }

    pub(crate) fn count(&self, table: &str) -> Result<usize> {
        let n: i64 = self
            .conn
            .query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get(0))
            .map_err(|e| self.error(&format!("count {table}"), e))?;
        Ok(n as usize)
    }
}

/// A read-only connection: `immutable` (no locks, no `-shm`) when no writer
/// left a write-ahead log, since SQLite would then ignore the log; else an
/// ordinary read-only connection that reads through it.
fn open_reader(path: &Path) -> Result<Connection> {
    let wal = PathBuf::from(format!("{}-wal", path.display()));
    let has_log = std::fs::metadata(&wal).is_ok_and(|m| m.len() > 0);
    let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX | OpenFlags::SQLITE_OPEN_URI;
    let conn = if has_log {
        Connection::open_with_flags(path, flags - OpenFlags::SQLITE_OPEN_URI)
    } else {
        let uri = format!("file:{}?immutable=1", uri_path(path));
        Connection::open_with_flags(uri, flags)
    };
    let conn = conn.map_err(|e| classify(path, "open read-only", e))?;
    conn.busy_timeout(BUSY_TIMEOUT).map_err(|e| classify(path, "set busy timeout", e))?;
    Ok(conn)
}

/// `path` as the path part of an SQLite `file:` URI (`%`, `?` and `#` escaped).
fn uri_path(path: &Path) -> String {
    path.to_string_lossy().replace('%', "%25").replace('?', "%3f").replace('#', "%23")
}

/// A database with tables must have all of COLMAP's core tables.
fn check_colmap_tables(path: &Path, tables: &[String]) -> Result<()> {
    let missing: Vec<&str> = CORE_TABLES.into_iter().filter(|t| !tables.iter().any(|have| have == t)).collect();
    if tables.is_empty() || missing.is_empty() {
        Ok(())
    } else {
        Err(ColmapError::NotColmap { path: path.to_path_buf(), reason: format!("missing tables {}", missing.join(", ")) })
    }
}

/// Map SQLite's error codes to the errors a user can act on.
fn classify(path: &Path, context: &str, e: rusqlite::Error) -> ColmapError {
    match e.sqlite_error_code() {
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked) => {
            ColmapError::Locked { path: path.to_path_buf(), waited_s: BUSY_TIMEOUT.as_secs() }
        }
        Some(ErrorCode::NotADatabase) => ColmapError::NotSqlite { path: path.to_path_buf() },
        _ => ColmapError::Sqlite { path: path.to_path_buf(), context: context.to_string(), source: e },
    }
}

/// An open transaction; dereferences to the [`Database`] so that every
/// method can be called inside it. Rolled back when dropped uncommitted
/// (a `kill -9` has the same effect: SQLite discards it on the next open).
pub struct DatabaseTransaction<'db> {
    db: &'db Database,
    depth: u32,
    finished: bool,
}

impl DatabaseTransaction<'_> {
    /// Make everything written since [`Database::begin`] durable at once
    /// (for a nested transaction: part of the enclosing one).
    pub fn commit(mut self) -> Result<()> {
        let sql = if self.depth == 0 { "COMMIT".to_string() } else { format!("RELEASE nested_{}", self.depth) };
        self.db.conn.execute_batch(&sql).map_err(|e| self.db.error("commit", e))?;
        self.finish();
        Ok(())
    }

    fn finish(&mut self) {
        self.finished = true;
        self.db.transaction_depth.set(self.depth);
    }
}

impl std::ops::Deref for DatabaseTransaction<'_> {
    type Target = Database;
    fn deref(&self) -> &Database {
        self.db
    }
}

impl Drop for DatabaseTransaction<'_> {
    fn drop(&mut self) {
        if self.finished {
            return;
        }
        let sql = if self.depth == 0 { "ROLLBACK".to_string() } else { format!("ROLLBACK TO nested_{0}; RELEASE nested_{0}", self.depth) };
        // Nothing to report to: a failed rollback leaves SQLite to discard
        // the transaction when the connection closes.
        let _ = self.db.conn.execute_batch(&sql);
        self.finish();
    }
}
