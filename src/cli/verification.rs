//! `match`'s geometric verification options: COLMAP's two-view geometry
//! options with its defaults, under our names and under COLMAP's own
//! spellings (3.8's `SiftMatching.*`, 4.x's `TwoViewGeometry.*`), so that a
//! COLMAP command line carries over.
use rdd_colmap::geometry::TwoViewGeometryOptions;

#[derive(clap::Args)]
pub struct VerificationArgs {
    /// Largest error of an inlier, pixels [COLMAP's default: 4].
    #[arg(long, value_name = "PX", visible_aliases = ["SiftMatching.max_error", "TwoViewGeometry.max_error"])]
    max_error: Option<f64>,
    /// Fewest inliers of a verified pair [15].
    #[arg(long, value_name = "N", visible_aliases = ["SiftMatching.min_num_inliers", "TwoViewGeometry.min_num_inliers"])]
    min_num_inliers: Option<usize>,
    /// RANSAC's confidence that an outlier-free sample was drawn [0.999].
    #[arg(long, value_name = "P", visible_aliases = ["SiftMatching.confidence", "TwoViewGeometry.confidence"])]
    confidence: Option<f64>,
    /// Most RANSAC trials [10000].
    #[arg(long, value_name = "N", visible_aliases = ["SiftMatching.max_num_trials", "TwoViewGeometry.max_num_trials"])]
    max_num_trials: Option<usize>,
    /// A priori smallest inlier ratio, which bounds the trials [0.25].
    #[arg(long, value_name = "R", visible_aliases = ["SiftMatching.min_inlier_ratio", "TwoViewGeometry.min_inlier_ratio"])]
    min_inlier_ratio: Option<f64>,
    /// Fit further models to the matches the first leaves (1/0, true/false) [0].
    #[arg(long, value_name = "BOOL", num_args = 0..=1, default_missing_value = "1", value_parser = parse_bool,
          visible_aliases = ["SiftMatching.multiple_models", "TwoViewGeometry.multiple_models"])]
    multiple_models: Option<bool>,
}

/// COLMAP's booleans (boost's): 1/0, true/false, yes/no, on/off.
pub fn parse_bool(value: &str) -> Result<bool, String> {
    match value.to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "0" | "false" | "no" | "off" => Ok(false),
        _ => Err(format!("`{value}` is not a boolean: use 1 or 0")),
    }
}

impl VerificationArgs {
    /// `defaults` with the options given on the command line.
    pub fn apply(&self, mut options: TwoViewGeometryOptions) -> TwoViewGeometryOptions {
        let ransac = &mut options.ransac;
        ransac.max_error = self.max_error.unwrap_or(ransac.max_error);
        ransac.confidence = self.confidence.unwrap_or(ransac.confidence);
        ransac.max_num_trials = self.max_num_trials.unwrap_or(ransac.max_num_trials);
        ransac.min_inlier_ratio = self.min_inlier_ratio.unwrap_or(ransac.min_inlier_ratio);
        options.min_num_inliers = self.min_num_inliers.unwrap_or(options.min_num_inliers);
        options.multiple_models = self.multiple_models.unwrap_or(options.multiple_models);
        options
    }
}
