//! Throughput of `extract` end to end on 20 real photos (10 of
//! `sacre_coeur`, 10 of `sceaux_castle`), and the share of the time spent
//! outside the network (decode, resize, EXIF, database), which should stay
//! under 10 %.
//!
//! Random weights of the small `v2_mini_shared` architecture by default (a
//! smaller network makes the overhead share larger, so this is the harder
//! case); `RDD_BENCH_CONFIG=path.yaml` picks another architecture,
//! `RDD_BENCH_MAX_IMAGE_SIZE` (default 1024) and `RDD_BENCH_MAX_KEYPOINTS`
//! (default 4096) the sizes. Run: `cargo bench --bench extract_throughput`.
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use candle_core::Device;
use rdd_colmap::colmap::SchemaGeneration;
use rdd_colmap::extract::{extract_batch, open_database, BatchOptions, Summary};
use rdd_colmap::model::architecture::Architecture;
use rdd_colmap::model::config;
use rdd_colmap::model::weights::RandomWeights;
use rdd_colmap::model::{Compute, Rdd};

const TARGET_OUTSIDE_SHARE: f64 = 0.10;

fn shared() -> PathBuf {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared");
    assert!(path.exists(), "{} is missing: the benchmark needs its photos", path.display());
    path
}

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// A folder of links to the first 10 photos of each set.
fn photo_folder(dir: &Path) -> PathBuf {
    let folder = dir.join("photos");
    for set in ["sacre_coeur", "sceaux_castle"] {
        let source = shared().join("images").join(set);
        let mut names: Vec<PathBuf> = std::fs::read_dir(&source).unwrap().map(|e| e.unwrap().path()).collect();
        names.sort();
        assert!(names.len() >= 10, "{} holds fewer than 10 photos", source.display());
        std::fs::create_dir_all(folder.join(set)).unwrap();
        for path in &names[..10] {
            std::os::unix::fs::symlink(path, folder.join(set).join(path.file_name().unwrap())).unwrap();
        }
    }
    folder
}

fn model() -> Rdd {
    let yaml = std::env::var_os("RDD_BENCH_CONFIG").map(PathBuf::from).unwrap_or_else(|| shared().join("parity/v2_mini_shared.yaml"));
    let resolved = config::resolve(Some(&yaml), None).expect("model config");
    let arch = Architecture::from_config(&resolved.config).expect("architecture");
    Rdd::new(&RandomWeights::new(0).var_builder(&Device::Cpu), arch, Compute::default()).expect("network")
}

fn run(db: &Path, options: &BatchOptions, model: &Rdd) -> Summary {
    let mut db = open_database(db, Some(SchemaGeneration::Legacy)).expect("database");
    extract_batch(&mut db, model, options, &mut ()).expect("extract")
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

fn main() -> ExitCode {
    let dir = tempfile::tempdir().unwrap();
    let photos = photo_folder(dir.path());
    let model = model();
    let max_keypoints = env_usize("RDD_BENCH_MAX_KEYPOINTS", 4096);
    let options = BatchOptions {
        max_image_size: env_usize("RDD_BENCH_MAX_IMAGE_SIZE", 1024),
        max_keypoints: Some(max_keypoints),
        ..BatchOptions::new(&photos)
    };
    // Warm-up on one photo (thread pools, allocator, page cache).
    let list = dir.path().join("one.txt");
    std::fs::write(&list, "sacre_coeur/02928139_3448003521.jpg\n").unwrap();
    run(&dir.path().join("warmup.db"), &BatchOptions { image_list: Some(list), ..options.clone() }, &model);

    let s = run(&dir.path().join("bench.db"), &options, &model);
    assert_eq!((s.extracted, s.failed), (20, 0), "all 20 photos extracted");
    let t = s.stages;
    let wall = secs(s.elapsed);
    let outside_wall = (wall - secs(t.network)) / wall;
    let busy = secs(t.decode) + secs(t.network) + secs(t.write);
    let outside_busy = (secs(t.decode) + secs(t.write)) / busy;
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "extract, {} photos, --max-image-size {} --max-keypoints {}, {} threads (load average {})",
        s.extracted,
        options.max_image_size,
        max_keypoints,
        rayon::current_num_threads(),
        load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
    );
    println!(
        "  end to end: {wall:.2} s, {:.3} images/s, {:.3} s per image, mean {:.0} keypoints",
        s.extracted as f64 / wall,
        s.seconds_per_image(),
        s.mean_keypoints()
    );
    println!(
        "  stage sums: network {:.2} s, decode+resize+EXIF {:.2} s (on {} decoding threads, overlapping the network), database {:.3} s; network waited {:.2} s for input",
        secs(t.network),
        secs(t.decode),
        options.decode_window,
        secs(t.write),
        secs(t.network_idle)
    );
    println!(
        "  outside the network: {:.1} % of the wall time, {:.1} % of the summed stage time (target < {:.0} %)",
        outside_wall * 100.0,
        outside_busy * 100.0,
        TARGET_OUTSIDE_SHARE * 100.0
    );
    if outside_wall < TARGET_OUTSIDE_SHARE {
        ExitCode::SUCCESS
    } else {
        println!("  ABOVE TARGET: more than {:.0} % of the wall time is outside the network", TARGET_OUTSIDE_SHARE * 100.0);
        ExitCode::FAILURE
    }
}
