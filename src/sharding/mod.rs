//! Work split over many machines: a deterministic share of the images
//! ([`Shard`]) for `extract`, of the pairs for `match`, and [`merge`] of
//! the shards' databases into one, equal to what one unsharded run writes.
//!
//! - [`shard`]: `K/N` and the scheduler's environment (Slurm job arrays,
//!   Kubernetes indexed Jobs);
//! - [`fingerprint`]: the identity of a whole job, recorded in each shard;
//! - [`merge`]: shard databases into one;
//! - [`error`]: the errors, [`ShardError`].
pub mod completeness;
pub mod error;
pub mod fingerprint;
pub mod merge;
mod merge_cameras;
pub mod shard;

pub use error::ShardError;
pub use merge::{merge_databases, MergeProgress, MergeSummary};
pub use shard::{Shard, ShardSpec};
