//! The CPU forward kernel: head by head (so that one head's value plane,
//! tokens x head_dim, stays in cache), queries in parallel chunks; softmax,
//! sampling locations and bilinear taps fused, with no allocation per query.
use std::cell::Cell;
use std::mem::MaybeUninit;

use rayon::prelude::*;

use super::DeformableLayout;
use crate::buffers::{line_slack, line_start, par_zeros, with_scratch};
use crate::simd::{exp, lane_max, lane_sum, multiversion, prefetch};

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
    let samples = inputs.layout.heads * inputs.samples();
    // The heads together write every value, each its head_dim columns of every row.
    let mut out = par_zeros(tokens * d);
    for h in 0..inputs.layout.heads {
        let head = HeadSampler { layout: inputs.layout, starts: &starts, plane: planes.plane(h), head_dim, head: h };
        out.par_chunks_mut(d * QUERY_CHUNK).enumerate().for_each(|(chunk, rows)| {
            let first = chunk * QUERY_CHUNK;
            let (offsets, logits) = (&inputs.offsets[first * samples * 2..], &inputs.logits[first * samples..]);
            sample_rows(&head, rows, &refs[first..], offsets, logits);
        });
    }
    out
}

const QUERY_CHUNK: usize = 256;

/// How many queries ahead a head's offsets and logits are prefetched: a
/// head reads 1/heads of each row, a stride the hardware does not follow.
const PREFETCH_QUERIES: usize = 4;

/// The values `[heads, tokens, head_dim]`, starting on a cache line, so
/// that a token's channels of one head (128 bytes for 32 channels) fill
/// whole lines: a gather then never loads across a line boundary.
pub(super) struct HeadPlanes {
    values: Vec<f32>,
    start: usize,
    plane: usize,
}

impl HeadPlanes {
    /// Head `h`'s values, `[tokens, head_dim]`.
    pub fn plane(&self, h: usize) -> &[f32] {
        &self.values[self.start + h * self.plane..][..self.plane]
    }
}

/// `[tokens, heads, head_dim]` to [`HeadPlanes`].
pub(super) fn head_major(v: &[f32], tokens: usize, heads: usize, head_dim: usize) -> HeadPlanes {
    head_planes(tokens, heads, head_dim, |first, rows| rows.copy_from_slice(&v[first * heads * head_dim..][..rows.len()]))
}

