//! The core of multi-scale deformable attention (Deformable DETR's
//! `ms_deform_attn_core`): every query reads `points` bilinear samples per
//! head and level around its reference point, and sums them with its
//! softmax attention weights.
//!
//! Conventions of the reference: a query of level `lq` at cell `(i, j)` has
//! the normalised reference point `((j + 0.5) / W_lq, (i + 0.5) / H_lq)` on
//! every level; the sampling location on level `l` is that point plus
//! `offset / (W_l, H_l)`; it is read with `grid_sample(2 loc - 1,
//! align_corners=False, padding_mode='zeros')`, i.e. at pixel
//! `loc * (W_l, H_l) - 0.5` with zero outside the map.
use candle_core::{DType, Device, Result, Tensor, D};
use rayon::prelude::*;

use super::{use_cpu_kernels, with_cpu_slice};
use crate::simd::{exp, multiversion};

/// Sizes of one attention call.
#[derive(Debug, Clone)]
pub struct DeformableLayout {
    /// `(H_l, W_l)` of each level, in token order.
    pub shapes: Vec<(usize, usize)>,
    pub heads: usize,
    pub points: usize,
}

impl DeformableLayout {
    pub fn levels(&self) -> usize {
        self.shapes.len()
    }

    pub fn tokens(&self) -> usize {
        self.shapes.iter().map(|(h, w)| h * w).sum()
    }

    fn level_starts(&self) -> Vec<usize> {
        self.shapes.iter().scan(0, |acc, (h, w)| { let s = *acc; *acc += h * w; Some(s) }).collect()
    }

    /// Normalised reference point `(x, y)` of every token.
    pub fn reference_points(&self) -> Vec<[f32; 2]> {
        self.shapes
            .iter()
            .flat_map(|&(h, w)| {
                (0..h * w).map(move |t| [((t % w) as f32 + 0.5) / w as f32, ((t / w) as f32 + 0.5) / h as f32])
            })
            .collect()
    }
}

/// `value`: `[tokens, d]` (heads x head_dim), `offsets`: `[tokens, heads *
/// levels * points * 2]`, `logits`: `[tokens, heads * levels * points]`
/// (before the softmax). Returns `[tokens, d]`.
pub fn deformable_sampling(value: &Tensor, offsets: &Tensor, logits: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
    if use_cpu_kernels(value.device()) {
        deformable_sampling_cpu(value, offsets, logits, layout)
    } else {
        deformable_sampling_ops(value, offsets, logits, layout)
    }
}

/// Head by head (so that one head's value plane, tokens x head_dim, stays
/// in cache), queries in parallel chunks; softmax, sampling locations and
/// bilinear taps fused, with no allocation per query.
fn deformable_sampling_cpu(value: &Tensor, offsets: &Tensor, logits: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
    let (tokens, d) = value.dims2()?;
    let head_dim = d / layout.heads;
    let planes = with_cpu_slice(value, |v| head_major(v, tokens, layout.heads, head_dim))?;
    let refs = layout.reference_points();
    let starts = layout.level_starts();
    let mut out = vec![0f32; tokens * d];
    with_cpu_slice(offsets, |offsets| {
        with_cpu_slice(logits, |logits| {
            for (h, plane) in planes.chunks_exact(tokens * head_dim).enumerate() {
                let head = HeadSampler { layout, starts: &starts, plane, head_dim, head: h };
                out.par_chunks_mut(d * QUERY_CHUNK).enumerate().for_each(|(chunk, rows)| {
                    sample_rows(&head, chunk * QUERY_CHUNK, rows, &refs, offsets, logits);
                });
            }
        })
    })??;
    Tensor::from_vec(out, (tokens, d), &Device::Cpu)
}

const QUERY_CHUNK: usize = 256;

