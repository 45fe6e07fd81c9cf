//! `--shard auto[/N]` resolved against the scheduler's environment, the one
//! place the process environment is read for it; the library's reasons
//! come back under the flag's spelling.
use anyhow::anyhow;
use rdd_colmap::sharding::{Shard, ShardError, ShardSpec};

pub fn resolve(spec: ShardSpec) -> anyhow::Result<Shard> {
    spec.resolve(|name| std::env::var(name).ok()).map_err(|e| match (e, spec) {
        (ShardError::NoScheduler(reason), ShardSpec::FromScheduler { count: None }) => anyhow!("--shard auto: {reason}"),
        (ShardError::NoScheduler(reason), ShardSpec::FromScheduler { count: Some(n) }) => anyhow!("--shard auto/{n}: {reason}"),
        (other, _) => other.into(),
    })
}
