//! One image pair of the `match` pipeline at 2 threads: 4096 x 4096
//! keypoints with 256-d descriptors from a synthetic two-view scene (0.5 px
//! noise, 20 % outliers), timed in its two stages: dual-softmax matching
//! (goal <= 100 ms) and COLMAP-style verification of the matches (goal
//! <= 30 ms); then RDD*'s semi-dense matching of the same keypoints with
//! 8192 dense points an image after them (anchors, F, dense matches).
//!
//! `cargo bench --bench match_pair` prints the best and the median of the
//! runs; on a shared, busy machine the best is the figure to quote.
use std::time::{Duration, Instant};

use rdd_colmap::geometry::{estimate_two_view_geometry, TwoViewGeometryOptions};
use rdd_colmap::matching::{DualSoftmaxMatcher, PointSet, SemiDenseMatcher, SemiDenseOptions};
use rdd_colmap::synthetic::{MultiViewScene, MultiViewSpec, SceneView};

const KEYPOINTS: usize = 4096;
const DENSE: usize = 8192;
const DIM: usize = 256;
const THREADS: usize = 2;
const RUNS: usize = 15;

/// Best and median of `RUNS` timed calls after a warm-up call.
fn time<T>(mut f: impl FnMut() -> T) -> (Duration, Duration, T) {
    let mut out = f();
    let mut times = Vec::with_capacity(RUNS);
    for _ in 0..RUNS {
        let start = Instant::now();
        out = std::hint::black_box(f());
        times.push(start.elapsed());
    }
    times.sort();
    (times[0], times[RUNS / 2], out)
}

/// The first `n` keypoints of a view (they are shuffled).
fn truncated(view: &SceneView, n: usize) -> (Vec<nalgebra::Vector2<f64>>, Vec<f32>) {
    assert!(view.keypoints.len() >= n, "{} keypoints", view.keypoints.len());
    let points = view.keypoints[..n].iter().map(|&[x, y]| nalgebra::Vector2::new(x as f64, y as f64)).collect();
    (points, view.descriptors[..n * DIM].to_vec())
}

fn main() {
    let spec =
        MultiViewSpec { num_cameras: 2, num_points: 10_300, visibility: 1.0, arc_degrees: 20.0, dim: DIM, seed: 1, ..Default::default() };
    let scene = MultiViewScene::generate(&spec);
    let (all1, all_d1) = truncated(&scene.views[0], KEYPOINTS + DENSE);
    let (all2, all_d2) = truncated(&scene.views[1], KEYPOINTS + DENSE);
    let (points1, d1) = (all1[..KEYPOINTS].to_vec(), &all_d1[..KEYPOINTS * DIM]);
    let (points2, d2) = (all2[..KEYPOINTS].to_vec(), &all_d2[..KEYPOINTS * DIM]);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().expect("thread pool");
    let matcher = DualSoftmaxMatcher::default();
    let options = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
    pool.install(|| {
        let (best, median, matches) = time(|| matcher.match_descriptors(d1, KEYPOINTS, d2, KEYPOINTS, DIM).expect("valid descriptors"));
        let matches: Vec<[u32; 2]> = matches.iter().map(|m| [m.i, m.j]).collect();
        println!(
            "matching     {KEYPOINTS} x {KEYPOINTS}, {DIM}-d, {THREADS} threads: best {:.1} ms, median {:.1} ms ({} matches)",
            ms(best),
            ms(median),
            matches.len()
        );
        let (camera1, camera2) = (&scene.views[0].camera, &scene.views[1].camera);
        let (best, median, geometry) =
            time(|| estimate_two_view_geometry(camera1, &points1, camera2, &points2, &matches, &options).expect("valid matches"));
        println!(
            "verification {} matches (E, F, H, pose): best {:.1} ms, median {:.1} ms ({:?}, {} inliers)",
            matches.len(),
            ms(best),
            ms(median),
            geometry.config,
            geometry.inlier_matches.len()
        );
        let semi_dense = SemiDenseMatcher { matcher: matcher.clone(), options: SemiDenseOptions::default() };
        let (a, b) = (PointSet { points: &all1, descriptors: &all_d1, sparse: KEYPOINTS }, PointSet { points: &all2, descriptors: &all_d2, sparse: KEYPOINTS });
        let (best, median, matches) = time(|| semi_dense.match_pair(&a, &b, DIM).expect("valid descriptors"));
        println!(
            "semi-dense   {KEYPOINTS} + {DENSE} x {KEYPOINTS} + {DENSE}, {DIM}-d, {THREADS} threads: best {:.1} ms, median {:.1} ms ({} matches)",
            ms(best),
            ms(median),
            matches.len()
        );
    });
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
