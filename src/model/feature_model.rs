//! The name a database records for the network that made its features
//! (`rdd_feature_models`), and the dual-softmax settings measured best for
//! it (`models/MODEL_CARD.md`): a built-in model's descriptors can be far
//! softer than the authors' (the one before the campaign's needed 0.001),
//! so its threshold is its own.
use std::path::Path;
use std::sync::OnceLock;

use super::load::BUILTIN_MODEL;
use crate::fnv::fnv1a;

/// The reference matcher's inverse temperature and threshold.
pub const REFERENCE_MATCHING: MatchingDefaults = MatchingDefaults { inv_temperature: 20.0, threshold: 0.01 };

/// The built-in model's threshold, chosen on the measuring sets
/// (`models/MODEL_CARD.md`: for the campaign's model the reference's 0.01
/// scores best); the inverse temperature is the reference's.
pub const BUILTIN_MATCHING: MatchingDefaults = MatchingDefaults { inv_temperature: REFERENCE_MATCHING.inv_temperature, threshold: 0.01 };

const BUILTIN_PREFIX: &str = "builtin:";

/// Dual-softmax settings a model's features are matched with unless told otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MatchingDefaults {
    pub inv_temperature: f32,
    pub threshold: f32,
}

/// The recorded name of the built-in model: `builtin:` and the FNV-1a hash
/// of its file, so that a database tells which built-in model made it.
pub fn builtin_model_id() -> &'static str {
    static ID: OnceLock<String> = OnceLock::new();
    ID.get_or_init(|| format!("{BUILTIN_PREFIX}rdd-small-{:016x}", fnv1a(BUILTIN_MODEL)))
}

/// The recorded name of a model loaded from a checkpoint file: its file name.
pub fn weights_model_id(weights: &Path) -> String {
    format!("weights:{}", weights.file_name().map_or_else(|| weights.display().to_string(), |n| n.to_string_lossy().into_owned()))
}

/// The settings for features recorded as made by `model`: the built-in
/// model's own (any version of it), else the reference's.
pub fn matching_defaults(model: &str) -> MatchingDefaults {
    if model.starts_with(BUILTIN_PREFIX) {
        BUILTIN_MATCHING
    } else {
        REFERENCE_MATCHING
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_builtin_model_gets_its_own_threshold_and_checkpoints_the_reference() {
        assert_eq!(matching_defaults(builtin_model_id()), BUILTIN_MATCHING);
        let official = weights_model_id(Path::new("/weights/RDD-v2.pth"));
        assert_eq!(official, "weights:RDD-v2.pth");
        assert_eq!(matching_defaults(&official), REFERENCE_MATCHING);
    }
}
