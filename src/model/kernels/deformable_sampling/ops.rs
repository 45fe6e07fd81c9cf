//! The same function from candle tensor ops (any device, differentiable
//! through candle's own autograd): the path for CUDA and Metal.
use candle_core::{DType, Result, Tensor, D};

use super::DeformableLayout;

/// In chunks of queries so that the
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
    let weights =
        candle_nn::ops::softmax(&logits.reshape((tokens, heads, levels * points))?, D::Minus1)?.reshape((tokens, heads, levels, points))?;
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
