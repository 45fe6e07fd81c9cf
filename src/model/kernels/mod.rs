//! CPU kernels for the operations where candle's generic op is the
//! bottleneck. Each has a twin made of candle tensor ops (used on CUDA/Metal
//! and for training), and a test that the two agree.
pub mod activation;
pub mod channels_last;
pub mod convolution;
pub mod deformable_sampling;
pub mod point_sampling;

use std::sync::atomic::{AtomicBool, Ordering};

use candle_core::{Device, Result, Storage, Tensor};

static CANDLE_OPS_ONLY: AtomicBool = AtomicBool::new(false);

/// Run the candle-ops twins even on CPU (tests and benchmarks compare the
/// two paths; this is process-wide).
pub fn use_candle_ops_on_cpu(on: bool) {
    CANDLE_OPS_ONLY.store(on, Ordering::SeqCst);
}

/// Whether kernels with a backward pass of their own (deformable sampling)
/// run on `device`.
pub(crate) fn cpu_kernels_on(device: &Device) -> bool {
    device.is_cpu() && !CANDLE_OPS_ONLY.load(Ordering::SeqCst)
}

/// Whether an operation on `inputs` (activations and weights) gets its
/// forward-only CPU kernel: on CPU, and only when no input needs a gradient,
/// since those kernels are opaque to candle's autograd (training then takes
/// the differentiable candle ops).
pub(crate) fn use_cpu_kernels(inputs: &[&Tensor]) -> bool {
    inputs.first().is_some_and(|t| cpu_kernels_on(t.device())) && !inputs.iter().any(|t| t.track_op())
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

/// `rows` copies of `row`, back to back (a GEMM's bias start), filled in
/// parallel so that the fresh pages are touched by every thread.
pub(crate) fn repeat_rows(row: &[f32], rows: usize) -> Vec<f32> {
    use rayon::prelude::*;
    let mut out = vec![0f32; rows * row.len()];
    if !row.is_empty() {
        out.par_chunks_mut(row.len() * 64).for_each(|block| block.chunks_exact_mut(row.len()).for_each(|r| r.copy_from_slice(row)));
    }
    out
}
