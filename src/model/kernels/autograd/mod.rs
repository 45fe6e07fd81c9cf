//! Training's layers on the CPU kernels: each is one candle op whose
//! forward pass is the inference kernel and whose backward pass is a
//! kernel of ours, so that the autograd graph holds one node a layer
//! instead of candle's op-by-op graph (whose grouped convolutions loop
//! over groups and whose broadcast reductions stride through memory).
//! Their candle-ops twins stay the reference, and the path on other
//! devices.
pub mod activation;
pub mod convolution;
pub mod depthwise;
pub mod encoder_layer;
pub mod group_norm;
pub mod layer_norm;
pub mod linear;
pub mod reduced_score;
pub mod resize;

use candle_core::{Result, Tensor};
use rayon::prelude::*;

/// What a three-input op's backward pass returns: each gradient as a
/// tensor shaped like its input.
pub(crate) type ThreeGradients = (Option<Tensor>, Option<Tensor>, Option<Tensor>);

/// `(gradient, input)` three times, as the op's [`ThreeGradients`].
pub(crate) fn like_inputs([a, b, c]: [(Vec<f32>, &Tensor); 3]) -> Result<ThreeGradients> {
    let like = |(data, input): (Vec<f32>, &Tensor)| like_input(data, input).map(Some);
    Ok((like(a)?, like(b)?, like(c)?))
}

/// A gradient as a tensor shaped like its input.
pub(crate) fn like_input(data: Vec<f32>, input: &Tensor) -> Result<Tensor> {
    Tensor::from_vec(data, input.shape(), input.device())
}

/// Rows of a reduction's partial sums: fixed, so that the order of the
/// additions, and with it every bit of a gradient, does not depend on how
/// rayon schedules the work (training resumes to the same weights).
pub(crate) const REDUCTION_ROWS: usize = 256;

/// The sums of the columns of `values` (rows of `width` values).
pub(crate) fn column_sums(values: &[f32], width: usize) -> Vec<f32> {
    let partials: Vec<Vec<f32>> = values
        .par_chunks(REDUCTION_ROWS * width)
        .map(|rows| {
            let mut sums = vec![0f32; width];
            for row in rows.chunks_exact(width) {
                sums.iter_mut().zip(row).for_each(|(s, v)| *s += v);
            }
            sums
        })
        .collect();
    sum_in_order(partials, width)
}

/// The element-wise sum of `partials`, in their order.
pub(crate) fn sum_in_order(partials: Vec<Vec<f32>>, len: usize) -> Vec<f32> {
    partials
        .into_iter()
        .reduce(|mut total, part| {
            total.iter_mut().zip(&part).for_each(|(t, p)| *t += p);
            total
        })
        .unwrap_or_else(|| vec![0f32; len])
}

#[cfg(test)]
pub(crate) mod gradient_check {
    use candle_core::{Result, Tensor, Var};

    /// A loss that weighs every output differently, so that a gradient
    /// routed to the wrong place shows: `sum(out * weights)`.
    pub fn weighted_sum(out: &Tensor, seed: u64) -> Result<Tensor> {
        let weights = crate::model::weights::seeded_normal(0.0, 1.0, out.shape(), seed)?;
        (out * weights)?.sum_all()
    }

    /// Asserts that the gradients of `loss_fast` and `loss_reference`
    /// with respect to each of `vars` agree within `relative` of the
    /// largest gradient value.
    pub fn assert_same_gradients(loss_fast: &Tensor, loss_reference: &Tensor, vars: &[&Var], relative: f32) -> Result<()> {
        let (fast, reference) = (loss_fast.backward()?, loss_reference.backward()?);
        for (i, var) in vars.iter().enumerate() {
            let (a, b) = (fast.get(var).expect("gradient"), reference.get(var).expect("gradient"));
            let scale = b.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            let diff = (a - b)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            assert!(diff <= relative * scale, "input {i}: gradients differ by {diff}, scale {scale}");
        }
        Ok(())
    }
}
