//! Element-wise sums of large activations on CPU, in parallel (candle's
//! binary ops run on the calling thread when its pool is one thread, which
//! `main` sets so that its spinning workers leave the cores to ours).
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::with_cpu_slice;
use crate::buffers::par_init;
use crate::model::Compute;

/// Values a parallel task sums.
const CHUNK: usize = 1 << 14;

/// `a + b`; same-shape CPU tensors are summed in parallel, anything else
/// (broadcasts, other devices, training) by candle.
pub fn add(compute: Compute, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    if !compute.forward_kernels(&[a, b]) || a.shape() != b.shape() {
        return a + b;
    }
    let out = with_cpu_slice(a, |xs| with_cpu_slice(b, |ys| sum(xs, ys)))??;
    Tensor::from_vec(out, a.shape(), a.device())
}

/// `xs + ys` element-wise (slices of one length), in parallel.
pub(crate) fn sum(xs: &[f32], ys: &[f32]) -> Vec<f32> {
    par_init(xs.len(), CHUNK, |i, out| {
        let (x, y) = (&xs[i * CHUNK..], &ys[i * CHUNK..]);
        out.iter_mut().zip(x).zip(y).for_each(|((o, x), y)| {
            o.write(x + y);
        });
    })
}

/// `acc += ys` element-wise, in parallel.
pub(crate) fn add_in_place(acc: &mut [f32], ys: &[f32]) {
    acc.par_chunks_mut(CHUNK).zip(ys.par_chunks(CHUNK)).for_each(|(a, y)| a.iter_mut().zip(y).for_each(|(a, y)| *a += y));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::seeded_normal;

    #[test]
    fn sums_like_candle() -> Result<()> {
        let (a, b) = (seeded_normal(0.0, 1.0, (3, 50_000), 101)?, seeded_normal(0.0, 1.0, (3, 50_000), 102)?);
        let diff = (add(Compute::default(), &a, &b)? - (&a + &b)?)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert_eq!(diff, 0.0);
        Ok(())
    }
}
