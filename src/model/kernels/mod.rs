//! CPU kernels for the operations where candle's generic op is the
//! bottleneck. Each has a twin made of candle tensor ops (used on CUDA/Metal
//! and on [`KernelPath::CandleOps`](super::KernelPath)), and a test that the
//! two agree. Each entry point takes the model's [`Compute`](super::Compute).
pub mod activation;
pub mod autograd;
pub mod channels_last;
pub mod convolution;
pub mod deformable_sampling;
pub mod elementwise;
pub mod encoder_layer;
pub mod group_norm;
pub mod layer_norm;
pub mod point_sampling;
pub mod pooling;
pub mod resize;
pub mod transpose;

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor};

/// The contiguous f32 values a custom op's storage and layout describe.
pub(crate) fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout) -> Result<&'a [f32]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&storage.as_slice::<f32>()?[start..end]),
        None => candle_core::bail!("a CPU kernel expects contiguous inputs"),
    }
}

/// The contiguous f32 values of a CPU tensor, copied out.
pub(crate) fn cpu_f32(t: &Tensor) -> Result<Vec<f32>> {
    with_cpu_slice(t, |s| s.to_vec())
}

/// Borrow the f32 values of a CPU tensor (no copy when it is contiguous).
pub(crate) fn with_cpu_slice<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Result<R> {
    let t = t.contiguous()?;
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => {
            let values = cpu.as_slice::<f32>()?;
            let start = layout.start_offset();
            Ok(f(&values[start..start + t.elem_count()]))
        }
        _ => candle_core::bail!("expected a CPU tensor"),
    }
}
