//! `rdd-colmap match`: from a database of RDD features to COLMAP's
//! `matches` and `two_view_geometries`.
//!
//! The pipeline, in the order a pair goes through it:
//! - [`collection`]: the images with RDD features, their cameras (a SIFT
//!   database is refused);
//! - [`schedule`]: the pairs of the strategy ([`crate::pairs`]) not yet in
//!   the database, in an order that keeps the feature cache warm;
//! - [`cache`]: features loaded on demand within a memory budget;
//! - [`pair`]: dual-softmax matching ([`crate::matching`]) and COLMAP's
//!   geometric verification ([`crate::geometry`]);
//! - [`run`]: workers in parallel, one writer committing each pair's
//!   matches and geometry together ([`match_database`]);
//! - [`summary`]: the report of a run;
//! - [`error`]: the errors, [`MatchPipelineError`].
pub mod cache;
pub mod collection;
pub mod error;
pub mod pair;
pub mod run;
pub mod schedule;
pub mod summary;

pub use error::{MatchOption, MatchPipelineError};
pub use run::{match_database, MatchProgress};
pub use summary::{config_name, MatchSummary};

use std::path::PathBuf;

use crate::geometry::TwoViewGeometryOptions;
use crate::matching::{DualSoftmaxMatcher, SemiDenseOptions};
use crate::model::feature_model::MatchingDefaults;
use crate::pairs::PairStrategy;
use crate::sharding::Shard;

/// Default memory for cached image features: 2 GiB (about 250 images of
/// 8192 keypoints with 256-d descriptors).
pub const DEFAULT_CACHE_BUDGET_BYTES: usize = 2 << 30;

/// Everything a `match` run needs to know.
#[derive(Clone, Debug)]
pub struct MatchOptions {
    /// Which pairs to match.
    pub strategy: PairStrategy,
    /// The dual-softmax settings; what is not given comes from the model
    /// that made the database's features.
    pub matcher: MatcherSettings,
    /// COLMAP's verification options; `None` writes matches only.
    pub verification: Option<TwoViewGeometryOptions>,
    /// RDD*'s semi-dense matching of the images' dense points too; `None`: sparse keypoints only.
    pub semi_dense: Option<SemiDenseOptions>,
    /// Redo pairs the database already has.
    pub overwrite: bool,
    /// Bytes of image features the cache may hold.
    pub cache_budget_bytes: usize,
    /// Write the matches into this database (created with copies of the
    /// features database's cameras and images) and only read the features
    /// database, which many processes may then share.
    pub output: Option<PathBuf>,
    /// Match only this shard's share of the strategy's pairs (needs `output`).
    pub shard: Option<Shard>,
}

impl Default for MatchOptions {
    /// The reference matcher, COLMAP's verification (with the relative pose,
    /// which tells PLANAR from PANORAMIC and fills `qvec`/`tvec`), `auto` pairs.
    fn default() -> Self {
        MatchOptions {
            strategy: PairStrategy::default(),
            matcher: MatcherSettings::default(),
            verification: Some(TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() }),
            semi_dense: None,
            overwrite: false,
            cache_budget_bytes: DEFAULT_CACHE_BUDGET_BYTES,
            output: None,
            shard: None,
        }
    }
}

/// Dual-softmax settings given on the command line; `None`: the defaults
/// of the features' model ([`crate::model::feature_model::matching_defaults`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MatcherSettings {
    pub inv_temperature: Option<f32>,
    pub threshold: Option<f32>,
}

impl MatcherSettings {
    /// The matcher of these settings, `defaults` where they are silent.
    pub fn resolve(&self, defaults: MatchingDefaults) -> DualSoftmaxMatcher {
        DualSoftmaxMatcher {
            inv_temperature: self.inv_temperature.unwrap_or(defaults.inv_temperature),
            threshold: self.threshold.unwrap_or(defaults.threshold),
            ..Default::default()
        }
    }
}

impl MatchOptions {
    /// Checks the options before any work.
    pub fn check(&self) -> Result<(), MatchPipelineError> {
        if let Some(threshold) = self.matcher.threshold.filter(|t| !(0.0..=1.0).contains(t)) {
            return Err(MatchPipelineError::InvalidOption {
                option: MatchOption::Threshold,
                reason: format!("{threshold} is not a probability in [0, 1]"),
            });
        }
        if let Some(t) = self.matcher.inv_temperature.filter(|t| !(t.is_finite() && *t > 0.0)) {
            return Err(MatchPipelineError::InvalidOption {
                option: MatchOption::InvTemperature,
                reason: format!("{t} is not a positive number"),
            });
        }
        if self.shard.is_some() && self.output.is_none() {
            return Err(MatchPipelineError::InvalidOption {
                option: MatchOption::Shard,
                reason: "a shard writes its pairs into a database of its own: give it an output database".into(),
            });
        }
        if let Some(verification) = &self.verification {
            verification
                .check()
                .map_err(|e| MatchPipelineError::InvalidOption { option: MatchOption::Verification, reason: e.to_string() })?;
        }
        Ok(())
    }
}
