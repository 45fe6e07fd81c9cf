//! Images as the network sees them (planar RGB in [0, 1]) and their warping
//! by a homography: bilinear sampling of the source at `H^-1(p)`, with a mask
//! of the pixels whose source point lies inside the source image.
use candle_core::{Device, Result as CResult, Tensor};

use super::homography::Homography;

/// A 3-channel image, planes `R, G, B` one after the other, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct PlanarImage {
    pub width: usize,
    pub height: usize,
    /// `data[(c * height + y) * width + x]`.
    pub data: Vec<f32>,
}

impl PlanarImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0.0; 3 * width * height] }
    }

    /// From an 8-bit RGB image.
    pub fn from_rgb8(image: &image::RgbImage) -> Self {
        let (w, h) = (image.width() as usize, image.height() as usize);
        let mut out = Self::new(w, h);
        for (x, y, p) in image.enumerate_pixels() {
            for c in 0..3 {
                out.data[(c * h + y as usize) * w + x as usize] = p.0[c] as f32 / 255.0;
            }
        }
        out
    }

    pub fn plane(&self, c: usize) -> &[f32] {
        &self.data[c * self.width * self.height..(c + 1) * self.width * self.height]
    }

    /// Bilinear value of channel `c` at `(x, y)`, `None` outside `[0, w-1] x [0, h-1]`.
    pub fn bilinear(&self, c: usize, x: f64, y: f64) -> Option<f32> {
        let (w, h) = (self.width, self.height);
        if !(x >= 0.0 && y >= 0.0 && x <= (w - 1) as f64 && y <= (h - 1) as f64) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (tx, ty) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let p = self.plane(c);
        let row = |yy: usize| p[yy * w + x0] * (1.0 - tx) + p[yy * w + x1] * tx;
        Some(row(y0) * (1.0 - ty) + row(y1) * ty)
    }

    /// `[1, 3, H, W]`.
    pub fn to_tensor(&self, device: &Device) -> CResult<Tensor> {
        Tensor::from_vec(self.data.clone(), (1, 3, self.height, self.width), device)
    }
}

/// A warped image and which of its pixels came from inside the source.
#[derive(Debug, Clone)]
pub struct Warped {
    pub image: PlanarImage,
    /// `valid[y * width + x]`.
    pub valid: Vec<bool>,
}

/// `out(p) = source(H^-1 p)` for the `width x height` output; pixels whose
/// source point is outside are black and invalid. `h` maps source to output.
pub fn warp(source: &PlanarImage, h: &Homography, (width, height): (usize, usize)) -> Warped {
    let inv = h.inverse();
    let mut image = PlanarImage::new(width, height);
    let mut valid = vec![false; width * height];
    for y in 0..height {
        for x in 0..width {
            let Some([sx, sy]) = inv.and_then(|m| m.apply([x as f64, y as f64])) else { continue };
            for c in 0..3 {
                if let Some(v) = source.bilinear(c, sx, sy) {
                    image.data[(c * height + y) * width + x] = v;
                    valid[y * width + x] = true;
                }
            }
        }
    }
    Warped { image, valid }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// A smooth synthetic image (bilinear interpolation is then near exact).
    fn pattern(x: f64, y: f64, c: usize) -> f32 {
        (0.5 + 0.4 * ((x * 0.11 + c as f64).sin() * (y * 0.07).cos())) as f32
    }

    fn synthetic(w: usize, h: usize) -> PlanarImage {
        let mut img = PlanarImage::new(w, h);
        for c in 0..3 {
            for y in 0..h {
                for x in 0..w {
                    img.data[(c * h + y) * w + x] = pattern(x as f64, y as f64, c);
                }
            }
        }
        img
    }

    #[test]
    fn the_warp_of_a_synthetic_image_follows_h() {
        let src = synthetic(96, 80);
        let h = Homography(Matrix3::new(0.9, -0.2, 12.0, 0.15, 1.1, -5.0, 0.0008, -0.0005, 1.0));
        let out = warp(&src, &h, (100, 90));
        let mut checked = 0;
        for &(x, y) in &[(10.0, 10.0), (33.5, 47.25), (60.0, 20.0), (20.0, 70.0), (71.3, 55.9)] {
            let q = h.apply([x, y]).unwrap();
            let (qx, qy) = (q[0].round() as usize, q[1].round() as usize);
            if qx >= 100 || qy >= 90 {
                continue;
            }
            // The output pixel nearest to H(p) shows the source at H^-1 of that pixel.
            let back = h.inverse().unwrap().apply([qx as f64, qy as f64]).unwrap();
            assert!(out.valid[qy * 100 + qx]);
            for c in 0..3 {
                let got = out.image.data[(c * 90 + qy) * 100 + qx];
                let want = pattern(back[0], back[1], c);
                assert!((got - want).abs() < 2e-3, "channel {c} at {q:?}: {got} vs {want}");
            }
            checked += 1;
        }
        assert!(checked >= 4);
    }

    #[test]
    fn pixels_from_outside_the_source_are_invalid_and_black() {
        let src = synthetic(40, 40);
        let out = warp(&src, &Homography::translation(20.0, 0.0), (40, 40));
        assert!(!out.valid[5 * 40 + 10] && out.image.data[5 * 40 + 10] == 0.0);
        assert!(out.valid[5 * 40 + 30]);
        assert_eq!(out.image.data[5 * 40 + 30], src.data[5 * 40 + 10]);
    }
}
