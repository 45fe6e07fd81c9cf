//! The `--weights` / `--model-config` options every model command shares.
use std::path::PathBuf;

use anyhow::{bail, Context};
use rdd_colmap::model::feature_model::{builtin_model_id, weights_model_id};
use rdd_colmap::model::rdd::LoadReport;
use rdd_colmap::model::Rdd;

use super::compute::ComputeArgs;

#[derive(clap::Args, Clone)]
pub struct WeightsArgs {
    /// RDD checkpoint: PyTorch .pth (state_dict, {'model': ...} or Lightning) or .safetensors
    /// (default: the built-in model, see models/MODEL_CARD.md).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model config in the reference's yacs YAML format (overrides the checkpoint's own).
    #[arg(long)]
    pub model_config: Option<PathBuf>,
    #[command(flatten)]
    pub compute: ComputeArgs,
}

impl WeightsArgs {
    /// The name a database records for the features of this model.
    pub fn feature_model(&self) -> String {
        self.weights.as_deref().map_or_else(|| builtin_model_id().to_string(), weights_model_id)
    }

    pub fn load(&self) -> anyhow::Result<(Rdd, LoadReport)> {
        let (device, compute) = (self.compute.device()?, self.compute.compute());
        let Some(weights) = &self.weights else {
            if self.model_config.is_some() {
                bail!("--model-config describes the checkpoint given with --weights; the built-in model has its own");
            }
            return Rdd::load_builtin(&device, compute).context("loading the built-in model");
        };
        Rdd::load(weights, self.model_config.as_deref(), &device, compute)
            .with_context(|| format!("loading the model from {}", weights.display()))
    }
}
