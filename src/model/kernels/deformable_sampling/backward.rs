//! The CPU backward kernel: given `dL/dout`, the gradients of the values,
//! of the offsets (through the bilinear weights; the floor has none, as in
//! grid_sample) and of the logits (through the softmax).
//!
//! Heads run in parallel: a head owns its value plane, its offsets and its
//! logits, so its scatter into the value gradient needs no synchronisation.
//! Each head reads its offsets, logits and `dL/dout` as planes of its own
//! (copied out of the `[tokens, heads, ...]` layouts once), so that its pass
//! over the queries reads memory in order rather than at the stride of all
//! heads.
use rayon::prelude::*;

use super::forward::{head_major, softmax_into, HeadSampler, Inputs, SampleLevels};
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

/// One head's offsets `[tokens, samples * 2]`, logits `[tokens, samples]`
/// and `dL/dout` `[tokens, head_dim]`.
struct HeadInputs<'a> {
    offsets: &'a [f32],
    logits: &'a [f32],
    grad_out: &'a [f32],
}

/// `grad_out`: `dL/dout`, `[tokens, d]`.
pub(super) fn backward(inputs: &Inputs, grad_out: &[f32]) -> Gradients {
    let (tokens, head_dim, heads, samples) = (inputs.tokens(), inputs.head_dim(), inputs.layout.heads, inputs.samples());
    let planes = head_major(inputs.value, tokens, heads, head_dim);
    let offsets = head_major(inputs.offsets, tokens, heads, samples * 2);
    let logits = head_major(inputs.logits, tokens, heads, samples);
    let grads_out = head_major(grad_out, tokens, heads, head_dim);
    let starts = inputs.layout.level_starts();
    let sampler = |h| HeadSampler { layout: inputs.layout, starts: &starts, plane: planes.plane(h), head_dim, head: h };
    // The same for every head.
    let bases = SampleLevels::new(&sampler(0)).pixel_bases(&inputs.layout.reference_points());
    let per_head: Vec<HeadGradients> = (0..heads)
        .into_par_iter()
        .map(|h| {
            let own = HeadInputs { offsets: offsets.plane(h), logits: logits.plane(h), grad_out: grads_out.plane(h) };
            head_backward(&sampler(h), &bases, &own, tokens, samples)
        })
        .collect();
    interleave_heads(&per_head, tokens, head_dim, samples)
}

multiversion! {
    fn head_backward(head: &HeadSampler, bases: &[f32], own: &HeadInputs, tokens: usize, lp: usize) -> HeadGradients {
        match head.head_dim {
            8 => head_backward_with::<8>(head, bases, own, tokens, lp),
            16 => head_backward_with::<16>(head, bases, own, tokens, lp),
            32 => head_backward_with::<32>(head, bases, own, tokens, lp),
            hd if hd % 8 == 0 => head_backward_with::<8>(head, bases, own, tokens, lp),
            _ => head_backward_with::<1>(head, bases, own, tokens, lp),
        }
    }
}

/// One head's gradients, `B` channels at a time (the whole head for the
/// common head sizes, so that a sample's sums live in registers).
#[inline(always)]
fn head_backward_with<const B: usize>(head: &HeadSampler, bases: &[f32], own: &HeadInputs, tokens: usize, lp: usize) -> HeadGradients {
    let hd = head.head_dim;
    let mut grads = HeadGradients { value: vec![0f32; tokens * hd], offsets: vec![0f32; tokens * lp * 2], logits: vec![0f32; tokens * lp] };
    let mut weights = vec![0f32; lp];
    let mut taps = BackwardTaps::new(head);
    for q in 0..tokens {
        let in_block = q % QUERY_BLOCK;
        if in_block == 0 {
            let samples = 2 * lp * QUERY_BLOCK.min(tokens - q);
            taps.locate(&bases[q * lp * 2..][..samples], &own.offsets[q * lp * 2..][..samples]);
        }
        softmax_into(&own.logits[q * lp..(q + 1) * lp], &mut weights);
        let g = &own.grad_out[q * hd..(q + 1) * hd];
        taps.products.iter_mut().for_each(|p| *p = [[0.0; 8]; 3]);
        for (block, g) in g.chunks_exact(B).enumerate() {
            taps.accumulate::<B>(head.plane, &mut grads.value, in_block * lp, block * B, g, &weights);
        }
        simd::row_sums8(taps.products.as_flattened(), taps.sums.as_flattened_mut());
        let d_offsets = &mut grads.offsets[q * lp * 2..(q + 1) * lp * 2];
        for ((d_xy, w), [_, dx, dy]) in d_offsets.chunks_exact_mut(2).zip(&weights).zip(&taps.sums) {
            d_xy.copy_from_slice(&[w * dx, w * dy]);
        }
        // Softmax: dL/dz_k = w_k (dL/dw_k - sum_j w_j dL/dw_j).
        let mean: f32 = weights.iter().zip(&taps.sums).map(|(w, s)| w * s[0]).sum();
        for ((dz, w), s) in grads.logits[q * lp..(q + 1) * lp].iter_mut().zip(&weights).zip(&taps.sums) {
            *dz = w * (s[0] - mean);
        }
    }
    grads
}

