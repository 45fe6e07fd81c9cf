//! Photometric changes (brightness, contrast, blur, noise), drawn per image
//! so that the two views of a pair also differ in appearance.
use rand::Rng;

use crate::random::standard_normal;

use super::warp::PlanarImage;

/// The distribution of the changes.
#[derive(Debug, Clone, PartialEq)]
pub struct Photometric {
    /// Largest added brightness (either way), in [0, 1] units.
    pub brightness: f32,
    /// Contrast factor range, about the image mean.
    pub contrast: (f32, f32),
    /// Probability of a Gaussian blur, and its largest sigma in pixels.
    pub blur_probability: f64,
    pub max_blur_sigma: f32,
    /// Largest standard deviation of the additive Gaussian noise.
    pub max_noise: f32,
}

impl Default for Photometric {
    fn default() -> Self {
        Self { brightness: 0.2, contrast: (0.7, 1.3), blur_probability: 0.3, max_blur_sigma: 1.5, max_noise: 0.03 }
    }
}

impl Photometric {
    /// Apply a random change in place; values stay in [0, 1].
    pub fn apply(&self, image: &mut PlanarImage, rng: &mut impl Rng) {
        let brightness = rng.random_range(-self.brightness..=self.brightness);
        let contrast = rng.random_range(self.contrast.0..=self.contrast.1);
        let mean = image.data.iter().sum::<f32>() / image.data.len().max(1) as f32;
        for v in &mut image.data {
            *v = (*v - mean) * contrast + mean + brightness;
        }
        if rng.random_bool(self.blur_probability) {
            gaussian_blur(image, rng.random_range(0.3..=self.max_blur_sigma));
        }
        let noise = rng.random_range(0.0..=self.max_noise);
        for v in &mut image.data {
            *v = (*v + noise * standard_normal(rng) as f32).clamp(0.0, 1.0);
        }
    }
}

/// Separable Gaussian blur, edges clamped.
pub fn gaussian_blur(image: &mut PlanarImage, sigma: f32) {
    let radius = (2.5 * sigma).ceil() as i64;
    let taps: Vec<f32> = (-radius..=radius).map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = taps.iter().sum();
    let taps: Vec<f32> = taps.iter().map(|t| t / total).collect();
    let (w, h) = (image.width, image.height);
    let mut tmp = vec![0f32; w * h];
    for plane in image.data.chunks_mut(w * h) {
        for y in 0..h {
            for x in 0..w {
                tmp[y * w + x] = taps
                    .iter()
                    .enumerate()
                    .map(|(k, t)| {
                        let xx = (x as i64 + k as i64 - radius).clamp(0, w as i64 - 1) as usize;
                        t * plane[y * w + xx]
                    })
                    .sum();
            }
        }
        for y in 0..h {
            for x in 0..w {
                plane[y * w + x] = taps
                    .iter()
                    .enumerate()
                    .map(|(k, t)| {
                        let yy = (y as i64 + k as i64 - radius).clamp(0, h as i64 - 1) as usize;
                        t * tmp[yy * w + x]
                    })
                    .sum();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn blur_keeps_a_constant_image_and_the_mean() {
        let mut img = PlanarImage::new(9, 7);
        img.data.iter_mut().for_each(|v| *v = 0.4);
        gaussian_blur(&mut img, 1.2);
        assert!(img.data.iter().all(|v| (v - 0.4).abs() < 1e-6));
        let mut spot = PlanarImage::new(21, 21);
        spot.data[10 * 21 + 10] = 1.0;
        gaussian_blur(&mut spot, 1.0);
        let sum: f32 = spot.plane(0).iter().sum();
        assert!((sum - 1.0).abs() < 1e-4 && spot.data[10 * 21 + 10] < 0.2);
    }

    #[test]
    fn changes_are_seeded_bounded_and_not_identity() {
        let mut a = PlanarImage::new(16, 16);
        a.data.iter_mut().enumerate().for_each(|(i, v)| *v = (i % 17) as f32 / 17.0);
        let (mut b, mut c) = (a.clone(), a.clone());
        Photometric::default().apply(&mut b, &mut ChaCha8Rng::seed_from_u64(5));
        Photometric::default().apply(&mut c, &mut ChaCha8Rng::seed_from_u64(5));
        assert_eq!(b, c);
        assert_ne!(a, b);
        assert!(b.data.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
