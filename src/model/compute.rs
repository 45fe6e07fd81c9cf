//! How the network computes: which code runs its operations on a CPU
//! device, and the arithmetic of its matrix products. A model carries one
//! [`Compute`], chosen by whoever builds it; nothing here reads the
//! environment.
use candle_core::{Device, Tensor};

use crate::gemm::{Gemm, GemmArithmetic};

/// Which code computes the network's operations on a CPU device. Other
/// devices always take candle's ops.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum KernelPath {
    /// This crate's CPU kernels (`model::kernels`), with backward passes of
    /// their own where training needs them.
    #[default]
    CpuKernels,
    /// The kernels' twins made of candle tensor ops, differentiated by
    /// candle's autograd: the reference the kernels are checked against.
    CandleOps,
}

/// The kernel path and the matrix products a model runs with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Compute {
    pub kernels: KernelPath,
    pub gemm: Gemm,
}

impl Compute {
    pub fn new(kernels: KernelPath, arithmetic: GemmArithmetic) -> Self {
        Self { kernels, gemm: Gemm::new(arithmetic) }
    }

    /// The candle-ops path (its matrix products are candle's).
    pub fn candle_ops() -> Self {
        Self { kernels: KernelPath::CandleOps, gemm: Gemm::fp32() }
    }

    /// Whether kernels with a backward pass of their own run on `device`.
    pub(crate) fn kernels_on(&self, device: &Device) -> bool {
        device.is_cpu() && self.kernels == KernelPath::CpuKernels
    }

    /// Whether an operation on `inputs` (activations and weights) gets its
    /// forward-only CPU kernel: where [`Self::kernels_on`] holds, and only
    /// when no input needs a gradient, since those kernels are opaque to
    /// candle's autograd (training then takes the differentiable ones).
    pub(crate) fn forward_kernels(&self, inputs: &[&Tensor]) -> bool {
        inputs.first().is_some_and(|t| self.kernels_on(t.device())) && !inputs.iter().any(|t| t.track_op())
    }
}