thread_local! {
    /// Each thread's chunk of token rows on their way to the head planes.
    static TOKEN_ROWS: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// [`HeadPlanes`] of the `tokens` rows (`heads * head_dim` values each)
/// that `rows(first, out)` writes, [`QUERY_CHUNK`] tokens at a time, into
/// its thread's buffer; each chunk is scattered to the planes while in
/// cache (the attention's value projection thus writes the planes directly).
pub(super) fn head_planes(tokens: usize, heads: usize, head_dim: usize, rows: impl Fn(usize, &mut [f32]) + Sync) -> HeadPlanes {
    let (d, slack) = (heads * head_dim, line_slack::<f32>());
    let len = tokens * d;
    let mut values: Vec<f32> = Vec::with_capacity(len + slack);
    let start = line_start(values.spare_capacity_mut());
    let (before, rest) = values.spare_capacity_mut()[..len + slack].split_at_mut(start);
    let (planes, after) = rest.split_at_mut(len);
    before.iter_mut().chain(after).for_each(|x| {
        x.write(0.0);
    });
    // Each task gets its chunk's part of every plane.
    let mut tasks: Vec<Vec<&mut [MaybeUninit<f32>]>> = (0..tokens.div_ceil(QUERY_CHUNK)).map(|_| Vec::with_capacity(heads)).collect();
    for plane in planes.chunks_mut(tokens * head_dim) {
        tasks.iter_mut().zip(plane.chunks_mut(QUERY_CHUNK * head_dim)).for_each(|(task, part)| task.push(part));
    }
    tasks.into_par_iter().enumerate().for_each(|(i, mut parts)| {
        with_scratch(&TOKEN_ROWS, parts[0].len() / head_dim * d, |chunk| {
            rows(i * QUERY_CHUNK, chunk);
            for (t, row) in chunk.chunks_exact(d).enumerate() {
                for (part, head) in parts.iter_mut().zip(row.chunks_exact(head_dim)) {
                    part[t * head_dim..(t + 1) * head_dim].iter_mut().zip(head).for_each(|(p, v)| {
                        p.write(*v);
                    });
                }
            }
        })
    });
    // SAFETY: the padding and every plane were written above.
    unsafe { values.set_len(len + slack) };
    HeadPlanes { values, start, plane: tokens * head_dim }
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
    /// Fill one head's columns of the output rows of a run of queries
    /// (compiled per instruction set as a whole, so that the taps inline);
    /// `refs`, `offsets` and `logits` start at the run's first query.
    pub(super) fn sample_rows(head: &HeadSampler, rows: &mut [f32], refs: &[[f32; 2]], offsets: &[f32], logits: &[f32]) {
        match head.head_dim {
            8 => sample_rows_with::<8>(head, rows, refs, offsets, logits),
            16 => sample_rows_with::<16>(head, rows, refs, offsets, logits),
            32 => sample_rows_with::<32>(head, rows, refs, offsets, logits),
            64 => sample_rows_with::<64>(head, rows, refs, offsets, logits),
            hd if hd % 8 == 0 => sample_rows_with::<8>(head, rows, refs, offsets, logits),
            _ => sample_rows_with::<1>(head, rows, refs, offsets, logits),
        }
    }
}

/// `B` channels at a time (the whole head for the common head sizes, so
/// that the sums live in registers).
#[inline(always)]
fn sample_rows_with<const B: usize>(head: &HeadSampler, rows: &mut [f32], refs: &[[f32; 2]], offsets: &[f32], logits: &[f32]) {
    let (hd, heads) = (head.head_dim, head.layout.heads);
    let lp = head.layout.levels() * head.layout.points;
    let mut weights = vec![0f32; lp];
    let mut taps = Taps::new(head);
    for (i, row) in rows.chunks_exact_mut(hd * heads).enumerate() {
        let at = (i * heads + head.head) * lp;
        let ahead = at + PREFETCH_QUERIES * heads * lp;
        if ahead + lp <= logits.len() {
            prefetch(&logits[ahead..ahead + lp]);
            prefetch(&offsets[ahead * 2..(ahead + lp) * 2]);
        }
        let normaliser = exponentials_into(&logits[at..at + lp], &mut weights);
        taps.locate(refs[i], &offsets[at * 2..(at + lp) * 2], &weights, normaliser);
        let dst = &mut row[head.head * hd..(head.head + 1) * hd];
        for (block, out) in dst.chunks_exact_mut(B).enumerate() {
            out.copy_from_slice(&taps.gather::<B>(head.plane, block * B));
        }
    }
}

/// Where each of a head's `levels * points` samples reads: its level's
/// size and first token, per sample, so that the loops that locate all
/// samples of a query at once vectorise.
pub(super) struct SampleLevels {
    /// Per sample: its level's width and height, the width as a token
    /// stride (converting the float in the loop kept it from vectorising),
    /// and the level's first token.
    width: Vec<f32>,
    height: Vec<f32>,
    row_width: Vec<u32>,
    start: Vec<u32>,
    /// Tokens of all levels: every corner's token is below it.
    pub tokens: usize,
    pub head_dim: u32,
}

/// One sample's four bilinear corners, in the order top-left, top-right,
/// bottom-left, bottom-right: where their values start on the head's plane
/// (token times channels), and along each axis the weights of the two
/// cells and the weights' derivatives with respect to the coordinate. A
/// corner outside the map gets weight and derivative 0 and a clamped
/// token, so that every sample takes the same branch-free path.
pub(super) struct SampleCorners {
    pub at: [u32; 4],
    pub wx: [f32; 2],
    pub wy: [f32; 2],
    pub dwx: [f32; 2],
    pub dwy: [f32; 2],
}

impl SampleCorners {
    /// The bilinear weights of the four corners.
    #[inline(always)]
    pub fn weights(&self) -> [f32; 4] {
        let ([wx0, wx1], [wy0, wy1]) = (self.wx, self.wy);
        [wy0 * wx0, wy0 * wx1, wy1 * wx0, wy1 * wx1]
    }
}

impl SampleLevels {
    pub fn new(head: &HeadSampler) -> Self {
        Self::repeated(head, 1)
    }

    /// The samples of `queries` queries one after the other: a block of
    /// queries located in one loop.
    pub fn repeated(head: &HeadSampler, queries: usize) -> Self {
        let layout = head.layout;
        let per_sample = |l: usize| std::iter::repeat_n(l, layout.points);
        let levels: Vec<usize> = (0..queries).flat_map(|_| (0..layout.levels()).flat_map(per_sample)).collect();
        let width = levels.iter().map(|&l| layout.shapes[l].1 as f32).collect();
        let height = levels.iter().map(|&l| layout.shapes[l].0 as f32).collect();
        let row_width = levels.iter().map(|&l| layout.shapes[l].1 as u32).collect();
        let start = levels.iter().map(|&l| head.starts[l] as u32).collect();
        let tokens = layout.tokens();
        assert!(u32::try_from(tokens * head.head_dim).is_ok(), "deformable sampling: a head plane of more than 2^32 values");
        Self { width, height, row_width, start, tokens, head_dim: head.head_dim as u32 }
    }

    /// Samples per query and head.
    pub fn len(&self) -> usize {
        self.width.len()
    }

    /// The per-sample arrays cut to one length, so that a loop over the
    /// samples carries no bounds checks (which kept it from vectorising).
    #[inline(always)]
    pub fn view(&self) -> LevelsView<'_> {
        self.view_of(self.len())
    }

    /// [`Self::view`] of the first `n` samples.
    #[inline(always)]
    pub fn view_of(&self, n: usize) -> LevelsView<'_> {
        LevelsView {
            width: &self.width[..n],
            height: &self.height[..n],
            row_width: &self.row_width[..n],
            start: &self.start[..n],
            head_dim: self.head_dim,
        }
    }
}

