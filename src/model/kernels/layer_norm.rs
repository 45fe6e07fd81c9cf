//! LayerNorm over the last dimension on CPU, rows in parallel, optionally
//! of a sum `x + residual` (the encoder's post-norm residual connections),
//! so that the sum is never a tensor of its own. candle's fused op runs on
//! the calling thread only.
use candle_core::{Result, Tensor};

use super::{cpu_f32, with_cpu_slice};
use crate::buffers::par_overwrite;
use crate::simd::{lane_sum, multiversion};

/// `LayerNorm(x [+ residual])` with PyTorch's conventions: biased variance,
/// `eps` inside the square root.
pub fn layer_norm_cpu(x: &Tensor, residual: Option<&Tensor>, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    if residual.is_some_and(|r| r.shape() != x.shape()) {
        candle_core::bail!("layer norm: residual {:?} does not match input {:?}", residual.map(Tensor::shape), x.shape());
    }
    let norm = NormWeights { weight: &cpu_f32(weight)?, bias: &cpu_f32(bias)?, eps };
    let out = with_cpu_slice(x, |xs| match residual {
        Some(r) => with_cpu_slice(r, |rs| norm.par_rows(xs, Some(rs))),
        None => Ok(norm.par_rows(xs, None)),
    })??;
    Tensor::from_vec(out, x.shape(), x.device())
}

const ROWS: usize = 64;

/// A LayerNorm's parameters.
#[derive(Clone, Copy)]
pub struct NormWeights<'a> {
    pub weight: &'a [f32],
    pub bias: &'a [f32],
    pub eps: f32,
}

impl NormWeights<'_> {
    /// `out = LayerNorm(x [+ residual])` over rows of `weight.len()`
    /// values, on this thread.
    pub fn rows(&self, x: &[f32], residual: Option<&[f32]>, out: &mut [f32]) {
        normalise_rows(x, residual, self, out);
    }

    /// `LayerNorm(x [+ residual])`, blocks of rows in parallel.
    pub fn par_rows(&self, xs: &[f32], residual: Option<&[f32]>) -> Vec<f32> {
        let d = self.weight.len();
        par_overwrite(xs.len(), d * ROWS, |i, block| {
            let at = i * d * ROWS;
            let rs = residual.map(|r| &r[at..at + block.len()]);
            self.rows(&xs[at..at + block.len()], rs, block);
        })
    }
}

multiversion! {
    fn normalise_rows(xs: &[f32], residual: Option<&[f32]>, norm: &NormWeights, out: &mut [f32]) {
        let d = norm.weight.len();
        for (r, row) in out.chunks_exact_mut(d).enumerate() {
            let x = &xs[r * d..(r + 1) * d];
            match residual {
                Some(res) => row.iter_mut().zip(x).zip(&res[r * d..(r + 1) * d]).for_each(|((o, a), b)| *o = a + b),
                None => row.copy_from_slice(x),
            }
            let mean = lane_sum(row, |v| v) / d as f32;
            let var = lane_sum(row, |v| (v - mean) * (v - mean)) / d as f32;
            let inv = 1.0 / (var + norm.eps).sqrt();
            for ((o, w), b) in row.iter_mut().zip(norm.weight).zip(norm.bias) {
                *o = (*o - mean) * inv * w + b;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::seeded_normal;

    #[test]
    fn matches_candles_layer_norm_with_and_without_residual() -> Result<()> {
        let (x, r) = (seeded_normal(0.5, 2.0, (300, 40), 101)?, seeded_normal(0.0, 1.0, (300, 40), 102)?);
        let (w, b) = (seeded_normal(1.0, 0.2, 40, 103)?, seeded_normal(0.0, 0.2, 40, 104)?);
        for residual in [None, Some(&r)] {
            let sum = match residual {
                Some(r) => (&x + r)?,
                None => x.clone(),
            };
            let want = candle_nn::ops::layer_norm_slow(&sum, &w, &b, 1e-5)?;
            let got = layer_norm_cpu(&x, residual, &w, &b, 1e-5)?;
            let diff = (got - want)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "max difference {diff}");
        }
        Ok(())
    }
}
