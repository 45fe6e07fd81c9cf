//! What a `match` run did, for the closing report.
use std::collections::BTreeMap;
use std::fmt;

use crate::geometry::TwoViewConfig;

use super::pair::PairResult;

/// Counts and means of one run.
#[derive(Clone, Debug, Default)]
pub struct MatchSummary {
    /// Images with features that took part.
    pub images: usize,
    /// Images without keypoints or descriptors, left out.
    pub images_without_features: usize,
    /// The pair strategy, `auto` resolved.
    pub strategy: String,
    /// Pairs the strategy selected.
    pub pairs_selected: usize,
    /// Selected pairs already in the database, not redone.
    pub pairs_already_done: usize,
    /// Pairs matched (and written) by this run.
    pub pairs_matched: usize,
    /// Matched pairs whose verification found a model (neither degenerate
    /// nor undefined).
    pub pairs_verified: usize,
    /// Whether the run verified at all (`--no-verify` not given).
    pub verification: bool,
    /// Sum of the matches of the matched pairs.
    pub total_matches: u64,
    /// Sum of the inliers of the verified pairs.
    pub total_inliers: u64,
    /// Matched pairs by COLMAP configuration id.
    pub configs: BTreeMap<i32, usize>,
    /// The model recorded for the features (`None`: not recorded).
    pub feature_model: Option<String>,
    /// The dual-softmax settings the run matched with.
    pub min_confidence: f32,
    pub inv_temperature: f32,
    /// Images read from the database into the feature cache.
    pub feature_loads: usize,
    /// Wall time of the run.
    pub seconds: f64,
}

impl MatchSummary {
    /// Counts one written pair.
    pub fn record(&mut self, pair: &PairResult) {
        self.pairs_matched += 1;
        self.total_matches += pair.matches.len() as u64;
        if let Some(geometry) = &pair.geometry {
            *self.configs.entry(geometry.config.code()).or_default() += 1;
            if !matches!(geometry.config, TwoViewConfig::Degenerate | TwoViewConfig::Undefined) {
                self.pairs_verified += 1;
                self.total_inliers += geometry.inlier_matches.len() as u64;
            }
        }
    }

    /// Mean matches of a matched pair.
    pub fn mean_matches(&self) -> f64 {
        self.total_matches as f64 / self.pairs_matched.max(1) as f64
    }

    /// Mean inliers of a verified pair.
    pub fn mean_inliers(&self) -> f64 {
        self.total_inliers as f64 / self.pairs_verified.max(1) as f64
    }

    /// Matched pairs a second.
    pub fn pairs_per_second(&self) -> f64 {
        self.pairs_matched as f64 / self.seconds.max(1e-9)
    }
}

/// COLMAP's name of a configuration (`TwoViewGeometry::ConfigurationType`).
pub fn config_name(config: TwoViewConfig) -> &'static str {
    match config {
        TwoViewConfig::Undefined => "UNDEFINED",
        TwoViewConfig::Degenerate => "DEGENERATE",
        TwoViewConfig::Calibrated => "CALIBRATED",
        TwoViewConfig::Uncalibrated => "UNCALIBRATED",
        TwoViewConfig::Planar => "PLANAR",
        TwoViewConfig::Panoramic => "PANORAMIC",
        TwoViewConfig::PlanarOrPanoramic => "PLANAR_OR_PANORAMIC",
        TwoViewConfig::Watermark => "WATERMARK",
        TwoViewConfig::Multiple => "MULTIPLE",
        TwoViewConfig::CalibratedRig => "CALIBRATED_RIG",
    }
}

impl fmt::Display for MatchSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "images:          {} ({} without features, left out)", self.images, self.images_without_features)?;
        writeln!(
            f,
            "pairs:           {} selected ({}), {} already in the database, {} matched",
            self.pairs_selected, self.strategy, self.pairs_already_done, self.pairs_matched
        )?;
        let model = self.feature_model.as_ref().map_or_else(|| "model not recorded".to_string(), |m| format!("features of {m}"));
        writeln!(f, "dual-softmax:    min confidence {}, inverse temperature {} ({model})", self.min_confidence, self.inv_temperature)?;
        writeln!(f, "mean matches:    {:.1} a matched pair", self.mean_matches())?;
        if self.verification {
            writeln!(f, "verified:        {} of {} matched pairs", self.pairs_verified, self.pairs_matched)?;
            writeln!(f, "mean inliers:    {:.1} a verified pair", self.mean_inliers())?;
            let histogram: Vec<String> = self
                .configs
                .iter()
                .filter_map(|(&id, count)| TwoViewConfig::from_code(id).map(|c| format!("{} {count}", config_name(c))))
                .collect();
            writeln!(f, "configurations:  {}", if histogram.is_empty() { "-".to_string() } else { histogram.join(", ") })?;
        } else {
            writeln!(f, "verified:        not verified (matches only)")?;
        }
        writeln!(f, "feature reads:   {} (images loaded into the bounded cache)", self.feature_loads)?;
        write!(f, "time:            {:.2} s ({:.1} pairs/s)", self.seconds, self.pairs_per_second())
    }
}