/// [`SampleLevels`]' per-sample arrays, all of one length.
pub(super) struct LevelsView<'a> {
    width: &'a [f32],
    height: &'a [f32],
    row_width: &'a [u32],
    start: &'a [u32],
    head_dim: u32,
}

impl LevelsView<'_> {
    /// The corners of sample `k` of the query at `reference`.
    #[inline(always)]
    pub fn corners(&self, k: usize, reference: [f32; 2], offsets: &[f32]) -> SampleCorners {
        let (x, y) = pixel_base(reference, (self.width[k], self.height[k]));
        self.corners_at(k, x + offsets[2 * k], y + offsets[2 * k + 1])
    }

    /// The corners of sample `k` at pixel `(x, y)` of its level.
    #[inline(always)]
    pub fn corners_at(&self, k: usize, x: f32, y: f32) -> SampleCorners {
        let (x0, y0) = (x.floor(), y.floor());
        let ([cx0, cx1], wx, dwx) = axis_taps(x0, x - x0, self.width[k] - 1.0);
        let ([cy0, cy1], wy, dwy) = axis_taps(y0, y - y0, self.height[k] - 1.0);
        let (row0, row1) = (self.start[k] + cy0 * self.row_width[k], self.start[k] + cy1 * self.row_width[k]);
        let hd = self.head_dim;
        SampleCorners { at: [(row0 + cx0) * hd, (row0 + cx1) * hd, (row1 + cx0) * hd, (row1 + cx1) * hd], wx, wy, dwx, dwy }
    }
}

/// The bilinear taps of one query and head: for every sample where its
/// four corners' values start on the head's plane and their weights, the
/// attention weight included.
///
/// Locating all samples in one flat loop first, and reading the values
/// after, lets the coordinate arithmetic vectorise: done corner by corner
/// with bounds tests it took two thirds of the kernel's time.
struct Taps {
    levels: SampleLevels,
    at: [Vec<u32>; 4],
    weight: [Vec<f32>; 4],
}

impl Taps {
    fn new(head: &HeadSampler) -> Self {
        let levels = SampleLevels::new(head);
        let samples = levels.len();
        let (at, weight) = (std::array::from_fn(|_| vec![0; samples]), std::array::from_fn(|_| vec![0.0; samples]));
        Self { levels, at, weight }
    }

    /// `attention`: the softmax's numerators, `normaliser` one over their sum.
    #[inline(always)]
    fn locate(&mut self, reference: [f32; 2], offsets: &[f32], attention: &[f32], normaliser: f32) {
        let n = self.levels.len();
        let (offsets, attention) = (&offsets[..2 * n], &attention[..n]);
        let [t00, t01, t10, t11] = &mut self.at;
        let [w00, w01, w10, w11] = &mut self.weight;
        let (t00, t01, t10, t11) = (&mut t00[..n], &mut t01[..n], &mut t10[..n], &mut t11[..n]);
        let (w00, w01, w10, w11) = (&mut w00[..n], &mut w01[..n], &mut w10[..n], &mut w11[..n]);
        let levels = self.levels.view();
        for k in 0..n {
            let corners = levels.corners(k, reference, offsets);
            [t00[k], t01[k], t10[k], t11[k]] = corners.at;
            let a = attention[k] * normaliser;
            let [b00, b01, b10, b11] = corners.weights();
            (w00[k], w01[k], w10[k], w11[k]) = (a * b00, a * b01, a * b10, a * b11);
        }
    }

