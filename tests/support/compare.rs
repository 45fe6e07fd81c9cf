//! Comparisons shared by the model tests, with the parity README's tolerances.

use candle_core::Tensor;
use rdd_colmap::model::PointFeatures;

pub fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Max abs difference <= 1e-4 of the reference map's max abs value.
pub fn assert_map_close(name: &str, ours: &Tensor, reference: &Tensor) {
    assert_eq!(ours.dims(), reference.dims(), "{name}: shape");
    let (a, b) = (values(ours), values(reference));
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff / scale <= 1e-4, "{name}: max abs difference {diff} is {:.2e} of the map's max {scale}", diff / scale);
}

/// Reference points: keypoints, unit descriptors (`n x dim`), optional scores.
pub struct Reference<'a> {
    pub keypoints: &'a [[f32; 2]],
    pub descriptors: &'a [f32],
    pub scores: Option<&'a [f32]>,
}

/// Same count; >= 99% of the reference keypoints within 0.01 px of one of
/// ours, and the descriptors of those with cosine >= 0.9999 (scores within 1e-4).
pub fn assert_points_close(name: &str, ours: &PointFeatures, r: &Reference) {
    let n = r.keypoints.len();
    assert_eq!(ours.len(), n, "{name}: keypoint count");
    let dim = r.descriptors.len() / n.max(1);
    assert_eq!(ours.dim, dim, "{name}: descriptor size");
    let mut matched = 0;
    for (i, &rk) in r.keypoints.iter().enumerate() {
        let nearest = (0..ours.len()).min_by(|&a, &b| dist(ours.keypoints[a], rk).total_cmp(&dist(ours.keypoints[b], rk)));
        let Some(nearest) = nearest.filter(|&j| dist(ours.keypoints[j], rk) <= 0.01) else { continue };
        matched += 1;
        let d = &ours.descriptors[nearest * dim..(nearest + 1) * dim];
        let cos: f32 = d.iter().zip(&r.descriptors[i * dim..(i + 1) * dim]).map(|(a, b)| a * b).sum();
        assert!(cos >= 0.9999, "{name}: keypoint {i} descriptor cosine {cos}");
        if let Some(s) = r.scores {
            assert!((ours.scores[nearest] - s[i]).abs() <= 1e-4, "{name}: keypoint {i} score {} vs {}", ours.scores[nearest], s[i]);
        }
    }
    assert!(matched * 100 >= n * 99, "{name}: only {matched} of {n} keypoints within 0.01 px");
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

pub fn pairs(v: &[f32]) -> Vec<[f32; 2]> {
    v.chunks_exact(2).map(|p| [p[0], p[1]]).collect()
}

/// The median of `values` (the mean of the two middle ones for an even
/// count), as the pycolmap comparisons report inlier-count differences.
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}
