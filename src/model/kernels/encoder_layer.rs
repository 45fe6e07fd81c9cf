//! One post-norm encoder layer for inference on CPU, a chunk of queries at
//! a time from the sampling on: once the value planes of the layer's input
//! exist, everything else a query needs is its own row, so each task takes
//! the feed-forward's task of rows (512 on the `gemm` crate, 128 on AMX)
//! through the query sum, the attention, the first residual norm, the
//! feed-forward network and the second residual norm in its thread's
//! buffers, and overwrites its rows with the layer's output.
//!
//! Step by step, the query, the attention output, the first norm's output
//! and the feed-forward's output (58 MB each a layer at 1024 px) were
//! each written to fresh memory and read back.
use std::cell::Cell;

use rayon::prelude::*;

use super::deformable_sampling::{Attention, AttentionLayers, DeformableLayout};
use super::layer_norm::NormWeights;
use crate::buffers::with_scratch;
use crate::gemm::{ChainedLinears, Gemm, LinearWeights, RowsOp};
use crate::profile;

/// A layer's weights: `norm1(src + attention(src + pos, src))`, then
/// `norm2(x + linear2(activation(linear1(x))))`.
pub struct EncoderLayerWeights<'a> {
    pub attention: AttentionLayers<'a>,
    pub norm1: NormWeights<'a>,
    pub linear1: LinearWeights<'a>,
    pub activation: RowsOp<'a>,
    pub linear2: LinearWeights<'a>,
    pub norm2: NormWeights<'a>,
}

thread_local! {
    /// Each thread's two chunk buffers: the query, then the first norm's
    /// output; the attention's output, then the feed-forward's.
    static FIRST: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    static SECOND: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// The layer over `tokens` (`[tokens, d]`, all levels, with `pos` of the
/// same size), in place: every row becomes the layer's output, or, given
/// `only` (ascending token indices), those rows alone, the others keeping
/// the layer's input. The value planes always cover every token, since any
/// query may sample any of them; once they exist a query needs only its
/// own row, so each chunk overwrites its rows with its output (a layer's
/// output of 58 MB at 1024 px no longer sits beside its input). Every
/// product runs on `gemm`.
pub fn encoder_layer(
    gemm: Gemm,
    tokens: &mut [f32],
    pos: &[f32],
    weights: &EncoderLayerWeights,
    layout: &DeformableLayout,
    only: Option<&[usize]>,
) {
    let n = layout.tokens();
    let d = tokens.len() / n;
    assert!(tokens.len() == n * d && pos.len() == tokens.len(), "encoder layer: tokens or pos size");
    let attention = profile::stage("encoder > value projection", || Attention::new(gemm, tokens, &weights.attention, layout));
    let network = ChainedLinears::new(weights.linear1, weights.activation, weights.linear2, n, gemm);
    let rows = network.task_rows(n);
    // The rest of the layer for the queries whose rows `x` holds (and then
    // their outputs), with their `pos` rows and reference points.
    let queries = |x: &mut [f32], pos: &[f32], refs: &[[f32; 2]]| {
        let len = x.len();
        with_scratch(&FIRST, len, |a| {
            with_scratch(&SECOND, len, |b| {
                a.iter_mut().zip(x.iter()).zip(pos).for_each(|((q, s), p)| *q = s + p);
                attention.chunk(refs, a, b);
                weights.norm1.rows(x, Some(b), a);
                network.rows(a, b);
                weights.norm2.rows(a, Some(b), x);
            })
        })
    };
    profile::stage("encoder > attention, norms, feed-forward (fused)", || match only {
        None => tokens.par_chunks_mut(rows * d).enumerate().for_each(|(index, x)| {
            let first = index * rows;
            queries(x, &pos[first * d..][..x.len()], &attention.reference_points()[first..]);
        }),
        Some(only) => {
            let gather = |ids: &[usize], x: &[f32]| ids.iter().flat_map(|&t| &x[t * d..(t + 1) * d]).copied().collect::<Vec<f32>>();
            let chunks: Vec<Vec<f32>> = only
                .par_chunks(rows)
                .map(|ids| {
                    let refs: Vec<[f32; 2]> = ids.iter().map(|&t| attention.reference_points()[t]).collect();
                    let mut x = gather(ids, tokens);
                    queries(&mut x, &gather(ids, pos), &refs);
                    x
                })
                .collect();
            for (&t, row) in only.iter().zip(chunks.iter().flat_map(|c| c.chunks_exact(d))) {
                tokens[t * d..(t + 1) * d].copy_from_slice(row);
            }
        }
    })
}
