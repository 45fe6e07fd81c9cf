//! Time of COLMAP-style two-view verification on a 2-thread pool (the goal:
//! at most 30 ms for the matches of one 4096 x 4096 pair).
//!
//! - "4096 x 4096 pair": the scene of `benches/match_pair.rs` (0.5 px noise),
//!   its ground-truth correspondences among the first 4096 keypoints of each
//!   view, E, F, H and the relative pose, as `match` verifies it;
//! - 2000-match scenes (1500 inliers, 500 outliers, 1 px noise) of each camera
//!   situation, and 1000-match ones (400 inliers) of the uncalibrated two, over
//!   20 seeds.
//!
//! `cargo bench --bench geometry` prints the best and the median; on a
//! shared, busy machine the best is the figure to quote. `-- pair` or
//! `-- 2000` runs only the benchmarks whose name contains the word.

use std::time::Instant;

use nalgebra::Vector2;
use rdd_colmap::geometry::{
    estimate_two_view_geometry, FeatureMatch, ImageToCamera, SimpleRadialCamera, TwoViewGeometry, TwoViewGeometryOptions,
};
use rdd_colmap::synthetic::{MultiViewScene, MultiViewSpec, SceneKind, SceneView, TwoViewScene, TwoViewSpec};

const THREADS: usize = 2;
const KEYPOINTS: usize = 4096;
const RUNS: usize = 15;

fn main() {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().expect("thread pool");
    let options = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
    // Cargo passes `--bench` to harness-less benchmarks; any other word filters.
    let filter = std::env::args().skip(1).find(|a| !a.starts_with("--")).unwrap_or_default();
    pool.install(|| {
        if "4096 pair".contains(&filter) {
            bench_pair(&options);
        }
        if "2000 1000 matches".contains(&filter) {
            bench_two_thousand(&options);
        }
    });
}

/// Milliseconds of one call, and what it returned.
fn timed<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let start = Instant::now();
    let out = std::hint::black_box(f());
    (start.elapsed().as_secs_f64() * 1e3, out)
}

/// "best .. ms, median .. ms" of unsorted times.
fn summary(mut times: Vec<f64>) -> String {
    times.sort_by(f64::total_cmp);
    format!("best {:.2} ms, median {:.2} ms", times[0], times[times.len() / 2])
}

fn verify(
    camera1: &impl ImageToCamera,
    points1: &[Vector2<f64>],
    camera2: &impl ImageToCamera,
    points2: &[Vector2<f64>],
    matches: &[FeatureMatch],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    estimate_two_view_geometry(camera1, points1, camera2, points2, matches, options).expect("valid scene")
}

fn bench_pair(options: &TwoViewGeometryOptions) {
    let spec = MultiViewSpec { num_cameras: 2, num_points: 3400, visibility: 1.0, arc_degrees: 20.0, seed: 1, ..Default::default() };
    let scene = MultiViewScene::generate(&spec);
    let (view1, view2) = (&scene.views[0], &scene.views[1]);
    let (points1, points2) = (pixels(view1), pixels(view2));
    let matches = true_matches(view1, view2);
    let run = || verify(&view1.camera, &points1, &view2.camera, &points2, &matches, options);
    let geometry = run();
    let times = (0..RUNS).map(|_| timed(run).0).collect();
    println!(
        "{KEYPOINTS} x {KEYPOINTS} pair, {} matches (E, F, H, pose), {THREADS} threads: {} ({:?}, {} inliers)",
        matches.len(),
        summary(times),
        geometry.config,
        geometry.inlier_matches.len()
    );
}

/// The first `KEYPOINTS` keypoints of a view (they are shuffled), as pixels.
fn pixels(view: &SceneView) -> Vec<Vector2<f64>> {
    view.keypoints[..KEYPOINTS].iter().map(|&[x, y]| Vector2::new(x as f64, y as f64)).collect()
}

/// Pairs of keypoints (among the first `KEYPOINTS`) that see the same 3D point.
fn true_matches(view1: &SceneView, view2: &SceneView) -> Vec<FeatureMatch> {
    let mut keypoint_of_point = std::collections::HashMap::new();
    for (j, id) in view2.point_ids[..KEYPOINTS].iter().enumerate() {
        if let Some(id) = id {
            keypoint_of_point.insert(*id, j as u32);
        }
    }
    view1.point_ids[..KEYPOINTS].iter().enumerate().filter_map(|(i, id)| Some([i as u32, *keypoint_of_point.get(&(*id)?)?])).collect()
}

fn bench_two_thousand(options: &TwoViewGeometryOptions) {
    // Focal priors and camera ids: two images of one camera without a prior
    // take the shared-focal path, a prior on one camera only the one-sided path.
    let (both, none, first) = ([true, true], [false, false], [true, false]);
    for (name, kind, priors, camera_ids, (num_inliers, num_outliers)) in [
        ("calibrated (E, F, H)", SceneKind::General, both, [None, None], (1500, 500)),
        ("uncalibrated (F, H)", SceneKind::General, none, [Some(1), Some(2)], (1500, 500)),
        ("shared focal (SF, H)", SceneKind::General, none, [Some(1), Some(1)], (1500, 500)),
        ("one-sided focal (OF, H)", SceneKind::General, first, [Some(1), Some(2)], (1500, 500)),
        ("planar, calibrated", SceneKind::Planar, both, [None, None], (1500, 500)),
        ("uncalibrated (F, H)", SceneKind::General, none, [Some(1), Some(2)], (400, 600)),
        ("shared focal (SF, H)", SceneKind::General, none, [Some(1), Some(1)], (400, 600)),
        ("one-sided focal (OF, H)", SceneKind::General, first, [Some(1), Some(2)], (400, 600)),
    ] {
        let mut times = Vec::new();
        let mut inliers = 0;
        for seed in 0..20 {
            let scene = TwoViewScene::generate(&TwoViewSpec { kind, num_inliers, num_outliers, seed, ..Default::default() });
            let camera = |c: &SimpleRadialCamera, i: usize| SimpleRadialCamera {
                camera_id: camera_ids[i],
                has_prior_focal_length: priors[i],
                ..c.clone()
            };
            let (camera1, camera2) = (camera(&scene.camera1, 0), camera(&scene.camera2, 1));
            let (ms, geometry) = timed(|| verify(&camera1, &scene.points1, &camera2, &scene.points2, &scene.matches, options));
            times.push(ms);
            inliers += geometry.inlier_matches.len();
        }
        let matches = num_inliers + num_outliers;
        println!("{name:24} {matches} matches ({num_inliers} true), 20 seeds: {} ({inliers} inliers in all)", summary(times));
    }
}
