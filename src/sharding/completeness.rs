//! Whether a set of databases holds whole jobs: for every sharded job among
//! them, each of its N shards exactly once, each finished. A missing or
//! killed shard would otherwise merge into a database that silently lacks
//! images or pairs.
use std::collections::BTreeMap;
use std::path::Path;

use super::error::ShardError;
use crate::colmap::{Database, ShardRecord, ShardRole};

/// Checks the shard records of `inputs` (databases without one are whole
/// on their own).
pub fn check_complete<'a>(inputs: impl IntoIterator<Item = (&'a Path, &'a Database)>) -> Result<(), ShardError> {
    let mut jobs: BTreeMap<JobKey, Vec<(&Path, ShardRecord)>> = BTreeMap::new();
    for (path, db) in inputs {
        for role in [ShardRole::Extract, ShardRole::Match] {
            if let Some(record) = db.shard_record(role)? {
                if !record.finished {
                    return Err(ShardError::Incomplete(format!(
                        "{} holds {} shard {}/{}, whose run did not finish (killed?): run that shard again",
                        path.display(),
                        role.name(),
                        record.index,
                        record.count
                    )));
                }
                jobs.entry((role, record.job.clone(), record.count)).or_default().push((path, record));
            }
        }
    }
    jobs.iter().try_for_each(|((role, job, count), shards)| check_job(*role, job, *count, shards))
}

/// A sharded job: its role, fingerprint and shard count.
type JobKey = (ShardRole, String, u32);

fn check_job(role: ShardRole, job: &str, count: u32, shards: &[(&Path, ShardRecord)]) -> Result<(), ShardError> {
    let mut by_index: BTreeMap<u32, &Path> = BTreeMap::new();
    for (path, record) in shards {
        if let Some(other) = by_index.insert(record.index, path) {
            return Err(ShardError::Incomplete(format!(
                "{} and {} both hold {} shard {}/{count} of job {job}",
                other.display(),
                path.display(),
                role.name(),
                record.index
            )));
        }
    }
    let missing: Vec<String> = (0..count).filter(|k| !by_index.contains_key(k)).map(|k| format!("{k}/{count}")).collect();
    if missing.is_empty() {
        return Ok(());
    }
    let have: Vec<String> = by_index.iter().map(|(k, p)| format!("{} ({k}/{count})", p.display())).collect();
    Err(ShardError::Incomplete(format!("{} shard(s) {} of job {job} missing; given: {}", role.name(), missing.join(", "), have.join(", "))))
}
