//! Time of verifying one pair of 2000 matches (1500 inliers, 500 outliers, 1 px
//! noise) on the calling thread, for each camera situation.

use std::time::Instant;

use rdd_colmap::geometry::synthetic::{generate, SceneKind, SceneSpec};
use rdd_colmap::geometry::{estimate_two_view_geometry, TwoViewGeometryOptions};

fn main() {
    let options = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
    for (name, kind, calibrated) in [
        ("calibrated (E, F, H)", SceneKind::General, true),
        ("uncalibrated (F, H)", SceneKind::General, false),
        ("planar, calibrated", SceneKind::Planar, true),
    ] {
        let mut times = Vec::new();
        for seed in 0..20 {
            let scene = generate(&SceneSpec { kind, num_inliers: 1500, num_outliers: 500, has_prior_focal_length: calibrated, seed, ..Default::default() });
            let start = Instant::now();
            let geometry = estimate_two_view_geometry(&scene.camera1, &scene.points1, &scene.camera2, &scene.points2, &scene.matches, &options)
                .expect("valid scene");
            times.push(start.elapsed().as_secs_f64() * 1e3);
            std::hint::black_box(geometry);
        }
        times.sort_by(f64::total_cmp);
        println!("{name:24} 2000 matches: median {:.2} ms, max {:.2} ms", times[times.len() / 2], times[times.len() - 1]);
    }
}