/// Queries whose samples [`BackwardTaps::locate`] finds in one loop: a
/// query's 20 samples alone left 4 to a scalar tail, which took as long as
/// the 16 in vectors.
const QUERY_BLOCK: usize = 32;

/// The bilinear corners of a block of queries' samples for the backward
/// pass: located for all samples in one loop (which vectorises, as the
/// forward pass's taps do), then read query by query, sample by sample.
struct BackwardTaps {
    levels: SampleLevels,
    at: [Vec<u32>; 4],
    /// Per corner: its bilinear weight and that weight's derivatives with
    /// respect to the sample's x and y.
    weight: [Vec<f32>; 4],
    d_dx: [Vec<f32>; 4],
    d_dy: [Vec<f32>; 4],
    /// Per sample: `dL/d(attention weight)`, and `dL/dx`, `dL/dy` before
    /// the attention weight's factor.
    sums: Vec<[f32; 3]>,
    /// Per sample: the three sums' terms, `g` times the corners' sum
    /// weighted by the bilinear weights and their x and y derivatives, in
    /// eight lanes (channel `i` in lane `i % 8`), summed across the lanes
    /// for all samples at once ([`simd::row_sums8`]).
    products: Vec<[[f32; 8]; 3]>,
}

impl BackwardTaps {
    fn new(head: &HeadSampler) -> Self {
        let levels = SampleLevels::repeated(head, QUERY_BLOCK);
        let (n, lp) = (levels.len(), levels.len() / QUERY_BLOCK);
        let zeros = || std::array::from_fn(|_| vec![0f32; n]);
        Self {
            at: std::array::from_fn(|_| vec![0; n]),
            weight: zeros(),
            d_dx: zeros(),
            d_dy: zeros(),
            sums: vec![[0.0; 3]; lp],
            products: vec![[[0.0; 8]; 3]; lp],
            levels,
        }
    }

