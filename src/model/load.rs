//! Loading a checkpoint as the reference's `build(config, weights)` does,
//! or the built-in default model.
use std::path::Path;

use candle_core::Device;

use super::architecture::Architecture;
use super::checkpoint::Checkpoint;
use super::config;
use super::rdd::{LoadReport, Rdd};
use super::weights::{is_bookkeeping, TrackedWeights};
use super::Compute;
use crate::error::{Error, Result};

/// The default model, trained with `rdd-colmap train` (see
/// `models/MODEL_CARD.md`): the network used when no `--weights` is given.
pub(crate) const BUILTIN_MODEL: &[u8] = include_bytes!("../../models/rdd-small.safetensors");
/// How messages and `model-info` name the built-in model.
pub const BUILTIN_MODEL_NAME: &str = "built-in rdd-small (models/rdd-small.safetensors)";

impl Rdd {
    /// Load weights (any form the reference's `build()` reads) and resolve
    /// the config: `model_config` YAML > embedded > defaults; the network
    /// runs on `device` as `compute` says.
    pub fn load(weights: &Path, model_config: Option<&Path>, device: &Device, compute: Compute) -> Result<(Self, LoadReport)> {
        Self::from_checkpoint(Checkpoint::load(weights)?, model_config, device, compute)
    }

    /// The built-in default model.
    pub fn load_builtin(device: &Device, compute: Compute) -> Result<(Self, LoadReport)> {
        let checkpoint = Checkpoint::from_safetensors_bytes(BUILTIN_MODEL, Path::new(BUILTIN_MODEL_NAME))?;
        Self::from_checkpoint(checkpoint, None, device, compute)
    }

    fn from_checkpoint(
        checkpoint: Checkpoint,
        model_config: Option<&Path>,
        device: &Device,
        compute: Compute,
    ) -> Result<(Self, LoadReport)> {
        let path = checkpoint.path.clone();
        let failed = |reason: String| Error::Weights { path: path.clone(), reason };
        let resolved = config::resolve(model_config, checkpoint.embedded_config.as_ref())?;
        let arch = Architecture::infer(&checkpoint.tensors, &resolved)?;
        let tracked = TrackedWeights::new(checkpoint.tensors);
        let model = Rdd::new(&tracked.var_builder(device), arch, compute).map_err(|e| failed(e.to_string()))?;
        let unused = tracked.unused();
        if let Some(first) = unused.first() {
            return Err(failed(format!("{} tensors that the model does not use, e.g. `{first}`", unused.len())));
        }
        let parameters = tracked.tensors().iter().filter(|(k, _)| !is_bookkeeping(k)).map(|(_, t)| t.elem_count()).sum();
        Ok((model, LoadReport { config_source: resolved.source, parameters, tensors: tracked.tensors().len() }))
    }
}
