//! Random homographies: the geometric half of the training supervision.
//!
//! A homography `H` maps pixel coordinates of image A (pixel centres at
//! integers) to those of image B = A warped by `H`. It is drawn as a
//! composition about the image centre of a perspective tilt, an anisotropy-free
//! scale (0.5x to 2x, log-uniform), a rotation (up to +-45 deg) and a
//! translation, which covers the viewpoint changes of HPatches-like pairs.
use candle_core::Tensor;
use nalgebra::{Matrix3, Vector3};
use rand::Rng;

/// Below this the projective denominator is taken for the line at infinity.
const MIN_DENOMINATOR: f64 = 1e-9;

/// A 3x3 projective map of pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub Matrix3<f64>);

impl Homography {
    pub fn identity() -> Self {
        Self(Matrix3::identity())
    }

    /// The translation by `(tx, ty)`.
    pub fn translation(tx: f64, ty: f64) -> Self {
        Self(Matrix3::new(1.0, 0.0, tx, 0.0, 1.0, ty, 0.0, 0.0, 1.0))
    }

    /// `H(p)`, or `None` for points mapped to (or behind) infinity.
    pub fn apply(&self, [x, y]: [f64; 2]) -> Option<[f64; 2]> {
        let q = self.0 * Vector3::new(x, y, 1.0);
        (q.z > MIN_DENOMINATOR).then(|| [q.x / q.z, q.y / q.z])
    }

    /// `H^-1`, `None` when `H` is singular.
    pub fn inverse(&self) -> Option<Self> {
        self.0.try_inverse().map(Self)
    }

    /// `self` after `first`: `p -> self(first(p))`.
    pub fn after(&self, first: &Homography) -> Self {
        Self(self.0 * first.0)
    }

    /// `H(p)` for each row of `points` (`[N, 2]`, f32), built from tensor ops
    /// so that a gradient flows back to the points.
    pub fn apply_tensor(&self, points: &Tensor) -> candle_core::Result<Tensor> {
        let n = points.dim(0)?;
        let ones = Tensor::ones((n, 1), points.dtype(), points.device())?;
        let homogeneous = Tensor::cat(&[points, &ones], 1)?;
        // nalgebra iterates column-major, which read row-major is H^T.
        let column_major: Vec<f32> = self.0.iter().map(|&v| v as f32).collect();
        let h_t = Tensor::from_vec(column_major, (3, 3), points.device())?;
        let q = homogeneous.matmul(&h_t)?;
        q.narrow(1, 0, 2)?.broadcast_div(&q.narrow(1, 2, 1)?)
    }
}

/// The distribution homographies are drawn from.
#[derive(Debug, Clone, PartialEq)]
pub struct HomographySampler {
    /// Largest rotation, degrees (either way).
    pub max_rotation_deg: f64,
    /// Scale range; drawn log-uniformly so that 0.5x and 2x are as likely.
    pub scale: (f64, f64),
    /// Largest projective tilt: the denominator varies by up to `2 * perspective`
    /// across the image.
    pub perspective: f64,
    /// Largest translation, as a fraction of the image size.
    pub max_translation: f64,
}

impl Default for HomographySampler {
    fn default() -> Self {
        Self { max_rotation_deg: 45.0, scale: (0.5, 2.0), perspective: 0.15, max_translation: 0.2 }
    }
}

