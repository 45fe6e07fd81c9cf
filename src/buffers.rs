//! Buffers of the CPU kernels and matrix products: each thread's scratch
//! kept from call to call, runs that start on a cache line, and vectors
//! whose chunks are written in parallel.
use std::cell::Cell;
use std::mem::MaybeUninit;
use std::thread::LocalKey;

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
