//! Reading photos for the network: decode (any format the `image` crate
//! reads), RGB in [0, 1], and downscale so that the longer side is at most
//! `max_size` with an area filter (antialiased; never upscaled).
use std::path::Path;

use candle_core::{Device, Tensor};
use image::DynamicImage;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// An image ready for the network, and how it maps back to the file's pixels.
pub struct NetworkImage {
    /// `[1, 3, h, w]`, RGB in [0, 1].
    pub tensor: Tensor,
    /// `(width, height)` of the image as stored in the file.
    pub original_size: (usize, usize),
    /// `(width, height)` given to the network.
    pub size: (usize, usize),
}

impl NetworkImage {
    /// Map a point from network-input pixels to file pixels (pixel-index
    /// convention, first pixel's centre at 0,0), as hloc rescales: centres
    /// scale, so `(p + 0.5) * s - 0.5`.
    pub fn to_original(&self, p: [f32; 2]) -> [f32; 2] {
        let sx = self.original_size.0 as f32 / self.size.0 as f32;
        let sy = self.original_size.1 as f32 / self.size.1 as f32;
        [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5]
    }
}

/// Decode `path` and prepare it (`max_size` 0 = no limit).
pub fn load_image(path: &Path, max_size: usize, device: &Device) -> Result<NetworkImage> {
    let bad = |reason: String| Error::Image { path: path.to_path_buf(), reason };
    let reader = image::ImageReader::open(path).map_err(|e| bad(e.to_string()))?;
    let reader = reader.with_guessed_format().map_err(|e| bad(e.to_string()))?;
    let decoded = reader.decode().map_err(|e| bad(e.to_string()))?;
    prepare(&decoded, max_size, device).map_err(|e| bad(e.to_string()))
}

/// RGB in [0, 1], downscaled with an area filter when larger than `max_size`.
///
/// 8-bit images are read from their own bytes (value / 255, as the
/// reference reads a PNG) and others through f32 RGB; the downscaling reads
/// the interleaved pixels directly, so no full-size float copy is made.
pub fn prepare(img: &DynamicImage, max_size: usize, device: &Device) -> candle_core::Result<NetworkImage> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let longer = w.max(h);
    let (nw, nh) = if max_size > 0 && longer > max_size {
        let s = max_size as f64 / longer as f64;
        (((w as f64 * s).round() as usize).max(1), ((h as f64 * s).round() as usize).max(1))
    } else {
        (w, h)
    };
    let eight_bit = img.color().bytes_per_pixel() == img.color().channel_count();
    let planar = if !eight_bit {
        let rgb = img.to_rgb32f();
        to_planar(rgb.as_raw(), (w, h), (nw, nh), |v| v)
    } else {
        let converted;
        let rgb = match img.as_rgb8() {
            Some(rgb) => rgb,
            None => {
                converted = img.to_rgb8();
                &converted
            }
        };
        to_planar(rgb.as_raw(), (w, h), (nw, nh), |v| v as f32 / 255.0)
    };
    let tensor = Tensor::from_vec(planar, (1, 3, nh, nw), device)?;
    Ok(NetworkImage { tensor, original_size: (w, h), size: (nw, nh) })
}

/// Interleaved RGB to three planes of `(nw, nh)`, area-weighted when that
/// is smaller (separable: rows, then columns).
fn to_planar<T: Copy + Sync>(rgb: &[T], (w, h): (usize, usize), (nw, nh): (usize, usize), value: impl Fn(T) -> f32 + Sync) -> Vec<f32> {
    let mut out = vec![0f32; 3 * nw * nh];
    if (nw, nh) == (w, h) {
        for (i, px) in rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                out[c * w * h + i] = value(px[c]);
            }
        }
        return out;
    }
    let wx = area_weights(w, nw);
    let wy = area_weights(h, nh);
    let mut rows = vec![0f32; 3 * nw * h];
    rows.par_chunks_mut(3 * nw).enumerate().for_each(|(y, row)| {
        for (ox, taps) in wx.iter().enumerate() {
            for c in 0..3 {
                row[c * nw + ox] = taps.iter().map(|&(i, a)| a * value(rgb[(y * w + i) * 3 + c])).sum();
            }
        }
    });
    for c in 0..3 {
        let dst = &mut out[c * nw * nh..(c + 1) * nw * nh];
        for (oy, taps) in wy.iter().enumerate() {
            for ox in 0..nw {
                dst[oy * nw + ox] = taps.iter().map(|&(i, a)| a * rows[i * 3 * nw + c * nw + ox]).sum();
            }
        }
    }
    out
}

/// For each output sample, the input samples it covers and their shares.
fn area_weights(n: usize, m: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n as f64 / m as f64;
    (0..m)
        .map(|o| {
            let (a, b) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut taps = Vec::new();
            let mut i = a.floor() as usize;
            while (i as f64) < b && i < n {
                let cover = (b.min((i + 1) as f64) - a.max(i as f64)) / scale;
                if cover > 0.0 {
                    taps.push((i, cover as f32));
                }
                i += 1;
            }
            taps
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_weights_cover_each_output_once() {
        for (n, m) in [(10, 3), (1024, 683), (7, 7)] {
            for taps in area_weights(n, m) {
                let total: f32 = taps.iter().map(|t| t.1).sum();
                assert!((total - 1.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn large_images_are_downscaled_never_upscaled() -> candle_core::Result<()> {
        let img = DynamicImage::new_rgb8(300, 200);
        let big = prepare(&img, 150, &Device::Cpu)?;
        assert_eq!(big.size, (150, 100));
        let same = prepare(&img, 1024, &Device::Cpu)?;
        assert_eq!(same.size, (300, 200));
        assert_eq!(big.to_original([-0.5, -0.5]), [-0.5, -0.5]);
        Ok(())
    }
}
