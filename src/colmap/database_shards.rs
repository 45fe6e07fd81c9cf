//! Which share of a larger job a database holds: `rdd_shards`, a table of
//! our own with one row per role (`extract`, `match`): the shard's index
//! and count, the fingerprint of the whole job (the sorted image names, or
//! the features database and its pair list) and whether the run finished.
//! COLMAP ignores it; `merge` reads it to refuse a missing shard, an
//! unfinished (killed) one, or shards of two different jobs.
use rusqlite::OptionalExtension;

use super::database::Database;
use super::error::Result;

const TABLE: &str = "rdd_shards";

/// What a sharded run computed a share of.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ShardRole {
    Extract,
    Match,
}

impl ShardRole {
    pub fn name(self) -> &'static str {
        match self {
            ShardRole::Extract => "extract",
            ShardRole::Match => "match",
        }
    }
}

/// One database's share of a sharded job.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShardRecord {
    pub role: ShardRole,
    /// 0-based index of the shard, below `count`.
    pub index: u32,
    pub count: u32,
    /// Fingerprint of the whole job, the same in every shard of it.
    pub job: String,
    /// The run went through all of its share (false while it runs, and
    /// after a kill).
    pub finished: bool,
}

impl Database {
    /// Record (or update) this database's share of a job.
    pub fn write_shard_record(&self, record: &ShardRecord) -> Result<()> {
        self.conn
            .execute_batch(&format!(
                "CREATE TABLE IF NOT EXISTS {TABLE} (role TEXT PRIMARY KEY NOT NULL, shard INTEGER NOT NULL, \
                 count INTEGER NOT NULL, job TEXT NOT NULL, finished INTEGER NOT NULL)"
            ))
            .map_err(|e| self.error("create the shard table", e))?;
        self.conn
            .execute(
                &format!("INSERT OR REPLACE INTO {TABLE} (role, shard, count, job, finished) VALUES (?1, ?2, ?3, ?4, ?5)"),
                rusqlite::params![record.role.name(), record.index, record.count, record.job, record.finished],
            )
            .map_err(|e| self.error("record the shard", e))?;
        Ok(())
    }

    /// This database's share of a `role` job, if it is a shard of one.
    pub fn shard_record(&self, role: ShardRole) -> Result<Option<ShardRecord>> {
        if !self.has_table(TABLE)? {
            return Ok(None);
        }
        self.conn
            .query_row(&format!("SELECT shard, count, job, finished FROM {TABLE} WHERE role = ?1"), [role.name()], |r| {
                Ok(ShardRecord { role, index: r.get(0)?, count: r.get(1)?, job: r.get(2)?, finished: r.get(3)? })
            })
            .optional()
            .map_err(|e| self.error("read the shard record", e))
    }
}
