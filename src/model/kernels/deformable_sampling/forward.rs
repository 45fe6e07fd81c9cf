//! The CPU forward kernel: head by head (so that one head's value plane,
//! tokens x head_dim, stays in cache), queries in parallel chunks; softmax,
//! sampling locations and bilinear taps fused, with no allocation per query.
use rayon::prelude::*;

use super::DeformableLayout;
use crate::simd::{exp, multiversion};

/// Slices of one call, row-major: `value` `[tokens, heads * head_dim]`,
/// `offsets` `[tokens, heads * levels * points * 2]` (pixels of each level),
/// `logits` `[tokens, heads * levels * points]` (before the softmax).
pub(super) struct Inputs<'a> {
    pub layout: &'a DeformableLayout,
    pub value: &'a [f32],
    pub offsets: &'a [f32],
    pub logits: &'a [f32],
}

impl Inputs<'_> {
    pub fn tokens(&self) -> usize {
        self.layout.tokens()
    }

    pub fn d(&self) -> usize {
        self.value.len() / self.tokens()
    }

    pub fn head_dim(&self) -> usize {
        self.d() / self.layout.heads
    }

    /// Samples per query and head (`levels * points`).
    pub fn samples(&self) -> usize {
        self.layout.levels() * self.layout.points
    }
}

/// The sampled values, `[tokens, d]`.
pub(super) fn forward(inputs: &Inputs) -> Vec<f32> {
    let (tokens, d, head_dim) = (inputs.tokens(), inputs.d(), inputs.head_dim());
    let planes = head_major(inputs.value, tokens, inputs.layout.heads, head_dim);
    let refs = inputs.layout.reference_points();
    let starts = inputs.layout.level_starts();
    let mut out = vec![0f32; tokens * d];
    for (h, plane) in planes.chunks_exact(tokens * head_dim).enumerate() {
        let head = HeadSampler { layout: inputs.layout, starts: &starts, plane, head_dim, head: h };
        out.par_chunks_mut(d * QUERY_CHUNK).enumerate().for_each(|(chunk, rows)| {
            sample_rows(&head, chunk * QUERY_CHUNK, rows, &refs, inputs.offsets, inputs.logits);
        });
    }
    out
}

const QUERY_CHUNK: usize = 256;

/// `[tokens, heads, head_dim]` to `[heads, tokens, head_dim]`.
pub(super) fn head_major(v: &[f32], tokens: usize, heads: usize, head_dim: usize) -> Vec<f32> {
    let mut out = vec![0f32; v.len()];
    out.par_chunks_mut(tokens * head_dim).enumerate().for_each(|(h, plane)| {
        for t in 0..tokens {
            let src = &v[(t * heads + h) * head_dim..][..head_dim];
            plane[t * head_dim..(t + 1) * head_dim].copy_from_slice(src);
        }
    });
    out
}

/// Reads one head's samples for a range of queries.
pub(super) struct HeadSampler<'a> {
    pub layout: &'a DeformableLayout,
    pub starts: &'a [usize],
    /// This head's values, `[tokens, head_dim]`.
    pub plane: &'a [f32],
    pub head_dim: usize,
    pub head: usize,
}

multiversion! {
    /// Fill one head's columns of the output rows of queries `first..`
    /// (compiled per instruction set as a whole, so that the taps inline).
    fn sample_rows(head: &HeadSampler, first: usize, rows: &mut [f32], refs: &[[f32; 2]], offsets: &[f32], logits: &[f32]) {
        match head.head_dim {
            8 => sample_rows_with::<8>(head, first, rows, refs, offsets, logits),
            16 => sample_rows_with::<16>(head, first, rows, refs, offsets, logits),
            32 => sample_rows_with::<32>(head, first, rows, refs, offsets, logits),
            64 => sample_rows_with::<64>(head, first, rows, refs, offsets, logits),
            _ => sample_rows_with::<0>(head, first, rows, refs, offsets, logits),
        }
    }
}

