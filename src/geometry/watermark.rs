//! Watermark detection (COLMAP's `DetectWatermarkMatches`): inliers that lie in
//! the border of both images and follow a pure image translation are a
//! watermark, time stamp or logo rather than scene geometry.

use nalgebra::Vector2;

use super::camera::ImageToCamera;
use super::ransac::{Estimator, LoRansac, RansacOptions};

/// Estimates a 2D translation `y = x + t` (COLMAP's `TranslationTransformEstimator<2>`).
#[derive(Debug, Default, Clone, Copy)]
pub struct TranslationEstimator;

impl Estimator for TranslationEstimator {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Vector2<f64>;
    const MIN_NUM_SAMPLES: usize = 1;

    /// The mean displacement (exact for one sample, least squares for more).
    fn estimate(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Vector2<f64>>) {
        let sum = x.iter().zip(y).fold(Vector2::zeros(), |s, (p, q)| s + (q - p));
        models.push(sum / x.len() as f64);
    }

    fn partial_residuals(&mut self, x: &[Vector2<f64>], y: &[Vector2<f64>], t: &Vector2<f64>, out: &mut [f64]) {
        for ((r, p), q) in out.iter_mut().zip(x).zip(y) {
            *r = (q - p - t).norm_squared();
        }
    }
}

/// Axis-aligned box of an image without its border of `border_ratio` times the diagonal.
struct InnerBox {
    min: f64,
    max_x: f64,
    max_y: f64,
}

impl InnerBox {
    fn new(camera: &impl ImageToCamera, border_ratio: f64) -> Self {
        let (w, h) = (camera.width() as f64, camera.height() as f64);
        let border = border_ratio * (w * w + h * h).sqrt();
        Self { min: border, max_x: w - border, max_y: h - border }
    }

    fn contains(&self, p: &Vector2<f64>) -> bool {
        p.x >= self.min && p.x <= self.max_x && p.y >= self.min && p.y <= self.max_y
    }
}

/// Parameters of the watermark test, from `TwoViewGeometryOptions`.
#[derive(Debug, Clone)]
pub struct WatermarkOptions {
    /// Border width as a fraction of the image diagonal.
    pub border_size: f64,
    /// Fraction of inliers that must be in the border and follow the translation.
    pub min_inlier_ratio: f64,
    /// Largest translation error (pixels) of a watermark inlier.
    pub max_error: f64,
    /// RANSAC settings (trials, confidence, seed).
    pub ransac: RansacOptions,
}

/// Whether the inliers (`inlier_mask` over `points1`/`points2`) look like a watermark.
pub fn is_watermark(
    camera1: &impl ImageToCamera,
    points1: &[Vector2<f64>],
    camera2: &impl ImageToCamera,
    points2: &[Vector2<f64>],
    inlier_mask: &[bool],
    options: &WatermarkOptions,
) -> bool {
    let (box1, box2) = (InnerBox::new(camera1, options.border_size), InnerBox::new(camera2, options.border_size));
    let mut inliers1 = Vec::new();
    let mut inliers2 = Vec::new();
    let mut num_in_border = 0usize;
    for ((p, q), _) in points1.iter().zip(points2).zip(inlier_mask).filter(|(_, &inlier)| inlier) {
        inliers1.push(*p);
        inliers2.push(*q);
        if !box1.contains(p) && !box2.contains(q) {
            num_in_border += 1;
        }
    }
    let num_inliers = inliers1.len();
    if num_inliers == 0 || (num_in_border as f64 / num_inliers as f64) < options.min_inlier_ratio {
        return false;
    }
    let ransac_options =
        RansacOptions { max_error: options.max_error, min_inlier_ratio: options.min_inlier_ratio, ..options.ransac.clone() };
    let report = LoRansac::new(&ransac_options, TranslationEstimator, TranslationEstimator).estimate(&inliers1, &inliers2);
    report.support.num_inliers as f64 / num_inliers as f64 >= options.min_inlier_ratio
}