impl HomographySampler {
    /// A random homography for a `width x height` image.
    pub fn sample(&self, rng: &mut impl Rng, (width, height): (usize, usize)) -> Homography {
        let (w, h) = (width as f64, height as f64);
        let (cx, cy) = ((w - 1.0) / 2.0, (h - 1.0) / 2.0);
        let symmetric = |rng: &mut dyn rand::RngCore, a: f64| if a > 0.0 { rng.random_range(-a..=a) } else { 0.0 };
        let tilt = Matrix3::new(
            1.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            symmetric(rng, self.perspective) * 2.0 / w,
            symmetric(rng, self.perspective) * 2.0 / h,
            1.0,
        );
        let (lo, hi) = (self.scale.0.ln(), self.scale.1.ln());
        let s = if hi > lo { rng.random_range(lo..=hi).exp() } else { self.scale.0 };
        let angle = symmetric(rng, self.max_rotation_deg).to_radians();
        let (sin, cos) = angle.sin_cos();
        let similarity = Matrix3::new(s * cos, -s * sin, 0.0, s * sin, s * cos, 0.0, 0.0, 0.0, 1.0);
        let tx = symmetric(rng, self.max_translation) * w;
        let ty = symmetric(rng, self.max_translation) * h;
        let to_centre = Homography::translation(-cx, -cy);
        let back = Homography::translation(cx + tx, cy + ty);
        back.after(&Homography(similarity * tilt)).after(&to_centre)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_point_mapped_and_mapped_back_returns() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let sampler = HomographySampler::default();
        for _ in 0..100 {
            let h = sampler.sample(&mut rng, (320, 240));
            let inv = h.inverse().expect("invertible");
            for p in [[0.0, 0.0], [319.0, 239.0], [160.5, 17.25], [3.0, 200.0]] {
                let q = h.apply(p).expect("finite inside the image");
                let back = inv.apply(q).expect("finite");
                assert!((back[0] - p[0]).abs() < 1e-6 && (back[1] - p[1]).abs() < 1e-6, "{p:?} -> {q:?} -> {back:?}");
            }
        }
    }

    #[test]
    fn the_image_stays_in_front_and_the_scale_and_rotation_are_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let sampler = HomographySampler { perspective: 0.0, max_translation: 0.0, ..Default::default() };
        for _ in 0..200 {
            let h = sampler.sample(&mut rng, (101, 101));
            // Without tilt the map is a similarity about the centre (50, 50).
            let centre = h.apply([50.0, 50.0]).unwrap();
            assert!((centre[0] - 50.0).abs() < 1e-9 && (centre[1] - 50.0).abs() < 1e-9);
            let e = h.apply([60.0, 50.0]).unwrap();
            let (dx, dy) = (e[0] - 50.0, e[1] - 50.0);
            let scale = (dx * dx + dy * dy).sqrt() / 10.0;
            assert!((0.5 - 1e-9..=2.0 + 1e-9).contains(&scale), "scale {scale}");
            assert!(dy.atan2(dx).to_degrees().abs() <= 45.0 + 1e-9);
        }
        let tilted = HomographySampler::default();
        for _ in 0..200 {
            let h = tilted.sample(&mut rng, (64, 48));
            for corner in [[0.0, 0.0], [63.0, 0.0], [0.0, 47.0], [63.0, 47.0]] {
                assert!(h.apply(corner).is_some());
            }
        }
    }

    #[test]
    fn the_tensor_form_maps_points_as_apply() {
        let h = Homography(Matrix3::new(0.9, -0.2, 12.0, 0.15, 1.1, -5.0, 0.0008, -0.0005, 1.0));
        let pts = [[10.0f32, 20.0], [63.5, 2.25]];
        let t = Tensor::new(&pts, &candle_core::Device::Cpu).unwrap();
        let got = h.apply_tensor(&t).unwrap().to_vec2::<f32>().unwrap();
        for (p, g) in pts.iter().zip(&got) {
            let want = h.apply([p[0] as f64, p[1] as f64]).unwrap();
            assert!((g[0] as f64 - want[0]).abs() < 1e-4 && (g[1] as f64 - want[1]).abs() < 1e-4, "{g:?} vs {want:?}");
        }
    }

    #[test]
    fn composition_order() {
        let a = Homography::translation(1.0, 0.0);
        let b = Homography(Matrix3::new(2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0));
        // b after a: (x + 1) * 2.
        assert_eq!(b.after(&a).apply([1.0, 1.0]), Some([4.0, 2.0]));
    }
}
