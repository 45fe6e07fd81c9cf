//! Loading a checkpoint as the reference's `build(config, weights)` does.
use std::path::Path;

use candle_core::Device;

use super::architecture::Architecture;
use super::checkpoint::Checkpoint;
use super::config;
use super::rdd::{LoadReport, Rdd};
use super::weights::{is_bookkeeping, TrackedWeights};
use crate::error::{Error, Result};

impl Rdd {
    /// Load weights (any form the reference's `build()` reads) and resolve
    /// the config: `model_config` YAML > embedded > defaults.
    pub fn load(weights: &Path, model_config: Option<&Path>, device: &Device) -> Result<(Self, LoadReport)> {
        let failed = |reason: String| Error::Weights { path: weights.to_path_buf(), reason };
        let checkpoint = Checkpoint::load(weights)?;
        let resolved = config::resolve(model_config, checkpoint.embedded_config.as_ref())?;
        let arch = Architecture::infer(&checkpoint.tensors, &resolved)?;
        let tracked = TrackedWeights::new(checkpoint.tensors);
        let model = Rdd::new(&tracked.var_builder(device), arch).map_err(|e| failed(e.to_string()))?;
        let unused = tracked.unused();
        if let Some(first) = unused.first() {
            return Err(failed(format!("{} tensors that the model does not use, e.g. `{first}`", unused.len())));
        }
        let parameters = tracked
            .tensors()
            .iter()
            .filter(|(k, _)| !is_bookkeeping(k))
            .map(|(_, t)| t.elem_count())
            .sum();
        Ok((model, LoadReport { config_source: resolved.source, parameters, tensors: tracked.tensors().len() }))
    }
}