/// `[tokens, heads, head_dim]` to `[heads, tokens, head_dim]`.
fn head_major(v: &[f32], tokens: usize, heads: usize, head_dim: usize) -> Vec<f32> {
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
struct HeadSampler<'a> {
    layout: &'a DeformableLayout,
    starts: &'a [usize],
    /// This head's values, `[tokens, head_dim]`.
    plane: &'a [f32],
    head_dim: usize,
    head: usize,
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
    #[inline(always)]
    fn accumulate(&self, reference: [f32; 2], offsets: &[f32], weights: &[f32], acc: &mut [f32]) {
        let points = self.layout.points;
        for (l, &(lh, lw)) in self.layout.shapes.iter().enumerate() {
            let level = &self.plane[self.starts[l] * self.head_dim..(self.starts[l] + lh * lw) * self.head_dim];
            // (ref + offset / W) * W - 0.5, without the division.
            let (bx, by) = (reference[0] * lw as f32 - 0.5, reference[1] * lh as f32 - 0.5);
            for p in 0..points {
                let k = l * points + p;
                bilinear_tap(level, (lh, lw), bx + offsets[2 * k], by + offsets[2 * k + 1], weights[k], acc);
            }
        }
    }
}

/// Add `weight` times the bilinear, zero-padded sample at pixel `(x, y)`.
#[inline(always)]
fn bilinear_tap(level: &[f32], (lh, lw): (usize, usize), x: f32, y: f32, weight: f32, acc: &mut [f32]) {
    let hd = acc.len();
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let (cx, cy) = (x0 as i64, y0 as i64);
    let corners = [(cx, cy, (1.0 - tx) * (1.0 - ty)), (cx + 1, cy, tx * (1.0 - ty)), (cx, cy + 1, (1.0 - tx) * ty), (cx + 1, cy + 1, tx * ty)];
    for (px, py, cw) in corners {
        if px < 0 || py < 0 || px >= lw as i64 || py >= lh as i64 {
            continue;
        }
        let at = (py as usize * lw + px as usize) * hd;
        let w = weight * cw;
        for (a, v) in acc.iter_mut().zip(&level[at..at + hd]) {
            *a = w.mul_add(*v, *a);
        }
    }
}

#[inline(always)]
fn softmax_into(logits: &[f32], out: &mut [f32]) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, |m, l| if l > m { l } else { m });
    let mut sum = 0.0;
    for (o, l) in out.iter_mut().zip(logits) {
        *o = exp(l - max);
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}

/// The same function from candle ops, in chunks of queries so that the
/// gathered samples stay bounded (any device, differentiable).
pub fn deformable_sampling_ops(value: &Tensor, offsets: &Tensor, logits: &Tensor, layout: &DeformableLayout) -> Result<Tensor> {
    let (tokens, d) = value.dims2()?;
    let (heads, points, levels) = (layout.heads, layout.points, layout.levels());
    let dev = value.device();
    let refs: Vec<f32> = layout.reference_points().into_iter().flatten().collect();
    let refs = Tensor::from_vec(refs, (tokens, 1, 1, 1, 2), dev)?;
    let offsets = offsets.reshape((tokens, heads, levels, points, 2))?;
    // `softmax` (not the fused `softmax_last_dim`, which has no backward pass
    // in candle 0.11 and silently cuts the gradient) so that training works.
    let weights = candle_nn::ops::softmax(&logits.reshape((tokens, heads, levels * points))?, D::Minus1)?
        .reshape((tokens, heads, levels, points))?;
    let chunk = 4096;
    let mut outs = Vec::new();
    for q0 in (0..tokens).step_by(chunk) {
        let n = chunk.min(tokens - q0);
        let mut acc = Tensor::zeros((n, heads, d / heads), DType::F32, dev)?;
        for (l, &(lh, lw)) in layout.shapes.iter().enumerate() {
            let off = offsets.narrow(0, q0, n)?.narrow(2, l, 1)?.squeeze(2)?; // n, heads, points, 2
            let size = Tensor::new(&[lw as f32, lh as f32], dev)?;
            let loc = refs.narrow(0, q0, n)?.squeeze(2)?.broadcast_add(&off.broadcast_div(&size)?)?;
            let px = (loc.broadcast_mul(&size)? - 0.5)?;
            let w = weights.narrow(0, q0, n)?.narrow(2, l, 1)?.squeeze(2)?; // n, heads, points
            let start = layout.level_starts()[l];
            let level_value = value.narrow(0, start, lh * lw)?.reshape((lh * lw, heads, d / heads))?.transpose(0, 1)?.contiguous()?;
            acc = (acc + bilinear_gather(&level_value, &px, &w, (lh, lw))?)?;
        }
        outs.push(acc.reshape((n, d))?);
    }
    Tensor::cat(&outs, 0)
}

