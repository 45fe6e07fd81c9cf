//! The whole attention layer a chunk of queries at a time, for inference
//! on CPU: the value projection writes each chunk's rows straight into the
//! head planes the sampling reads; then each task computes its queries'
//! sampling offsets and attention logits, samples every head, and applies
//! the output projection, all in its thread's buffers.
//!
//! Layer by layer, the offsets and logits of all queries (220 MB a layer at
//! 1024 px), the sampled values and the projected values (58 MB each) were
//! written to memory, read back from it, and held at the encoder's memory
//! peak; the values also took a transpose of their own into head planes.
use std::cell::Cell;

use super::forward::{head_planes, sample_rows, HeadSampler, QUERY_CHUNK};
use super::DeformableLayout;
use crate::gemm::{LinearWeights, Prepared};
use crate::model::kernels::{par_overwrite, with_scratch};

/// The four linear layers of the attention: `value` (`d` to `d`),
/// `offsets` (`d` to `heads * levels * points * 2`), `logits` (`d` to
/// `heads * levels * points`) and `output` (`d` to `d`).
pub struct AttentionLayers<'a> {
    pub value: LinearWeights<'a>,
    pub offsets: LinearWeights<'a>,
    pub logits: LinearWeights<'a>,
    pub output: LinearWeights<'a>,
}

thread_local! {
    static OFFSETS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    static LOGITS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
    static SAMPLED: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// `output(sample(value(input), offsets(query), softmax(logits(query))))`
/// over the `[tokens, d]` rows of `query` and `input`.
pub fn attend(query: &[f32], input: &[f32], layers: &AttentionLayers, layout: &DeformableLayout) -> Vec<f32> {
    let tokens = layout.tokens();
    let d = input.len() / tokens;
    let (heads, head_dim, samples) = (layout.heads, d / layout.heads, layout.heads * layout.levels() * layout.points);
    assert!(query.len() == tokens * d && head_dim * heads == d, "deformable attention: query or input size");
    let value = Prepared::new(layers.value, tokens);
    let planes = head_planes(tokens, heads, head_dim, |first, rows| value.rows(&input[first * d..][..rows.len()], rows));
    let (refs, starts) = (layout.reference_points(), layout.level_starts());
    let (offsets, logits, output) = (Prepared::new(layers.offsets, tokens), Prepared::new(layers.logits, tokens), Prepared::new(layers.output, tokens));
    let chunk = |index: usize, out: &mut [f32]| {
        let (first, rows) = (index * QUERY_CHUNK, out.len() / d);
        let query = &query[first * d..(first + rows) * d];
        with_scratch(&OFFSETS, rows * samples * 2, |chunk_offsets| {
            with_scratch(&LOGITS, rows * samples, |chunk_logits| {
                with_scratch(&SAMPLED, rows * d, |sampled| {
                    offsets.rows(query, chunk_offsets);
                    logits.rows(query, chunk_logits);
                    for h in 0..heads {
                        let head = HeadSampler { layout, starts: &starts, plane: planes.plane(h), head_dim, head: h };
                        sample_rows(&head, first, sampled, &refs, chunk_offsets, chunk_logits);
                    }
                    output.rows(sampled, out);
                })
            })
        })
    };
    // SAFETY: the output projection writes every value of its rows.
    unsafe { par_overwrite(tokens * d, QUERY_CHUNK * d, chunk) }
}
