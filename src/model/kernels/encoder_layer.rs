//! One post-norm encoder layer for inference on CPU, a chunk of queries at
//! a time from the sampling on: once the value planes of the layer's input
//! exist, everything else a query needs is its own row, so each task takes
//! the feed-forward's task of rows (512 on the `gemm` crate, 128 on AMX)
//! through the query sum, the attention, the first residual norm, the
//! feed-forward network and the second residual norm in its thread's
//! buffers, and writes only the layer's output.
//!
//! Step by step, the query, the attention output, the first norm's output
//! and the feed-forward's output (58 MB each a layer at 1024 px) were
//! each written to fresh memory and read back.
use std::cell::Cell;

use super::deformable_sampling::{Attention, AttentionLayers, DeformableLayout};
use super::layer_norm::NormWeights;
use super::{par_overwrite, with_scratch};
use crate::gemm::{Epilogue, FeedForward, LinearWeights};
use crate::profile;

/// A layer's weights: `norm1(src + attention(src + pos, src))`, then
/// `norm2(x + linear2(activation(linear1(x))))`.
pub struct EncoderLayerWeights<'a> {
    pub attention: AttentionLayers<'a>,
    pub norm1: NormWeights<'a>,
    pub linear1: LinearWeights<'a>,
    pub activation: Epilogue<'a>,
    pub linear2: LinearWeights<'a>,
    pub norm2: NormWeights<'a>,
}

thread_local! {
    /// Each thread's two chunk buffers: the query, then the first norm's
    /// output; the attention's output, then the feed-forward's.
    static FIRST: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    static SECOND: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// The layer's output for `src` and `pos` (`[tokens, d]`, all levels).
pub fn encoder_layer(src: &[f32], pos: &[f32], weights: &EncoderLayerWeights, layout: &DeformableLayout) -> Vec<f32> {
    let tokens = layout.tokens();
    let d = src.len() / tokens;
    assert!(src.len() == tokens * d && pos.len() == src.len(), "encoder layer: src or pos size");
    let attention = profile::stage("encoder > value projection", || Attention::new(src, &weights.attention, layout));
    let network = FeedForward::new(weights.linear1, weights.activation, weights.linear2, tokens);
    let rows = network.task_rows(tokens);
    let chunk = |index: usize, out: &mut [f32]| {
        let (first, len) = (index * rows, out.len());
        let src = &src[first * d..][..len];
        with_scratch(&FIRST, len, |a| {
            with_scratch(&SECOND, len, |b| {
                a.iter_mut().zip(src).zip(&pos[first * d..]).for_each(|((q, s), p)| *q = s + p);
                attention.chunk(first, a, b);
                weights.norm1.rows(src, Some(b), a);
                network.rows(a, b);
                weights.norm2.rows(a, Some(b), out);
            })
        })
    };
    // SAFETY: the second norm writes every value of its rows.
    profile::stage("encoder > attention, norms, feed-forward (fused)", || unsafe { par_overwrite(tokens * d, rows * d, chunk) })
}
