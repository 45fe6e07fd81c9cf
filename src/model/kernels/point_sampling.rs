//! Sampling a dense map at sparse sub-pixel points, as PyTorch's
//! `grid_sample(..., padding_mode='zeros')`: bicubic (A = -0.75) for
//! descriptors, bilinear for scores. Taps outside the map count as zero.

/// A channels-last map: `values[(y * width + x) * channels + c]`.
pub struct ChannelsLast<'a> {
    pub values: &'a [f32],
    pub height: usize,
    pub width: usize,
    pub channels: usize,
}

impl ChannelsLast<'_> {
    fn tap(&self, x: i64, y: i64) -> Option<&[f32]> {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return None;
        }
        let at = (y as usize * self.width + x as usize) * self.channels;
        Some(&self.values[at..at + self.channels])
    }
}

const CUBIC_A: f32 = -0.75;

/// PyTorch's `cubic_convolution1` (|x| <= 1) and `cubic_convolution2` (1 < |x| < 2).
fn cubic_weights(t: f32) -> [f32; 4] {
    let a = CUBIC_A;
    let near = |x: f32| ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    let far = |x: f32| ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a;
    [far(t + 1.0), near(t), near(1.0 - t), far(2.0 - t)]
}

/// Bicubic sample at map pixel coordinates `(x, y)` (pixel centres at
/// integers) into `out` (`channels` values).
pub fn bicubic(map: &ChannelsLast, x: f32, y: f32, out: &mut [f32]) {
    out.fill(0.0);
    let (x0, y0) = (x.floor(), y.floor());
    let wx = cubic_weights(x - x0);
    let wy = cubic_weights(y - y0);
    let (left, top) = bicubic_corner(x, y);
    for (j, wyj) in wy.iter().enumerate() {
        for (i, wxi) in wx.iter().enumerate() {
            if let Some(v) = map.tap(left + i as i64, top + j as i64) {
                let w = wxi * wyj;
                out.iter_mut().zip(v).for_each(|(o, v)| *o += w * v);
            }
        }
    }
}

/// The first of the 4 x 4 taps of a bicubic sample at `(x, y)`.
fn bicubic_corner(x: f32, y: f32) -> (i64, i64) {
    (x.floor() as i64 - 1, y.floor() as i64 - 1)
}

/// Marks in `cells` (a `height x width` map's) the taps inside the map
/// that [`bicubic`] reads at `(x, y)`.
pub fn mark_bicubic_taps(cells: &mut [bool], height: usize, width: usize, x: f32, y: f32) {
    let (left, top) = bicubic_corner(x, y);
    for ty in (top.max(0)..(top + 4).min(height as i64)).map(|y| y as usize) {
        for tx in (left.max(0)..(left + 4).min(width as i64)).map(|x| x as usize) {
            cells[ty * width + tx] = true;
        }
    }
}

/// Bilinear sample of a single-channel map at pixel coordinates.
pub fn bilinear(values: &[f32], height: usize, width: usize, x: f32, y: f32) -> f32 {
    let map = ChannelsLast { values, height, width, channels: 1 };
    let (x0, y0) = (x.floor(), y.floor());
    let (tx, ty) = (x - x0, y - y0);
    let mut acc = 0.0;
    for (dy, wy) in [(0, 1.0 - ty), (1, ty)] {
        for (dx, wx) in [(0, 1.0 - tx), (1, tx)] {
            if let Some(v) = map.tap(x0 as i64 + dx, y0 as i64 + dy) {
                acc += wx * wy * v[0];
            }
        }
    }
    acc
}

/// Where grid_sample (align_corners=False) reads a point given in the
/// pixels of an image `image_size` large, on a map `map_size` large: the
/// reference normalises with `(2 p + 1) / size - 1`.
pub fn image_to_map(p: f32, image_size: usize, map_size: usize) -> f32 {
    let g = (2.0 * p + 1.0) / image_size as f32 - 1.0;
    ((g + 1.0) * map_size as f32 - 1.0) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_weights_sum_to_one_and_interpolate() {
        for t in [0.0f32, 0.25, 0.5, 0.9] {
            let w = cubic_weights(t);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert_eq!(cubic_weights(0.0), [0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn cubic_weights_at_half_are_pytorchs() {
        // A = -0.75: [-0.09375, 0.59375, 0.59375, -0.09375].
        let w = cubic_weights(0.5);
        for (got, want) in w.iter().zip([-0.09375f32, 0.59375, 0.59375, -0.09375]) {
            assert!((got - want).abs() < 1e-6, "{w:?}");
        }
    }

    #[test]
    fn bicubic_at_a_pixel_centre_is_that_pixel() {
        let (h, w) = (6, 7);
        let values: Vec<f32> = (0..h * w).map(|i| (i * 37 % 11) as f32).collect();
        let map = ChannelsLast { values: &values, height: h, width: w, channels: 1 };
        let mut out = [0f32];
        bicubic(&map, 3.0, 2.0, &mut out);
        assert!((out[0] - values[2 * w + 3]).abs() < 1e-6);
    }

    #[test]
    fn bilinear_is_zero_padded() {
        let values = vec![1.0f32; 4];
        assert!((bilinear(&values, 2, 2, 0.5, 0.5) - 1.0).abs() < 1e-6);
        assert!((bilinear(&values, 2, 2, -0.5, 0.0) - 0.5).abs() < 1e-6);
        assert_eq!(bilinear(&values, 2, 2, 5.0, 5.0), 0.0);
    }
}
