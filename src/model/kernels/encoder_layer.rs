//! One post-norm encoder layer for inference on CPU, a chunk of queries at
//! a time from the sampling on: once the value planes of the layer's input
//! exist, everything else a query needs is its own row, so each task takes
//! a chunk of rows ([`chunk_rows`]) through the query sum, the attention, the first residual
//! norm, the feed-forward network and the second residual norm in its
//! thread's buffers, and writes only the layer's output.
//!
//! Step by step, the query, the attention output, the first norm's output
//! and the feed-forward's output (58 MB each a layer at 1024 px) were
//! each written to fresh memory and read back.
use std::cell::Cell;

use super::deformable_sampling::{Attention, AttentionLayers, DeformableLayout};
use super::layer_norm::layer_norm_rows;
use super::{par_overwrite, with_scratch};
use crate::gemm::{Epilogue, FeedForward, LinearWeights, TASK_ROWS as AMX_TASK_ROWS};
use crate::profile;

/// Queries a task takes through the layer: on the `gemm` crate, which
/// packs a layer's weights on every call, 512 (with 256 the whole run was
/// 2-3% slower, alternating in both orders, AVX2 machine); on AMX the
/// feed-forward's task size, whose hidden activations stay in L2.
fn chunk_rows(network: &FeedForward) -> usize {
    if network.on_amx() { AMX_TASK_ROWS } else { 512 }
}

/// A LayerNorm's parameters.
#[derive(Clone, Copy)]
pub struct NormWeights<'a> {
    pub weight: &'a [f32],
    pub bias: &'a [f32],
    pub eps: f32,
}

impl NormWeights<'_> {
    /// `out = LayerNorm(x + residual)`.
    fn rows(&self, x: &[f32], residual: &[f32], out: &mut [f32]) {
        layer_norm_rows(x, Some(residual), self.weight, self.bias, self.eps, out);
    }
}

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
    let rows = chunk_rows(&network);
    let chunk = |index: usize, out: &mut [f32]| {
        let (first, len) = (index * rows, out.len());
        let src = &src[first * d..][..len];
        with_scratch(&FIRST, len, |a| {
            with_scratch(&SECOND, len, |b| {
                a.iter_mut().zip(src).zip(&pos[first * d..]).for_each(|((q, s), p)| *q = s + p);
                attention.chunk(first, a, b);
                weights.norm1.rows(src, b, a);
                network.rows(a, b);
                weights.norm2.rows(a, b, out);
            })
        })
    };
    // SAFETY: the second norm writes every value of its rows.
    profile::stage("encoder > attention, norms, feed-forward (fused)", || unsafe { par_overwrite(tokens * d, rows * d, chunk) })
}
