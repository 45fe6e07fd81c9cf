//! `rdd-colmap init-weights`: seeded random weights for an RDD architecture
//! (the reference defaults, i.e. the full-size v2 model, unless a YAML says
//! otherwise), saved as safetensors that `--weights` loads.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use candle_core::Device;
use rdd_colmap::model::architecture::Architecture;
use rdd_colmap::model::config;
use rdd_colmap::model::weights::RandomWeights;
use rdd_colmap::model::{Compute, Rdd};

#[derive(clap::Args)]
pub struct Args {
    /// Architecture in the reference's yacs YAML format (default: reference defaults).
    #[arg(long)]
    model_config: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output file (.safetensors).
    #[arg(long, short)]
    output: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let resolved = config::resolve(args.model_config.as_deref(), None)?;
    let arch = Architecture::from_config(&resolved.config)?;
    let random = RandomWeights::new(args.seed);
    Rdd::new(&random.var_builder(&Device::Cpu), arch, Compute::default()).context("building the network")?;
    let tensors = random.tensors();
    let count: usize = tensors.values().map(|t| t.elem_count()).sum();
    let embedded = serde_json::to_string(&resolved.config).context("serialising the config")?;
    rdd_colmap::model::checkpoint::save_safetensors(&tensors, Some([("rdd_model_config".to_string(), embedded)].into()), &args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    eprintln!("{}: {} tensors, {count} parameters (seed {})", args.output.display(), tensors.len(), args.seed);
    Ok(ExitCode::SUCCESS)
}
