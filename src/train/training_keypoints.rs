//! The keypoints stage 2 supervises in one image (the paper's section 3.4):
//! the top DKD keypoints of the score map plus as many random points at
//! non-salient positions, which let the losses also lower the scores of
//! places the detector does not yet fire on, so that it learns where not to.
use candle_core::{Result, Tensor};
use rand::Rng;

use super::score_sampling::{bilinear_at, points_tensor};
use super::soft_detection::{peaks, soft_detect_at, TRAINING_DKD};

/// Random points per image (the paper: 500, as many as DKD keypoints).
pub const RANDOM_POINTS: usize = 500;

/// Detected then random keypoints of one image.
#[derive(Debug, Clone)]
pub struct TrainingKeypoints {
    /// `[N, 2]` pixels; the first `detected` rows carry the soft-argmax graph.
    pub positions: Tensor,
    /// `[N]` score map at the positions (graph through the map and the positions).
    pub scores: Tensor,
    /// `[detected]` window dispersities of the DKD keypoints.
    pub dispersity: Tensor,
    pub detected: usize,
    /// The positions and scores as values (no graph), for matching and filtering.
    pub points: Vec<[f32; 2]>,
    pub score_values: Vec<f32>,
}

/// DKD keypoints of `scoremap` (`[1, 1, H, W]`, with its graph) plus
/// [`RANDOM_POINTS`] uniform random points, each farther than the DKD radius
/// from every keypoint kept before it (no duplicates of a detection).
pub fn training_keypoints(scoremap: &Tensor, rng: &mut impl Rng) -> Result<TrainingKeypoints> {
    let (_, _, h, w) = scoremap.dims4()?;
    let peaks = peaks(scoremap, &TRAINING_DKD)?;
    let soft = soft_detect_at(scoremap, &peaks, &TRAINING_DKD)?;
    let mut points = soft.positions.detach().to_vec2::<f32>()?.into_iter().map(|p| [p[0], p[1]]).collect::<Vec<_>>();
    let detected = points.len();
    let random = non_salient_points(&points, (w, h), rng);
    let positions =
        if random.is_empty() { soft.positions } else { Tensor::cat(&[&soft.positions, &points_tensor(&random, scoremap.device())?], 0)? };
    points.extend(random);
    let scores = bilinear_at(scoremap, &positions)?;
    let score_values = scores.detach().to_vec1::<f32>()?;
    Ok(TrainingKeypoints { positions, scores, dispersity: soft.dispersity, detected, points, score_values })
}

/// Up to [`RANDOM_POINTS`] uniform points in `[0, w-1] x [0, h-1]` not within
/// the DKD radius of `taken` or of each other (one draw each: a rejected draw
/// is not replaced, so the count is a pure function of the draws).
fn non_salient_points(taken: &[[f32; 2]], (w, h): (usize, usize), rng: &mut impl Rng) -> Vec<[f32; 2]> {
    let min_sq = (TRAINING_DKD.radius * TRAINING_DKD.radius) as f32;
    let mut kept: Vec<[f32; 2]> = Vec::with_capacity(RANDOM_POINTS);
    for _ in 0..RANDOM_POINTS {
        let p = [rng.random_range(0.0..=(w - 1) as f32), rng.random_range(0.0..=(h - 1) as f32)];
        let near = |q: &[f32; 2]| (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) < min_sq;
        if !taken.iter().any(near) && !kept.iter().any(near) {
            kept.push(p);
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn detections_come_first_and_random_points_keep_their_distance() {
        let (w, h) = (128, 112);
        let values: Vec<f32> = (0..w * h).map(|i| (((i * 37) % 101) as f32 / 101.0) * 0.8 + 0.1).collect();
        let map = Tensor::from_vec(values, (1, 1, h, w), &Device::Cpu).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let k = training_keypoints(&map, &mut rng).unwrap();
        assert!(k.detected > 10 && k.detected <= 500);
        assert_eq!(k.dispersity.dim(0).unwrap(), k.detected);
        let n = k.points.len();
        assert!(n > k.detected + 100, "{n} points for {} detections", k.detected);
        assert_eq!((k.positions.dim(0).unwrap(), k.scores.dim(0).unwrap(), k.score_values.len()), (n, n, n));
        for (i, p) in k.points.iter().enumerate().skip(k.detected) {
            assert!(p[0] >= 0.0 && p[0] <= (w - 1) as f32 && p[1] >= 0.0 && p[1] <= (h - 1) as f32);
            let too_close = k.points[..i].iter().any(|q| (q[0] - p[0]).hypot(q[1] - p[1]) < 2.0);
            assert!(!too_close, "random point {p:?} within the radius of an earlier one");
        }
    }
}