    /// The samples of a block of queries, with their [`pixel_bases`]
    /// (`[samples, 2]`, as `offsets`). Two loops over the samples, each
    /// locating them afresh: with the sixteen outputs in one loop it did
    /// not vectorise.
    ///
    /// [`pixel_bases`]: SampleLevels::pixel_bases
    #[inline(always)]
    fn locate(&mut self, bases: &[f32], offsets: &[f32]) {
        let n = offsets.len() / 2;
        let (levels, bases, offsets) = (self.levels.view_of(n), &bases[..2 * n], &offsets[..2 * n]);
        let pixel = |k: usize| (bases[2 * k] + offsets[2 * k], bases[2 * k + 1] + offsets[2 * k + 1]);
        let [a0, a1, a2, a3] = &mut self.at;
        let (a0, a1, a2, a3) = (&mut a0[..n], &mut a1[..n], &mut a2[..n], &mut a3[..n]);
        let [w0, w1, w2, w3] = &mut self.weight;
        let (w0, w1, w2, w3) = (&mut w0[..n], &mut w1[..n], &mut w2[..n], &mut w3[..n]);
        for k in 0..n {
            let (x, y) = pixel(k);
            let c = levels.corners_at(k, x, y);
            [a0[k], a1[k], a2[k], a3[k]] = c.at;
            [w0[k], w1[k], w2[k], w3[k]] = c.weights();
        }
        let [x0, x1, x2, x3] = &mut self.d_dx;
        let (x0, x1, x2, x3) = (&mut x0[..n], &mut x1[..n], &mut x2[..n], &mut x3[..n]);
        let [y0, y1, y2, y3] = &mut self.d_dy;
        let (y0, y1, y2, y3) = (&mut y0[..n], &mut y1[..n], &mut y2[..n], &mut y3[..n]);
        for k in 0..n {
            let (x, y) = pixel(k);
            let c = levels.corners_at(k, x, y);
            let ([wx0, wx1], [wy0, wy1], [dx0, dx1], [dy0, dy1]) = (c.wx, c.wy, c.dwx, c.dwy);
            [x0[k], x1[k], x2[k], x3[k]] = [dx0 * wy0, dx1 * wy0, dx0 * wy1, dx1 * wy1];
            [y0[k], y1[k], y2[k], y3[k]] = [wx0 * dy0, wx1 * dy0, wx0 * dy1, wx1 * dy1];
        }
    }

    /// Channels `from..from + B` of the samples from `first` on of one
    /// query: adds `g` times the corners' sums weighted by their weights
    /// and derivatives to the sample's products, and scatters `g` times the
    /// attention-weighted bilinear weight into the value gradient.
    #[inline(always)]
    // k indexes the corner arrays at once; i the lanes of four rows.
    #[allow(clippy::needless_range_loop)]
    fn accumulate<const B: usize>(
        &mut self,
        plane: &[f32],
        value_grad: &mut [f32],
        first: usize,
        from: usize,
        g: &[f32],
        attention: &[f32],
    ) {
        let (n, head_dim) = (self.products.len(), self.levels.head_dim as usize);
        let len = self.levels.tokens * head_dim;
        assert!(from + B <= head_dim && plane.len() >= len && value_grad.len() >= len && g.len() == B && attention.len() >= n);
        let g: &[f32; B] = g.try_into().expect("B channels");
        let at = query_of(&self.at, first, n);
        let (weight, d_dx, d_dy) = (query_of(&self.weight, first, n), query_of(&self.d_dx, first, n), query_of(&self.d_dy, first, n));
        for (k, products) in self.products[..n].iter_mut().enumerate() {
            let corners: [usize; 4] = std::array::from_fn(|c| at[c][k] as usize + from);
            // SAFETY: `locate` clamps every corner onto its level, so its
            // token is below `self.levels.tokens`, and `from + B <= head_dim`.
            let rows = corners.map(|start| unsafe { plane.get_unchecked(start..).get_unchecked(..B) });
            let (mut w, mut x, mut y) = ([0f32; B], [0f32; B], [0f32; B]);
            for i in 0..B {
                for c in 0..4 {
                    w[i] = weight[c][k].mul_add(rows[c][i], w[i]);
                    x[i] = d_dx[c][k].mul_add(rows[c][i], x[i]);
                    y[i] = d_dy[c][k].mul_add(rows[c][i], y[i]);
                }
            }
            for (lanes, v) in products.iter_mut().zip([w, x, y]) {
                let product = simd::lane_products8(g, &v);
                lanes.iter_mut().zip(product).for_each(|(l, p)| *l += p);
            }
            for (c, &start) in corners.iter().enumerate() {
                let scale = attention[k] * weight[c][k];
                // SAFETY: as above; the value gradient has the plane's length.
                let row = unsafe { value_grad.get_unchecked_mut(start..).get_unchecked_mut(..B) };
                for i in 0..B {
                    row[i] = scale.mul_add(g[i], row[i]);
                }
            }
        }
    }
}

/// The `n` samples from `first` on of each corner's array.
#[inline(always)]
fn query_of<T>(corners: &[Vec<T>; 4], first: usize, n: usize) -> [&[T]; 4] {
    corners.each_ref().map(|t| &t[first..first + n])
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