/// Bilinear, zero-padded samples of `level_value` (`[heads, H*W, hd]`) at
/// pixels `px` (`[n, heads, points, 2]`), summed over points with weights
/// `w` (`[n, heads, points]`). Returns `[n, heads, hd]`.
fn bilinear_gather(level_value: &Tensor, px: &Tensor, w: &Tensor, (lh, lw): (usize, usize)) -> Result<Tensor> {
    let (heads, hw, hd) = level_value.dims3()?;
    let (n, _, points, _) = px.dims4()?;
    let dev = px.device();
    let x = px.narrow(3, 0, 1)?.squeeze(3)?;
    let y = px.narrow(3, 1, 1)?.squeeze(3)?;
    let (x0, y0) = (x.floor()?, y.floor()?);
    let (tx, ty) = ((&x - &x0)?, (&y - &y0)?);
    let head_base = Tensor::arange(0u32, heads as u32, dev)?.to_dtype(DType::F32)?.affine(hw as f64, 0.0)?.reshape((1, heads, 1))?;
    let flat = level_value.reshape((heads * hw, hd))?;
    let mut acc = Tensor::zeros((n, heads, hd), DType::F32, dev)?;
    for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
        let cx = (&x0 + dx)?;
        let cy = (&y0 + dy)?;
        let wx = if dx == 0.0 { (1.0 - &tx)? } else { tx.clone() };
        let wy = if dy == 0.0 { (1.0 - &ty)? } else { ty.clone() };
        let inside = cx.ge(0.0)?.mul(&cx.lt(lw as f64)?)?.mul(&cy.ge(0.0)?)?.mul(&cy.lt(lh as f64)?)?.to_dtype(DType::F32)?;
        let cw = (wx * wy)?.mul(&inside)?.mul(w)?;
        let idx = (cy.clamp(0.0, (lh - 1) as f64)? * lw as f64)?.add(&cx.clamp(0.0, (lw - 1) as f64)?)?.broadcast_add(&head_base)?;
        let idx = idx.to_dtype(DType::U32)?.flatten_all()?;
        let samples = flat.index_select(&idx, 0)?.reshape((n, heads, points, hd))?;
        acc = (acc + samples.broadcast_mul(&cw.unsqueeze(D::Minus1)?)?.sum(2)?)?;
    }
    Ok(acc)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_kernel_matches_tensor_ops() -> Result<()> {
        let dev = Device::Cpu;
        let layout = DeformableLayout { shapes: vec![(6, 5), (3, 3), (2, 1)], heads: 2, points: 3 };
        let (t, d) = (layout.tokens(), 8);
        let value = Tensor::randn(0f32, 1.0, (t, d), &dev)?;
        // Offsets of a few cells, so that some samples fall outside.
        let offsets = Tensor::randn(0f32, 2.0, (t, 2 * 3 * 3 * 2), &dev)?;
        let logits = Tensor::randn(0f32, 1.0, (t, 2 * 3 * 3), &dev)?;
        let fast = deformable_sampling_cpu(&value, &offsets, &logits, &layout)?;
        let slow = deformable_sampling_ops(&value, &offsets, &logits, &layout)?;
        let diff = (fast - slow)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "max difference {diff}");
        Ok(())
    }
}
