//! The CPU backward kernel: given `dL/dout`, the gradients of the values,
//! of the offsets (through the bilinear weights; the floor has none, as in
//! grid_sample) and of the logits (through the softmax).
//!
//! Heads run in parallel: a head owns its value plane, its offsets and its
//! logits, so its scatter into the value gradient needs no synchronisation.
use rayon::prelude::*;

use super::forward::{bilinear_corners, head_major, pixel, softmax_into, HeadSampler, Inputs};
use crate::simd::{self, multiversion};

/// Gradients of the three inputs, in their layouts.
pub(super) struct Gradients {
    pub value: Vec<f32>,
    pub offsets: Vec<f32>,
    pub logits: Vec<f32>,
}

/// One head's gradients: `value` `[tokens, head_dim]`, `offsets`
/// `[tokens, samples * 2]`, `logits` `[tokens, samples]`.
struct HeadGradients {
    value: Vec<f32>,
    offsets: Vec<f32>,
    logits: Vec<f32>,
}

/// `grad_out`: `dL/dout`, `[tokens, d]`.
pub(super) fn backward(inputs: &Inputs, grad_out: &[f32]) -> Gradients {
    let (tokens, head_dim, heads) = (inputs.tokens(), inputs.head_dim(), inputs.layout.heads);
    let planes = head_major(inputs.value, tokens, heads, head_dim);
    let refs = inputs.layout.reference_points();
    let starts = inputs.layout.level_starts();
    let per_head: Vec<HeadGradients> = (0..heads)
        .into_par_iter()
        .map(|h| {
            let plane = planes.plane(h);
            let head = HeadSampler { layout: inputs.layout, starts: &starts, plane, head_dim, head: h };
            head_backward(&head, &refs, inputs, grad_out)
        })
        .collect();
    interleave_heads(&per_head, tokens, head_dim, inputs.samples())
}

multiversion! {
    fn head_backward(head: &HeadSampler, refs: &[[f32; 2]], inputs: &Inputs, grad_out: &[f32]) -> HeadGradients {
        let (tokens, d, hd, lp) = (inputs.tokens(), inputs.d(), head.head_dim, inputs.samples());
        let points = head.layout.points;
        let mut grads = HeadGradients { value: vec![0f32; tokens * hd], offsets: vec![0f32; tokens * lp * 2], logits: vec![0f32; tokens * lp] };
        let mut weights = vec![0f32; lp];
        let mut d_weights = vec![0f32; lp];
        for q in 0..tokens {
            let at = (q * head.layout.heads + head.head) * lp;
            softmax_into(&inputs.logits[at..at + lp], &mut weights);
            let g = &grad_out[q * d + head.head * hd..][..hd];
            let offsets = &inputs.offsets[at * 2..(at + lp) * 2];
            let d_offsets = &mut grads.offsets[q * lp * 2..(q + 1) * lp * 2];
            for (l, &shape) in head.layout.shapes.iter().enumerate() {
                let level = head.level(l);
                let level_grad = &mut grads.value[head.starts[l] * hd..];
                for p in 0..points {
                    let k = l * points + p;
                    let (x, y) = pixel(refs[q], (shape.1 as f32, shape.0 as f32), offsets, k);
                    let (mut dot, mut dx, mut dy) = (0f32, 0f32, 0f32);
                    for c in bilinear_corners(shape, x, y).into_iter().flatten() {
                        let v = &level[c.token * hd..(c.token + 1) * hd];
                        let gv = simd::dot(g, v);
                        dot += c.weight * gv;
                        dx += c.d_dx * gv;
                        dy += c.d_dy * gv;
                        let w = weights[k] * c.weight;
                        for (dv, gi) in level_grad[c.token * hd..(c.token + 1) * hd].iter_mut().zip(g) {
                            *dv = w.mul_add(*gi, *dv);
                        }
                    }
                    d_weights[k] = dot;
                    d_offsets[2 * k] = weights[k] * dx;
                    d_offsets[2 * k + 1] = weights[k] * dy;
                }
            }
            // Softmax: dL/dz_k = w_k (dL/dw_k - sum_j w_j dL/dw_j).
            let mean: f32 = weights.iter().zip(&d_weights).map(|(w, dw)| w * dw).sum();
            for ((dz, w), dw) in grads.logits[q * lp..(q + 1) * lp].iter_mut().zip(&weights).zip(&d_weights) {
                *dz = w * (dw - mean);
            }
        }
        grads
    }
}

/// Per-head gradients back to the inputs' `[tokens, heads, ...]` layouts.
fn interleave_heads(per_head: &[HeadGradients], tokens: usize, head_dim: usize, samples: usize) -> Gradients {
    let heads = per_head.len();
    let interleave = |width: usize, part: fn(&HeadGradients) -> &[f32]| {
        let mut out = vec![0f32; tokens * heads * width];
        out.par_chunks_mut(heads * width).enumerate().for_each(|(t, row)| {
            for (h, g) in per_head.iter().enumerate() {
                row[h * width..(h + 1) * width].copy_from_slice(&part(g)[t * width..(t + 1) * width]);
            }
        });
        out
    };
    Gradients {
        value: interleave(head_dim, |g| &g.value),
        offsets: interleave(samples * 2, |g| &g.offsets),
        logits: interleave(samples, |g| &g.logits),
    }
}
