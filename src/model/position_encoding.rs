//! Sine position encoding (DETR's `PositionEmbeddingSine`, normalize=True):
//! `d/2` features for y then `d/2` for x, sin on even and cos on odd
//! features, temperature 10000, coordinates scaled to (0, 2 pi].
use candle_core::{Device, Result, Tensor};

use crate::buffers::par_init;

const TEMPERATURE: f32 = 10000.0;
const EPS: f32 = 1e-6;

/// Encoding of an `h x w` map with `d` channels: `[1, d, h, w]`.
///
/// A y feature is constant along a row and an x feature along a column, so
/// each is computed once per row or column (once per pixel, the sines
/// dominated the encoding) and the planes are filled in parallel.
pub fn sine_position_encoding(d: usize, h: usize, w: usize, device: &Device) -> Result<Tensor> {
    let half = d / 2;
    let scale = 2.0 * std::f32::consts::PI;
    // cumsum of an all-valid mask is the 1-based index; then (i - 0.5) / (n + eps).
    let embed = |i: usize, n: usize| ((i + 1) as f32 - 0.5) / (n as f32 + EPS) * scale;
    let freq: Vec<f32> = (0..half).map(|k| TEMPERATURE.powf((2 * (k / 2)) as f32 / half as f32)).collect();
    let feature = |k: usize, v: f32| if k.is_multiple_of(2) { (v / freq[k]).sin() } else { (v / freq[k]).cos() };
    let out = par_init(d * h * w, h * w, |c, plane| {
        let k = c % half;
        let xs: Vec<f32> = if c < half { Vec::new() } else { (0..w).map(|j| feature(k, embed(j, w))).collect() };
        for (i, row) in plane.chunks_exact_mut(w.max(1)).enumerate() {
            let y = feature(k, embed(i, h));
            for (j, v) in row.iter_mut().enumerate() {
                v.write(if c < half { y } else { xs[j] });
            }
        }
    });
    Tensor::from_vec(out, (1, d, h, w), device)
}
