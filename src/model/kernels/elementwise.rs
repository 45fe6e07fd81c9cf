//! Element-wise sums of large activations on CPU, in parallel (candle's
//! binary ops run on the calling thread when its pool is one thread, which
//! `main` sets so that its spinning workers leave the cores to ours).
use candle_core::{Result, Tensor};

use super::{par_init, use_cpu_kernels, with_cpu_slice};

/// Values a parallel task sums.
const CHUNK: usize = 1 << 14;

/// `a + b`; same-shape CPU tensors are summed in parallel, anything else
/// (broadcasts, other devices, training) by candle.
pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    if !use_cpu_kernels(&[a, b]) || a.shape() != b.shape() {
        return a + b;
    }
    let out = with_cpu_slice(a, |xs| {
        with_cpu_slice(b, |ys| {
            par_init(xs.len(), CHUNK, |i, out| {
                let (x, y) = (&xs[i * CHUNK..], &ys[i * CHUNK..]);
                out.iter_mut().zip(x).zip(y).for_each(|((o, x), y)| { o.write(x + y); });
            })
        })
    })??;
    Tensor::from_vec(out, a.shape(), a.device())
}

/// `values` (rows of `row.len()`) plus `row` added to every row, in parallel.
pub(crate) fn add_row(values: &[f32], row: &[f32]) -> Vec<f32> {
    if row.is_empty() {
        return Vec::new();
    }
    // Every value must be written: whole rows only.
    assert!(values.len().is_multiple_of(row.len()), "add_row: {} values are not rows of {}", values.len(), row.len());
    let block = row.len() * 64;
    par_init(values.len(), block, |i, out| {
        for (o, v) in out.chunks_exact_mut(row.len()).zip(values[i * block..].chunks_exact(row.len())) {
            o.iter_mut().zip(v).zip(row).for_each(|((o, v), r)| { o.write(v + r); });
        }
    })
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
