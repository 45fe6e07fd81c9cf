//! `--device`, `--gemm` and `--kernel-path`: where and how the network
//! computes, for every command that runs it. The environment is read here
//! (`RDD_COLMAP_GEMM`) and nowhere in the library.
use anyhow::Context;
use candle_core::Device;
use rdd_colmap::gemm::GemmArithmetic;
use rdd_colmap::model::{Compute, KernelPath};

#[derive(clap::Args, Clone)]
pub struct ComputeArgs {
    /// Device of the network: cpu, cuda[:N] or metal[:N] (cuda and metal in
    /// builds with the `cuda` / `metal` feature).
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Matrix products on CPU: AMX tiles with bf16x3 where the CPU has them
    /// (`fastest`), or fp32 everywhere.
    #[arg(long, value_enum, env = "RDD_COLMAP_GEMM", default_value_t = Gemm::Fastest)]
    gemm: Gemm,
    /// The network's code on CPU: this tool's kernels, or candle's tensor
    /// ops (the reference they are tested against; far slower).
    #[arg(long, value_enum, default_value_t = Kernels::CpuKernels)]
    kernel_path: Kernels,
}

#[derive(clap::ValueEnum, Clone, Copy)]
enum Gemm {
    Fastest,
    Fp32,
}

#[derive(clap::ValueEnum, Clone, Copy)]
enum Kernels {
    CpuKernels,
    CandleOps,
}

impl ComputeArgs {
    pub fn compute(&self) -> Compute {
        let arithmetic = match self.gemm {
            Gemm::Fastest => GemmArithmetic::Fastest,
            Gemm::Fp32 => GemmArithmetic::Fp32,
        };
        let kernels = match self.kernel_path {
            Kernels::CpuKernels => KernelPath::CpuKernels,
            Kernels::CandleOps => KernelPath::CandleOps,
        };
        Compute::new(kernels, arithmetic)
    }

    /// The device `--device` names, or why this binary cannot use it.
    pub fn device(&self) -> anyhow::Result<Device> {
        let (kind, ordinal) = match self.device.split_once(':') {
            Some((kind, n)) => (kind, n.parse::<usize>().with_context(|| format!("--device {}: not a device number", self.device))?),
            None => (self.device.as_str(), 0),
        };
        let built = |feature: &str| format!("--device {}: not available (a build with `--features {feature}` is needed)", self.device);
        match kind {
            "cpu" => Ok(Device::Cpu),
            "cuda" if cfg!(feature = "cuda") => Device::new_cuda(ordinal).with_context(|| format!("--device {}", self.device)),
            "cuda" => anyhow::bail!(built("cuda")),
            "metal" if cfg!(feature = "metal") => Device::new_metal(ordinal).with_context(|| format!("--device {}", self.device)),
            "metal" => anyhow::bail!(built("metal")),
            _ => anyhow::bail!("--device {}: expected cpu, cuda[:N] or metal[:N]", self.device),
        }
    }
}
