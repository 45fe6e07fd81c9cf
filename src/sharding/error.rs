//! Errors of sharding and merging.
use std::path::PathBuf;

use crate::colmap::ColmapError;

#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    /// A shard that is neither `K/N` nor `auto[/N]`.
    #[error("shard {given}: {reason}")]
    BadSpec { given: String, reason: String },
    /// `auto` outside a scheduler's job (or with a count that disagrees
    /// with it).
    #[error("no shard from the scheduler: {0}")]
    NoScheduler(String),
    #[error(transparent)]
    Database(#[from] ColmapError),
    /// A set of shards that does not make a whole job.
    #[error("cannot merge: {0}")]
    Incomplete(String),
    /// One image name with different features in two inputs.
    #[error("cannot merge: image {name} has different features in {first} and {second}")]
    Conflict { name: String, first: PathBuf, second: PathBuf },
    /// Inputs that disagree on something that must be the same in all of them.
    #[error("cannot merge: {0}")]
    Mismatch(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}