/// `HD` is the head dimension when it is one of the common sizes (the
/// accumulator then lives in registers), 0 for any other size.
#[inline(always)]
fn sample_rows_with<const HD: usize>(head: &HeadSampler, first: usize, rows: &mut [f32], refs: &[[f32; 2]], offsets: &[f32], logits: &[f32]) {
    let d = head.head_dim * head.layout.heads;
    let lp = head.layout.levels() * head.layout.points;
    let mut weights = vec![0f32; lp];
    let mut acc = vec![0f32; head.head_dim];
    for (i, row) in rows.chunks_exact_mut(d).enumerate() {
        let q = first + i;
        let at = (q * head.layout.heads + head.head) * lp;
        softmax_into(&logits[at..at + lp], &mut weights);
        let dst = &mut row[head.head * head.head_dim..(head.head + 1) * head.head_dim];
        if HD == 0 {
            acc.fill(0.0);
            head.accumulate(refs[q], &offsets[at * 2..(at + lp) * 2], &weights, &mut acc);
            dst.copy_from_slice(&acc);
        } else {
            let mut fixed = [0f32; HD];
            head.accumulate(refs[q], &offsets[at * 2..(at + lp) * 2], &weights, &mut fixed);
            dst.copy_from_slice(&fixed);
        }
    }
}

impl HeadSampler<'_> {
    /// Pixel `(x, y)` of sample `k` (level `l`, point `p`) on its level:
    /// `(ref + offset / W) * W - 0.5`, without the division.
    #[inline(always)]
    pub fn pixel(&self, reference: [f32; 2], (lh, lw): (usize, usize), offsets: &[f32], k: usize) -> (f32, f32) {
        (reference[0] * lw as f32 - 0.5 + offsets[2 * k], reference[1] * lh as f32 - 0.5 + offsets[2 * k + 1])
    }

    /// This head's values of level `l`, `[H_l * W_l, head_dim]`.
    #[inline(always)]
    pub fn level(&self, l: usize) -> &[f32] {
        let (lh, lw) = self.layout.shapes[l];
        &self.plane[self.starts[l] * self.head_dim..(self.starts[l] + lh * lw) * self.head_dim]
    }

    #[inline(always)]
    fn accumulate(&self, reference: [f32; 2], offsets: &[f32], weights: &[f32], acc: &mut [f32]) {
        let points = self.layout.points;
        for (l, &shape) in self.layout.shapes.iter().enumerate() {
            let level = self.level(l);
            for p in 0..points {
                let k = l * points + p;
                let (x, y) = self.pixel(reference, shape, offsets, k);
                for c in bilinear_corners(shape, x, y).into_iter().flatten() {
                    let w = weights[k] * c.weight;
                    let hd = acc.len();
                    for (a, v) in acc.iter_mut().zip(&level[c.token * hd..(c.token + 1) * hd]) {
                        *a = w.mul_add(*v, *a);
                    }
                }
            }
        }
    }
}

/// One bilinear corner of a sample: its token on the level, its weight,
/// and the weight's derivatives along x and y (for the backward pass).
#[derive(Clone, Copy)]
pub(super) struct Corner {
    pub token: usize,
    pub weight: f32,
    pub d_dx: f32,
    pub d_dy: f32,
}

/// The four bilinear corners of pixel `(x, y)`, `None` for a corner outside
/// the map (zero padding).
#[inline(always)]
pub(super) fn bilinear_corners((lh, lw): (usize, usize), x: f32, y: f32) -> [Option<Corner>; 4] {
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let (cx, cy) = (x0 as i64, y0 as i64);
    let corner = |px: i64, py: i64, wx: f32, wy: f32, sx: f32, sy: f32| {
        (px >= 0 && py >= 0 && px < lw as i64 && py < lh as i64)
            .then(|| Corner { token: py as usize * lw + px as usize, weight: wx * wy, d_dx: sx * wy, d_dy: wx * sy })
    };
    // Along each axis the weight is `1 - t` (derivative -1) or `t` (derivative 1).
    [
        corner(cx, cy, 1.0 - tx, 1.0 - ty, -1.0, -1.0),
        corner(cx + 1, cy, tx, 1.0 - ty, 1.0, -1.0),
        corner(cx, cy + 1, 1.0 - tx, ty, -1.0, 1.0),
        corner(cx + 1, cy + 1, tx, ty, 1.0, 1.0),
    ]
}

#[inline(always)]
pub(super) fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, |m, l| if l > m { l } else { m });
    let mut sum = 0.0;
    for (o, l) in out.iter_mut().zip(logits) {
        *o = exp(l - max);
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}