    /// The weighted sum of channels `from..from + B` over every tap. Each
    /// sample's four corners are summed on their own and then added to the
    /// total, so that the only chain from one sample to the next is one
    /// addition: with a partial sum per corner (16 registers of sums for 32
    /// channels, one more than AVX2 has beside the weight) two sums lived on
    /// the stack, and the loop waited on store-to-load forwarding.
    #[inline(always)]
    // k indexes four corner arrays at once; i the lanes of four rows.
    #[allow(clippy::needless_range_loop)]
    fn gather<const B: usize>(&self, plane: &[f32], from: usize) -> [f32; B] {
        let (n, head_dim) = (self.levels.len(), self.levels.head_dim as usize);
        assert!(from + B <= head_dim && plane.len() >= self.levels.tokens * head_dim);
        let (starts, weights) = (self.at.each_ref().map(|t| &t[..n]), self.weight.each_ref().map(|w| &w[..n]));
        // SAFETY: `locate` clamps every corner onto its level, so its token
        // is below `self.levels.tokens`, and `from + B <= head_dim`.
        let row = |c: usize, k: usize| unsafe { plane.get_unchecked(starts[c][k] as usize + from..).get_unchecked(..B) };
        let mut total = [0f32; B];
        for k in 0..n {
            let (r0, r1, r2, r3) = (row(0, k), row(1, k), row(2, k), row(3, k));
            let (w0, w1, w2, w3) = (weights[0][k], weights[1][k], weights[2][k], weights[3][k]);
            for i in 0..B {
                total[i] += w3.mul_add(r3[i], w2.mul_add(r2[i], w1.mul_add(r1[i], w0 * r0[i])));
            }
        }
        total
    }
}

/// Along one axis, the two neighbouring cells `floor` and `floor + 1` of a
/// coordinate with fraction `t`, clamped onto `0..=max`, their weights
/// `1 - t` and `t` and the weights' derivatives -1 and 1, or 0 for a cell
/// off the map (zero padding).
#[inline(always)]
fn axis_taps(floor: f32, t: f32, max: f32) -> ([u32; 2], [f32; 2], [f32; 2]) {
    let next = floor + 1.0;
    let on_map = |cell: f32, w: f32| if cell >= 0.0 && cell <= max { w } else { 0.0 };
    // `max` and `min` drop a NaN, so the cells are integers in 0..=max;
    // converted as i32, one instruction (AVX2 has no float to u32).
    // SAFETY: such a value fits an i32 exactly (a level has < 2^24 cells a side).
    let cell = |c: f32| unsafe { c.max(0.0).min(max).to_int_unchecked::<i32>() as u32 };
    ([cell(floor), cell(next)], [on_map(floor, 1.0 - t), on_map(next, t)], [on_map(floor, -1.0), on_map(next, 1.0)])
}

/// A sample at `reference` on a level of `width x height` cells is at
/// pixel `(ref + offset / W) * W - 0.5`, computed without the division as
/// this base plus the offset.
#[inline(always)]
fn pixel_base(reference: [f32; 2], (width, height): (f32, f32)) -> (f32, f32) {
    (reference[0] * width - 0.5, reference[1] * height - 0.5)
}

impl SampleLevels {
    /// Every query's [`pixel_base`] for each of its samples, `[queries,
    /// samples, 2]`, for levels of one query ([`Self::new`]).
    pub fn pixel_bases(&self, refs: &[[f32; 2]]) -> Vec<f32> {
        let n = self.len();
        let mut bases = Vec::with_capacity(refs.len() * n * 2);
        for &reference in refs {
            for k in 0..n {
                let (x, y) = pixel_base(reference, (self.width[k], self.height[k]));
                bases.extend([x, y]);
            }
        }
        bases
    }
}

/// Every query and head runs one over its `levels * points` logits, so the
/// reductions go over lanes ([`lane_max`], [`lane_sum`]): as serial chains
/// they took a quarter of the kernel's time.
#[inline(always)]
pub(super) fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let inverse = exponentials_into(logits, out);
    out.iter_mut().for_each(|o| *o *= inverse);
}

/// The softmax's numerators `exp(l - max)` into `out`; returns one over
/// their sum, the factor that normalises them (the forward pass folds it
/// into the bilinear weights instead of a pass of its own).
#[inline(always)]
fn exponentials_into(logits: &[f32], out: &mut [f32]) -> f32 {
    let max = lane_max(logits);
    // Separate loops, so that the exponentials vectorise.
    for (o, l) in out.iter_mut().zip(logits) {
        *o = exp(l - max);
    }
    1.0 / lane_sum(out, |v| v)
}
