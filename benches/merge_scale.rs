//! `merge` and a sharded retrieval `match` at scale, on synthetic features
//! (no network, no images): IMAGES images in SHARDS extract shards of
//! random keypoints and unit descriptors, merged into one database; then
//! the retrieval pair list every match shard computes (VLAD of every image,
//! 20 neighbours, without and with the default re-ranking) and one match
//! shard of a thousandth of the pairs.
//!
//! `cargo bench --bench merge_scale -- [IMAGES [KEYPOINTS [DIM [SHARDS]]]]`
//! (default 10000 256 128 10) runs IMAGES / 10 first, then IMAGES, so the
//! two merge rates show whether the merge is linear in the data.
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rdd_colmap::colmap::{
    Camera, CameraKey, CameraModel, CameraRef, CameraSharing, Database, Descriptors, SchemaGeneration, ShardRecord, ShardRole,
};
use rdd_colmap::match_pipeline::collection::Collection;
use rdd_colmap::match_pipeline::schedule::strategy_pairs;
use rdd_colmap::match_pipeline::{match_database, MatchOptions};
use rdd_colmap::pairs::{PairStrategy, RetrievalOptions};
use rdd_colmap::sharding::fingerprint::fingerprint;
use rdd_colmap::sharding::{merge_databases, Shard};

const WIDTH: u32 = 1024;
const HEIGHT: u32 = 768;
const NEIGHBOURS: usize = 20;

fn main() {
    rdd_colmap::process::configure();
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let arg = |i: usize, default: usize| args.get(i).copied().unwrap_or(default);
    let (images, keypoints, dim, shards) = (arg(0, 10_000), arg(1, 256), arg(2, 128), arg(3, 10));
    let dir = tempfile::tempdir().expect("temporary directory");
    for n in [images / 10, images] {
        let run = dir.path().join(format!("n{n}"));
        std::fs::create_dir(&run).expect("run folder");
        bench(&run, n, keypoints, dim, shards);
    }
}

fn bench(dir: &Path, images: usize, keypoints: usize, dim: usize, shards: usize) {
    let started = Instant::now();
    let inputs = write_shards(dir, images, keypoints, dim, shards);
    let bytes: u64 = inputs.iter().map(|p| std::fs::metadata(p).map_or(0, |m| m.len())).sum();
    println!(
        "{images} images x {keypoints} keypoints x {dim}-d in {shards} shards ({:.0} MB): written in {:.1} s",
        bytes as f64 / 1e6,
        started.elapsed().as_secs_f64()
    );

    let features = dir.join("features.db");
    let started = Instant::now();
    let summary = merge_databases(&inputs, &features, None, &()).expect("merge");
    let seconds = started.elapsed().as_secs_f64();
    assert_eq!(summary.images, images);
    println!("merge: {seconds:.1} s, {:.0} images/s, {:.0} MB/s", images as f64 / seconds, bytes as f64 / 1e6 / seconds);

    let db = Database::open_read_only(&features).expect("open merged");
    let started = Instant::now();
    let collection = Collection::read(&db).expect("collection");
    let vlad_only = PairStrategy::Retrieval(RetrievalOptions { num_neighbors: NEIGHBOURS, rerank: None });
    let pairs = strategy_pairs(&db, &collection, &vlad_only).expect("pairs");
    println!("retrieval pair list ({NEIGHBOURS} neighbours, VLAD): {} pairs in {:.1} s", pairs.len(), started.elapsed().as_secs_f64());
    let started = Instant::now();
    let strategy = PairStrategy::Retrieval(RetrievalOptions::new(NEIGHBOURS));
    let pairs = strategy_pairs(&db, &collection, &strategy).expect("pairs");
    let seconds = started.elapsed().as_secs_f64();
    println!("retrieval pair list ({NEIGHBOURS} neighbours, re-ranked): {} pairs in {seconds:.1} s", pairs.len());
    drop(db);

    let options = MatchOptions {
        strategy,
        output: Some(dir.join("matches_0.db")),
        shard: Some(Shard::new(0, 1000).expect("shard")),
        ..Default::default()
    };
    let started = Instant::now();
    let matched = match_database(&features, &options, &()).expect("match shard");
    println!("match shard 0/1000: {} pairs in {:.1} s (the pair list included)", matched.pairs_matched, started.elapsed().as_secs_f64());
    let rss = rdd_colmap::process::peak_rss_bytes().map_or("unknown".to_string(), |b| format!("{:.0} MB", b as f64 / 1e6));
    println!("peak RSS so far: {rss}");
}

/// Shard databases as `extract --shard K/N` leaves them: per-image cameras
/// (no EXIF), camera keys, finished shard records of one job.
fn write_shards(dir: &Path, images: usize, keypoints: usize, dim: usize, shards: usize) -> Vec<PathBuf> {
    let names: Vec<String> = (0..images).map(|i| format!("img_{i:06}.jpg")).collect();
    let job = fingerprint(names.iter().map(|n| n.as_bytes()));
    let key = CameraKey { sharing: CameraSharing::ByExif, exif_key: None };
    (0..shards)
        .map(|k| {
            let shard = Shard::new(k as u32, shards as u32).expect("shard");
            let path = dir.join(format!("extract_{k}.db"));
            let db = Database::open(&path, SchemaGeneration::Legacy).expect("create shard");
            let tx = db.begin().expect("transaction");
            for i in shard.range(images) {
                let mut rng = ChaCha8Rng::seed_from_u64(i as u64);
                let points: Vec<[f32; 2]> =
                    (0..keypoints).map(|_| [rng.random_range(0.0..WIDTH as f32), rng.random_range(0.0..HEIGHT as f32)]).collect();
                let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 1.2 * f64::from(WIDTH), WIDTH, HEIGHT);
                let descriptors = Descriptors::new(dim, unit_rows(&mut rng, keypoints, dim)).expect("descriptors");
                let (_, id) =
                    tx.add_image_with_features(&names[i], CameraRef::New(&camera), &points, &descriptors, "synthetic").expect("image");
                tx.write_camera_key(id, &key).expect("camera key");
            }
            tx.write_shard_record(&ShardRecord {
                role: ShardRole::Extract,
                index: shard.index,
                count: shard.count,
                job: job.clone(),
                finished: true,
            })
            .expect("shard record");
            tx.commit().expect("commit");
            path
        })
        .collect()
}

fn unit_rows(rng: &mut ChaCha8Rng, rows: usize, dim: usize) -> Vec<f32> {
    let mut values: Vec<f32> = (0..rows * dim).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    for row in values.chunks_mut(dim) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt().max(f32::MIN_POSITIVE);
        row.iter_mut().for_each(|v| *v /= norm);
    }
    values
}
