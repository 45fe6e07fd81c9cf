//! One shard of N: which share of a sorted list it takes, and how it is
//! named on the command line or found in a scheduler's environment.
use std::ops::Range;

use super::error::ShardError;

/// Shard `index` of `count` (0-based): the contiguous block of a sorted
/// list from `len * index / count` to `len * (index + 1) / count`. Every
/// item is in exactly one shard; a block depends only on the list and N,
/// and contiguous blocks keep neighbouring images (same folder, same
/// camera) together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    pub fn new(index: u32, count: u32) -> Result<Self, ShardError> {
        if count == 0 || index >= count {
            return Err(ShardError::BadSpec {
                given: format!("{index}/{count}"),
                reason: "the index K of K/N counts from 0 and must be below N (N >= 1)".into(),
            });
        }
        Ok(Shard { index, count })
    }

    /// The positions of this shard's items in a list of `len`.
    pub fn range(&self, len: usize) -> Range<usize> {
        let bound = |k: u32| (len as u128 * u128::from(k) / u128::from(self.count)) as usize;
        bound(self.index)..bound(self.index + 1)
    }

    /// This shard's items of `items`.
    pub fn select<T>(&self, mut items: Vec<T>) -> Vec<T> {
        let range = self.range(items.len());
        items.truncate(range.end);
        items.drain(..range.start);
        items
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// `--shard` as given: `K/N`, or `auto` / `auto/N` to take the index (and
/// the count, where the scheduler has it) from the job's environment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShardSpec {
    Fixed(Shard),
    FromScheduler { count: Option<u32> },
}

impl std::str::FromStr for ShardSpec {
    type Err = ShardError;

    fn from_str(text: &str) -> Result<Self, ShardError> {
        let bad = |reason: &str| ShardError::BadSpec { given: text.to_string(), reason: reason.to_string() };
        let number = |s: &str| s.trim().parse::<u32>().map_err(|_| bad("expected K/N (e.g. 0/4), auto or auto/N"));
        match text.trim().split_once('/') {
            None if text.trim() == "auto" => Ok(ShardSpec::FromScheduler { count: None }),
            None => Err(bad("expected K/N (e.g. 0/4), auto or auto/N")),
            Some((k, n)) if k.trim() == "auto" => Ok(ShardSpec::FromScheduler { count: Some(number(n)?) }),
            Some((k, n)) => Ok(ShardSpec::Fixed(Shard::new(number(k)?, number(n)?)?)),
        }
    }
}

impl ShardSpec {
    /// The shard, reading a scheduler's variables through `var` where asked:
    /// a Slurm job array (`SLURM_ARRAY_TASK_ID`, `_MIN`, `_STEP`, `_COUNT`,
    /// so that `--array=1-8` or `0-14:2` work), else a Kubernetes indexed
    /// Job (`JOB_COMPLETION_INDEX`, with the count given as `auto/N`).
    pub fn resolve(&self, var: impl Fn(&str) -> Option<String>) -> Result<Shard, ShardError> {
        let count = match *self {
            ShardSpec::Fixed(shard) => return Ok(shard),
            ShardSpec::FromScheduler { count } => count,
        };
        let number = |name: &str| -> Result<Option<u32>, ShardError> {
            var(name)
                .map(|v| v.trim().parse::<u32>().map_err(|_| ShardError::NoScheduler(format!("{name}={v} is not a number"))))
                .transpose()
        };
        let (index, scheduler_count) = if let Some(id) = number("SLURM_ARRAY_TASK_ID")? {
            let min = number("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = number("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
            let offset = id.checked_sub(min).filter(|o| o % step == 0).ok_or_else(|| {
                ShardError::NoScheduler(format!("SLURM_ARRAY_TASK_ID={id} is not on the array's grid (min {min}, step {step})"))
            })?;
            (offset / step, number("SLURM_ARRAY_TASK_COUNT")?)
        } else if let Some(index) = number("JOB_COMPLETION_INDEX")? {
            (index, None)
        } else {
            return Err(ShardError::NoScheduler(
                "neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor JOB_COMPLETION_INDEX (a Kubernetes indexed Job) is set".into(),
            ));
        };
        let count = match (count, scheduler_count) {
            (Some(given), Some(slurm)) if given != slurm => {
                return Err(ShardError::NoScheduler(format!("auto/{given} but the Slurm array has {slurm} tasks")))
            }
            (Some(n), _) | (None, Some(n)) => n,
            (None, None) => return Err(ShardError::NoScheduler("JOB_COMPLETION_INDEX has no count: give it as auto/N".into())),
        };
        Shard::new(index, count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| vars.iter().find(|(n, _)| *n == name).map(|(_, v)| v.to_string())
    }

    #[test]
    fn every_item_in_exactly_one_shard() {
        for len in [0, 1, 2, 5, 7, 100] {
            for count in [1, 2, 3, 8] {
                let mut seen = Vec::new();
                for index in 0..count {
                    seen.extend(Shard::new(index, count).unwrap().select((0..len).collect()));
                }
                assert_eq!(seen, (0..len).collect::<Vec<_>>(), "{len} items, {count} shards");
            }
        }
        assert_eq!(Shard::new(1, 3).unwrap().range(7), 2..4);
    }

    #[test]
    fn parses_and_resolves() {
        assert_eq!("2/5".parse::<ShardSpec>().unwrap(), ShardSpec::Fixed(Shard { index: 2, count: 5 }));
        assert!("5/5".parse::<ShardSpec>().is_err());
        assert!("x".parse::<ShardSpec>().is_err());
        let auto: ShardSpec = "auto".parse().unwrap();
        let slurm = [("SLURM_ARRAY_TASK_ID", "5"), ("SLURM_ARRAY_TASK_MIN", "1"), ("SLURM_ARRAY_TASK_COUNT", "8")];
        assert_eq!(auto.resolve(env(&slurm)).unwrap(), Shard { index: 4, count: 8 });
        let stepped = [("SLURM_ARRAY_TASK_ID", "4"), ("SLURM_ARRAY_TASK_STEP", "2"), ("SLURM_ARRAY_TASK_COUNT", "3")];
        assert_eq!(auto.resolve(env(&stepped)).unwrap(), Shard { index: 2, count: 3 });
        let k8s = [("JOB_COMPLETION_INDEX", "3")];
        assert!(auto.resolve(env(&k8s)).is_err(), "Kubernetes gives no count");
        assert_eq!("auto/4".parse::<ShardSpec>().unwrap().resolve(env(&k8s)).unwrap(), Shard { index: 3, count: 4 });
        assert!("auto/4".parse::<ShardSpec>().unwrap().resolve(env(&slurm)).is_err(), "count disagrees with Slurm's");
        assert!(auto.resolve(env(&[])).is_err());
    }
}
