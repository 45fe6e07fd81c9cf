//! `match` end to end on 50 synthetic images, exhaustive (1225 pairs), at
//! 2 threads: features read from the database through the cache, matched,
//! verified and written pair by pair; the figure is pairs per second.
//!
//! `MATCH_BENCH_KEYPOINTS` sets the keypoints an image (default 2048). The
//! best of the runs is the figure to quote on a shared, busy machine.
use std::time::Instant;

use rdd_colmap::colmap::{Database, SchemaGeneration};
use rdd_colmap::match_pipeline::{match_database, MatchOptions};
use rdd_colmap::pairs::PairStrategy;
use rdd_colmap::synthetic::{MultiViewScene, MultiViewSpec};

const IMAGES: usize = 50;
const THREADS: usize = 2;
const RUNS: usize = 3;

fn main() {
    let keypoints: usize = std::env::var("MATCH_BENCH_KEYPOINTS").ok().and_then(|v| v.parse().ok()).unwrap_or(2048);
    let dir = tempfile::tempdir().expect("temporary directory");
    let path = dir.path().join("bench.db");
    // 20 % outliers on top of the projected points: points = 0.8 keypoints.
    let spec = MultiViewSpec {
        num_cameras: IMAGES,
        num_points: keypoints * 4 / 5,
        visibility: 1.0,
        arc_degrees: 60.0,
        seed: 3,
        ..Default::default()
    };
    let scene = MultiViewScene::generate(&spec);
    let db = Database::open(&path, SchemaGeneration::Legacy).expect("create database");
    scene.write(&db).expect("write scene");
    drop(db);
    let mean_keypoints = scene.views.iter().map(|v| v.keypoints.len()).sum::<usize>() / IMAGES;

    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().expect("thread pool");
    let options = MatchOptions { strategy: PairStrategy::Exhaustive, overwrite: true, ..Default::default() };
    let mut rates = Vec::new();
    for run in 0..RUNS {
        let start = Instant::now();
        let summary = pool.install(|| match_database(&path, &options, &())).expect("match");
        let seconds = start.elapsed().as_secs_f64();
        let rate = summary.pairs_matched as f64 / seconds;
        println!(
            "run {run}: {} pairs of {IMAGES} images (~{mean_keypoints} keypoints) in {seconds:.1} s: {rate:.1} pairs/s, {} verified, mean {:.0} matches / {:.0} inliers",
            summary.pairs_matched,
            summary.pairs_verified,
            summary.mean_matches(),
            summary.mean_inliers()
        );
        rates.push(rate);
    }
    rates.sort_by(f64::total_cmp);
    println!("exhaustive, {IMAGES} images, {THREADS} threads: best {:.1} pairs/s, median {:.1} pairs/s", rates[RUNS - 1], rates[RUNS / 2]);
}
