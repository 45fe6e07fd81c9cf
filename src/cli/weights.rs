//! The `--weights` / `--model-config` options every model command shares.
use std::path::PathBuf;

use anyhow::{bail, Context};
use candle_core::Device;
use rdd_colmap::model::rdd::LoadReport;
use rdd_colmap::model::Rdd;

#[derive(clap::Args, Clone)]
pub struct WeightsArgs {
    /// RDD checkpoint: PyTorch .pth (state_dict, {'model': ...} or Lightning) or .safetensors.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Model config in the reference's yacs YAML format (overrides the checkpoint's own).
    #[arg(long)]
    pub model_config: Option<PathBuf>,
}

impl WeightsArgs {
    pub fn load(&self) -> anyhow::Result<(Rdd, LoadReport)> {
        let Some(weights) = &self.weights else {
            bail!("no built-in model yet: pass --weights FILE (an official RDD checkpoint such as RDD-v2.pth, or one from `rdd-colmap init-weights`)");
        };
        Rdd::load(weights, self.model_config.as_deref(), &Device::Cpu)
            .with_context(|| format!("loading the model from {}", weights.display()))
    }
}
