//! Bilinear resize of NCHW maps, as PyTorch's `upsample_bilinear2d`
//! (candle's op computes the same taps, one plane after another on the
//! calling thread: 0.6 s of a full-size extraction, while the workers idle).
use candle_core::{Result, Tensor};

use super::with_cpu_slice;
use crate::buffers::par_overwrite;
use crate::simd::multiversion;

/// One output cell's interpolation along an axis: the two source cells and
/// the weight of the second.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LinearTap {
    pub first: usize,
    pub second: usize,
    pub t: f32,
}

/// PyTorch's source-index rule for each of `size_out` cells: half-pixel
/// centres clamped at 0 (`align_corners=False`) or aligned corners; in f64
/// as candle computes it.
pub(crate) fn linear_taps(size_in: usize, size_out: usize, align_corners: bool) -> Vec<LinearTap> {
    let scale = match (align_corners, size_out > 1) {
        (true, true) => (size_in - 1) as f64 / (size_out - 1) as f64,
        (true, false) => 0.0,
        (false, _) => size_in as f64 / size_out as f64,
    };
    (0..size_out)
        .map(|o| {
            let src = if align_corners { scale * o as f64 } else { (scale * (o as f64 + 0.5) - 0.5).max(0.0) };
            let first = (src.floor() as usize).min(size_in - 1);
            let t = (src - first as f64).clamp(0.0, 1.0) as f32;
            LinearTap { first, second: (first + 1).min(size_in - 1), t }
        })
        .collect()
}

/// `x` `[N, C, H, W]` resized to `[N, C, h, w]`, every plane in parallel.
pub fn resize_bilinear_cpu(x: &Tensor, h: usize, w: usize, align_corners: bool) -> Result<Tensor> {
    let (n, c, h_in, w_in) = x.dims4()?;
    let out = with_cpu_slice(x, |xs| resize_planes(xs, (h_in, w_in), (h, w), align_corners))?;
    Tensor::from_vec(out, (n, c, h, w), x.device())
}

/// The planes of `h_in x w_in` values in `xs`, each resized to `h x w`.
pub(crate) fn resize_planes(xs: &[f32], (h_in, w_in): (usize, usize), (h, w): (usize, usize), align_corners: bool) -> Vec<f32> {
    let (rows, cols) = (linear_taps(h_in, h, align_corners), linear_taps(w_in, w, align_corners));
    let planes = xs.len() / (h_in * w_in).max(1);
    par_overwrite(planes * h * w, h * w, |p, dst| resize_plane(&xs[p * h_in * w_in..][..h_in * w_in], w_in, &rows, &cols, dst))
}

multiversion! {
    /// One plane: each source row is interpolated along x once, into one of
    /// two lines (consecutive source rows alternate), and every output row
    /// blends two lines along y. Interpolating along x per output row
    /// instead repeated that gather twice for each of them.
    fn resize_plane(src: &[f32], w_in: usize, rows: &[LinearTap], cols: &[LinearTap], dst: &mut [f32]) {
        let w = cols.len();
        let mut lines = [vec![0f32; w], vec![0f32; w]];
        let mut held = [usize::MAX; 2];
        for (dst_row, row) in dst.chunks_exact_mut(w).zip(rows) {
            for r in [row.first, row.second] {
                if held[r % 2] != r {
                    interpolate_row(&src[r * w_in..][..w_in], cols, &mut lines[r % 2]);
                    held[r % 2] = r;
                }
            }
            let (top, bottom) = (&lines[row.first % 2], &lines[row.second % 2]);
            for ((d, &upper), &lower) in dst_row.iter_mut().zip(top).zip(bottom) {
                *d = upper * (1.0 - row.t) + lower * row.t;
            }
        }
    }
}

#[inline(always)]
fn interpolate_row(src: &[f32], cols: &[LinearTap], line: &mut [f32]) {
    for (v, col) in line.iter_mut().zip(cols) {
        *v = src[col.first] * (1.0 - col.t) + src[col.second] * col.t;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::seeded_normal;

    #[test]
    fn matches_candles_upsample_bilinear2d() -> Result<()> {
        let x = seeded_normal(0.0, 1.0, (1, 3, 7, 10), 101)?;
        for (h, w) in [(14, 20), (5, 8), (7, 10), (21, 3)] {
            for align in [false, true] {
                let ours = resize_bilinear_cpu(&x, h, w, align)?;
                let candle = x.upsample_bilinear2d(h, w, align)?;
                let diff = (ours - candle)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-5, "{h}x{w} align_corners={align}: max difference {diff}");
            }
        }
        Ok(())
    }
}
