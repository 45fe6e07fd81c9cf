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

use std::cell::Cell;
use std::mem::MaybeUninit;
use std::thread::LocalKey;

use candle_core::{CpuStorage, Layout, Result, Storage, Tensor};

/// Bytes of a cache line.
pub(crate) const LINE_BYTES: usize = 64;

/// Values of type `T` a buffer needs beyond `len` so that a run of `len`
/// of them can start on a cache line ([`line_start`]).
pub(crate) const fn line_slack<T>() -> usize {
    LINE_BYTES / size_of::<T>()
}

/// Where in `values` the first value on a cache line is: a run of values
/// read whole lines at a time (AMX tiles, a head's channels of a token)
/// must start there, or each of its lines straddles two.
pub(crate) fn line_start<T>(values: &[T]) -> usize {
    values.as_ptr().align_offset(LINE_BYTES).min(line_slack::<T>())
}

/// `f` on `len` values of this thread's buffer `scratch`. The buffer is
/// kept from one call to the next, so it is allocated and zeroed only as
/// it grows (`f` finds whatever the last call left), and the run starts on
/// a cache line: AMX tile rows are 64 bytes, and from glibc's 16-byte
/// alignment each row straddled two lines (the kernel ran 2-3x slower).
pub(crate) fn with_scratch<T: Copy + Default, R>(scratch: &'static LocalKey<Cell<Vec<T>>>, len: usize, f: impl FnOnce(&mut [T]) -> R) -> R {
    let mut buffer = scratch.take();
    if buffer.len() < len + line_slack::<T>() {
        buffer.resize(len + line_slack::<T>(), T::default());
    }
    let start = line_start(&buffer);
    let out = f(&mut buffer[start..start + len]);
    scratch.set(buffer);
    out
}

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

/// `len` zeros, written in parallel. The allocator keeps freed memory for
/// reuse (see `main`), so a large `vec![0.0; len]` is one serial memset on
/// the calling thread while the workers wait.
pub(crate) fn par_zeros(len: usize) -> Vec<f32> {
    par_init(len, 1 << 16, |_, chunk| {
        zeroed(chunk);
    })
}

/// [`par_init`] for kernels written over `&mut [f32]`: a vector of `len`
/// values whose chunks of `chunk` values `fill` overwrites in parallel.
/// Each worker zeroes its chunk just before `fill` runs on it, while the
/// chunk is in its cache, rather than in a separate pass over the whole
/// output first.
pub(crate) fn par_overwrite(len: usize, chunk: usize, fill: impl Fn(usize, &mut [f32]) + Sync) -> Vec<f32> {
    par_init(len, chunk, |i, c| fill(i, zeroed(c)))
}

/// `values` set to zero, as the floats they now are.
fn zeroed(values: &mut [MaybeUninit<f32>]) -> &mut [f32] {
    for v in values.iter_mut() {
        v.write(0.0);
    }
    // SAFETY: every value was initialised just above, and `MaybeUninit<f32>`
    // has the size, alignment and validity of `f32` once initialised.
    unsafe { &mut *(values as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

/// A vector of `len` values whose chunks of `chunk` values `init` writes,
/// in parallel, without zeroing them first. `init` must write every value.
pub(crate) fn par_init(len: usize, chunk: usize, init: impl Fn(usize, &mut [MaybeUninit<f32>]) + Sync) -> Vec<f32> {
    use rayon::prelude::*;
    let mut out = Vec::with_capacity(len);
    out.spare_capacity_mut()[..len].par_chunks_mut(chunk.max(1)).enumerate().for_each(|(i, c)| init(i, c));
    // SAFETY: `init` wrote every one of the first `len` values.
    unsafe { out.set_len(len) };
    out
}
