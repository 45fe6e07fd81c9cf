//! Sine position encoding (DETR's `PositionEmbeddingSine`, normalize=True):
//! `d/2` features for y then `d/2` for x, sin on even and cos on odd
//! features, temperature 10000, coordinates scaled to (0, 2 pi].
use candle_core::{Device, Result, Tensor};

const TEMPERATURE: f32 = 10000.0;
const EPS: f32 = 1e-6;

/// Encoding of an `h x w` map with `d` channels: `[1, d, h, w]`.
pub fn sine_position_encoding(d: usize, h: usize, w: usize, device: &Device) -> Result<Tensor> {
    let half = d / 2;
    let scale = 2.0 * std::f32::consts::PI;
    // cumsum of an all-valid mask is the 1-based index; then (i - 0.5) / (n + eps).
    let embed = |i: usize, n: usize| ((i + 1) as f32 - 0.5) / (n as f32 + EPS) * scale;
    let freq: Vec<f32> = (0..half).map(|k| TEMPERATURE.powf((2 * (k / 2)) as f32 / half as f32)).collect();
    let feature = |k: usize, v: f32| if k % 2 == 0 { (v / freq[k]).sin() } else { (v / freq[k]).cos() };
    let mut out = vec![0f32; d * h * w];
    for k in 0..half {
        for i in 0..h {
            let vy = feature(k, embed(i, h));
            for j in 0..w {
                out[(k * h + i) * w + j] = vy;
                out[((half + k) * h + i) * w + j] = feature(k, embed(j, w));
            }
        }
    }
    Tensor::from_vec(out, (1, d, h, w), device)
}
