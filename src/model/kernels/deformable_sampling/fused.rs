//! The attention a chunk of queries at a time, for inference on CPU (the
//! encoder layer's fused kernel, [`crate::model::kernels::encoder_layer`]):
//! the value projection writes each chunk's rows straight into the head
//! planes the sampling reads; then a chunk's queries get their sampling
//! offsets and attention logits, every head's samples and the output
//! projection, all in the thread's buffers.
//!
//! Layer by layer, the offsets and logits of all queries (220 MB a layer at
//! 1024 px), the sampled values and the projected values (58 MB each) were
//! written to memory, read back from it, and held at the encoder's memory
//! peak; the values also took a transpose of their own into head planes.
use std::cell::Cell;

use super::forward::{head_planes, sample_rows, HeadPlanes, HeadSampler};
use super::DeformableLayout;
use crate::buffers::with_scratch;
use crate::gemm::{Gemm, LinearWeights, Prepared};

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

/// A layer's attention over one input, ready for chunks of queries: the
/// value planes computed, the other layers prepared.
pub struct Attention<'a> {
    layout: &'a DeformableLayout,
    /// Channels of a token (all heads).
    d: usize,
    planes: HeadPlanes,
    refs: Vec<[f32; 2]>,
    starts: Vec<usize>,
    offsets: Prepared<'a>,
    logits: Prepared<'a>,
    output: Prepared<'a>,
}

impl<'a> Attention<'a> {
    /// The value projection of `input` (`[tokens, d]`) into head planes;
    /// every product on `gemm`.
    pub fn new(gemm: Gemm, input: &[f32], layers: &AttentionLayers<'a>, layout: &'a DeformableLayout) -> Self {
        let tokens = layout.tokens();
        let d = input.len() / tokens;
        assert!(d * tokens == input.len() && d.is_multiple_of(layout.heads), "deformable attention: input size");
        let value = Prepared::new(layers.value, tokens, gemm);
        let planes = head_planes(tokens, layout.heads, d / layout.heads, |first, rows| value.rows(&input[first * d..][..rows.len()], rows));
        Self {
            layout,
            d,
            planes,
            refs: layout.reference_points(),
            starts: layout.level_starts(),
            offsets: Prepared::new(layers.offsets, tokens, gemm),
            logits: Prepared::new(layers.logits, tokens, gemm),
            output: Prepared::new(layers.output, tokens, gemm),
        }
    }

    /// Every token's normalised reference point.
    pub fn reference_points(&self) -> &[[f32; 2]] {
        &self.refs
    }

    /// `output(sample(offsets(query), softmax(logits(query))))` for the
    /// queries whose rows `query` holds and whose reference points `refs`
    /// starts with, into `out`, on this thread.
    pub fn chunk(&self, refs: &[[f32; 2]], query: &[f32], out: &mut [f32]) {
        let layout = self.layout;
        let (heads, samples) = (layout.heads, layout.heads * layout.levels() * layout.points);
        let (d, head_dim) = (self.d, self.d / heads);
        let rows = out.len() / d;
        with_scratch(&OFFSETS, rows * samples * 2, |offsets| {
            with_scratch(&LOGITS, rows * samples, |logits| {
                with_scratch(&SAMPLED, rows * d, |sampled| {
                    self.offsets.rows(query, offsets);
                    self.logits.rows(query, logits);
                    for h in 0..heads {
                        let head = HeadSampler { layout, starts: &self.starts, plane: self.planes.plane(h), head_dim, head: h };
                        sample_rows(&head, sampled, refs, offsets, logits);
                    }
                    self.output.rows(sampled, out);
                })
            })
        })
    }
}
