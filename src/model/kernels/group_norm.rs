//! GroupNorm on NCHW, on CPU: each group (contiguous in NCHW) in parallel,
//! two passes over it, instead of candle's seven single-threaded passes.
use crate::buffers::par_overwrite;
use crate::simd::{lane_sum, multiversion};

/// `nn.GroupNorm(groups, C)` of `xs` (images of `weight.len()` planes of
/// `plane` values, whose channels split into `groups`) with PyTorch's
/// conventions: biased variance, `eps` inside the square root, a
/// per-channel affine map after. The differentiable op
/// ([`autograd::group_norm`](super::autograd::group_norm)) checks the sizes.
pub(crate) fn group_norm_planes(xs: &[f32], plane: usize, groups: usize, (weight, bias): (&[f32], &[f32]), eps: f32) -> Vec<f32> {
    let channels = weight.len() / groups;
    par_overwrite(xs.len(), channels * plane, |i, out| {
        let first = (i % groups) * channels;
        let affine = (&weight[first..first + channels], &bias[first..first + channels]);
        normalise_group(&xs[i * channels * plane..][..channels * plane], plane, affine, eps, out);
    })
}

/// A group's mean and `1 / sigma`, as the forward pass computes them.
#[inline(always)]
pub(crate) fn group_statistics(xs: &[f32], eps: f32) -> (f32, f32) {
    let n = xs.len() as f64;
    let mean = (sum(xs, |v| v) / n) as f32;
    (mean, 1.0 / ((sum(xs, |v| (v - mean) * (v - mean)) / n) as f32 + eps).sqrt())
}

multiversion! {
    fn normalise_group(xs: &[f32], plane: usize, affine: (&[f32], &[f32]), eps: f32, out: &mut [f32]) {
        let (weight, bias) = affine;
        let (mean, inv) = group_statistics(xs, eps);
        for ((o, x), (w, b)) in out.chunks_exact_mut(plane).zip(xs.chunks_exact(plane)).zip(weight.iter().zip(bias)) {
            let (scale, shift) = (inv * w, b - mean * inv * w);
            o.iter_mut().zip(x).for_each(|(o, x)| *o = x * scale + shift);
        }
    }
}

/// `sum f(v)` over a group of up to millions of values: f32 lanes over
/// chunks, the chunks' sums in f64, so the error does not grow with the size.
#[inline(always)]
fn sum(values: &[f32], f: impl Fn(f32) -> f32 + Copy) -> f64 {
    values.chunks(4096).map(|chunk| lane_sum(chunk, f) as f64).sum()
}

#[cfg(test)]
mod tests {
    use candle_core::Result;

    use crate::model::kernels::autograd::group_norm::group_norm;
    use crate::model::weights::seeded_normal;

    #[test]
    fn matches_the_definition() -> Result<()> {
        let x = seeded_normal(0.5, 2.0, (2, 12, 5, 7), 101)?;
        let (w, b) = (seeded_normal(1.0, 0.2, 12, 102)?, seeded_normal(0.0, 0.2, 12, 103)?);
        let got = group_norm(&x, 4, &w, &b, 1e-5)?;
        // Each group of 3 channels normalised over its 3 x 5 x 7 values.
        let g = x.reshape((2, 4, 3 * 5 * 7))?;
        let centred = g.broadcast_sub(&g.mean_keepdim(2)?)?;
        let var = centred.sqr()?.mean_keepdim(2)?;
        let want = centred.broadcast_div(&(var + 1e-5)?.sqrt()?)?.reshape((2, 12, 5, 7))?;
        let want = want.broadcast_mul(&w.reshape((1, 12, 1, 1))?)?.broadcast_add(&b.reshape((1, 12, 1, 1))?)?;
        let diff = (got - want)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "max difference {diff}");
        Ok(())
    }
}
