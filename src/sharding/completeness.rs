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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::SchemaGeneration;

    fn shard_db(dir: &Path, name: &str, role: ShardRole, index: u32, finished: bool) -> (std::path::PathBuf, Database) {
        let path = dir.join(name);
        let db = Database::open(&path, SchemaGeneration::Legacy).unwrap();
        db.write_shard_record(&ShardRecord { role, index, count: 3, job: "job".into(), finished }).unwrap();
        (path, db)
    }

    fn check(dbs: &[(std::path::PathBuf, Database)]) -> Result<(), ShardError> {
        check_complete(dbs.iter().map(|(p, d)| (p.as_path(), d)))
    }

    #[test]
    fn every_shard_once_and_finished() {
        let dir = tempfile::tempdir().unwrap();
        for role in [ShardRole::Extract, ShardRole::Match] {
            let mut dbs: Vec<_> = (0..3).map(|k| shard_db(dir.path(), &format!("{}_{k}.db", role.name()), role, k, true)).collect();
            check(&dbs).unwrap();
            let plain = dir.path().join(format!("plain_{}.db", role.name()));
            dbs.push((plain.clone(), Database::open(&plain, SchemaGeneration::Legacy).unwrap()));
            check(&dbs).unwrap();
            let err = check(&dbs[1..]).unwrap_err().to_string();
            assert!(err.contains(&format!("{} shard(s) 0/3", role.name())) && err.contains("missing"), "{err}");
            let again = shard_db(dir.path(), &format!("again_{}.db", role.name()), role, 0, true);
            let err = check(&[dbs.remove(0), again]).unwrap_err().to_string();
            assert!(err.contains("both hold"), "{err}");
            let killed = shard_db(dir.path(), &format!("killed_{}.db", role.name()), role, 1, false);
            let err = check(&[killed]).unwrap_err().to_string();
            assert!(err.contains("killed_") && err.contains("did not finish"), "{err}");
        }
    }
}
