//! Element-wise sums of large activations on CPU, in parallel (candle's
//! binary ops run on the calling thread when its pool is one thread, which
//! `main` sets so that its spinning workers leave the cores to ours).
use candle_core::{Result, Tensor};
use rayon::prelude::*;

use super::{par_zeros, use_cpu_kernels, with_cpu_slice};

/// `a + b`; same-shape CPU tensors are summed in parallel, anything else
/// (broadcasts, other devices, training) by candle.
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    if !use_cpu_kernels(&[a, b]) || a.shape() != b.shape() {
        return a + b;
    }
    let mut out = par_zeros(a.elem_count());
    with_cpu_slice(a, |xs| {
        with_cpu_slice(b, |ys| {
            out.par_chunks_mut(1 << 14).zip(xs.par_chunks(1 << 14)).zip(ys.par_chunks(1 << 14)).for_each(|((o, x), y)| {
                o.iter_mut().zip(x).zip(y).for_each(|((o, x), y)| *o = x + y);
            })
        })
    })??;
    Tensor::from_vec(out, a.shape(), a.device())
}

/// `values` (rows of `row.len()`) plus `row` added to every row, in parallel.
pub(crate) fn add_row(values: &[f32], row: &[f32]) -> Vec<f32> {
    let mut out = par_zeros(values.len());
    if !row.is_empty() {
        let block = row.len() * 64;
        out.par_chunks_mut(block).zip(values.par_chunks(block)).for_each(|(o, v)| {
            for (o, v) in o.chunks_exact_mut(row.len()).zip(v.chunks_exact(row.len())) {
                o.iter_mut().zip(v).zip(row).for_each(|((o, v), r)| *o = v + r);
            }
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn sums_like_candle() -> Result<()> {
        let (a, b) = (Tensor::randn(0f32, 1.0, (3, 50_000), &Device::Cpu)?, Tensor::randn(0f32, 1.0, (3, 50_000), &Device::Cpu)?);
        let diff = (add(&a, &b)? - (&a + &b)?)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert_eq!(diff, 0.0);
        Ok(())
    }

    #[test]
    fn adds_a_row_to_every_row() -> Result<()> {
        let (values, row) = (Tensor::randn(0f32, 1.0, (300, 7), &Device::Cpu)?, Tensor::randn(0f32, 1.0, 7, &Device::Cpu)?);
        let want = values.broadcast_add(&row)?.flatten_all()?.to_vec1::<f32>()?;
        assert_eq!(add_row(&values.flatten_all()?.to_vec1()?, &row.to_vec1()?), want);
        Ok(())
    }
}
