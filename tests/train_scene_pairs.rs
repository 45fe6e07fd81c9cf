//! Real-pair supervision on a real scene: COLMAP 3.8's own SIFT
//! reconstruction of four sceaux_castle photos, read back as training pairs
//! whose correspondences must land on the same scene content in both crops,
//! and a training step on a batch that mixes them with homography pairs.

use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rdd_colmap::train::data::{GroundTruth, PointMatches};
use rdd_colmap::train::photometric::Photometric;
use rdd_colmap::train::scene_pairs::ScenePairs;
use rdd_colmap::train::trainer::Trainer;
use rdd_colmap::train::warp::PlanarImage;

use crate::support::matching::colmap;
use crate::support::requirements::{met, Need};
use crate::support::training::tiny_run;

/// A scene folder (`images/`, `sparse/images.txt`) of the first four
/// sceaux_castle photos, reconstructed by COLMAP's SIFT pipeline.
fn reconstructed_scene(dir: &Path) -> PathBuf {
    let scene = dir.join("scene");
    let images = scene.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let source = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sceaux_castle");
    let mut photos: Vec<PathBuf> = std::fs::read_dir(&source).unwrap().map(|e| e.unwrap().path()).collect();
    photos.sort();
    for photo in &photos[..4] {
        std::fs::copy(photo, images.join(photo.file_name().unwrap())).unwrap();
    }
    let db = dir.join("sift.db");
    let (sparse, text) = (dir.join("sift"), scene.join("sparse"));
    std::fs::create_dir_all(&sparse).unwrap();
    std::fs::create_dir_all(&text).unwrap();
    let run = |args: &[&str]| {
        let out = colmap().args(args).output().unwrap();
        assert!(out.status.success(), "colmap {args:?}:\n{}", String::from_utf8_lossy(&out.stderr));
    };
    let (db, images, sparse_s, text_s) = (db.to_str().unwrap(), images.to_str().unwrap(), sparse.to_str().unwrap(), text.to_str().unwrap());
    // COLMAP 3.8 seeds its verification's RANSAC at random in each worker
    // thread (`--random_seed` does not reach them), so the reconstruction
    // differs by a few points from run to run; the bounds below leave a
    // wide margin for that.
    let extract = ["--ImageReader.single_camera", "1", "--SiftExtraction.use_gpu", "0"];
    run(&[&["feature_extractor", "--database_path", db, "--image_path", images][..], &extract].concat());
    run(&["exhaustive_matcher", "--database_path", db, "--SiftMatching.use_gpu", "0"]);
    run(&["mapper", "--database_path", db, "--image_path", images, "--output_path", sparse_s]);
    run(&["model_converter", "--input_path", &format!("{sparse_s}/0"), "--output_path", text_s, "--output_type", "TXT"]);
    scene
}

/// Normalised cross-correlation of the grey 9 x 9 patches of `a` and `b`
/// around two pixels; `None` near a border or on a flat patch.
fn patch_ncc(a: &PlanarImage, pa: [f64; 2], b: &PlanarImage, pb: [f64; 2]) -> Option<f64> {
    const R: i64 = 4;
    let grey_patch = |img: &PlanarImage, [x, y]: [f64; 2]| -> Option<Vec<f64>> {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        if cx < R || cy < R || cx + R >= img.width as i64 || cy + R >= img.height as i64 {
            return None;
        }
        let mut patch = Vec::new();
        for dy in -R..=R {
            for dx in -R..=R {
                let i = (cy + dy) as usize * img.width + (cx + dx) as usize;
                patch.push((0..3).map(|c| img.plane(c)[i] as f64).sum::<f64>() / 3.0);
            }
        }
        Some(patch)
    };
    let (p, q) = (grey_patch(a, pa)?, grey_patch(b, pb)?);
    let centred = |v: &[f64]| {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| x - mean).collect::<Vec<_>>()
    };
    let (p, q) = (centred(&p), centred(&q));
    let norm = (p.iter().map(|x| x * x).sum::<f64>() * q.iter().map(|x| x * x).sum::<f64>()).sqrt();
    (norm > 1e-6).then(|| p.iter().zip(&q).map(|(x, y)| x * y).sum::<f64>() / norm)
}

/// Mean NCC of the correspondences' patches, and of the same points with B's shifted by one in the list.
fn ncc_of_matches(a: &PlanarImage, b: &PlanarImage, m: &PointMatches) -> (f64, f64) {
    let pixel = |p: [f64; 2]| [p[0] * 4.0 + 1.5, p[1] * 4.0 + 1.5];
    let mean = |offset: usize| {
        let values: Vec<f64> =
            (0..m.a.len()).filter_map(|i| patch_ncc(a, pixel(m.a[i]), b, pixel(m.b[(i + offset) % m.b.len()]))).collect();
        values.iter().sum::<f64>() / values.len().max(1) as f64
    };
    (mean(0), mean(1))
}

#[test]
fn real_pairs_correspond_and_train_beside_homography_pairs() {
    if !met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = reconstructed_scene(dir.path());
    let pairs = ScenePairs::from_scenes(std::slice::from_ref(&scene), 128).unwrap();
    assert!(pairs.pairs() >= 3, "{} of the 6 image pairs share 64 3D points", pairs.pairs());

    let unchanged = Photometric { brightness: 0.0, contrast: (1.0, 1.0), blur_probability: 0.0, max_blur_sigma: 0.0, max_noise: 0.0 };
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut matched, mut shuffled) = (Vec::new(), Vec::new());
    for _ in 0..20 {
        let pair = pairs.pair(&mut rng, 128, &unchanged).unwrap();
        let GroundTruth::Reconstruction(m) = &pair.truth else { panic!("a scene pair with a homography") };
        assert!(m.a.len() >= 32 && m.a.len() == m.b.len());
        let (same, other) = ncc_of_matches(&pair.image_a, &pair.image_b, m);
        matched.push(same);
        shuffled.push(other);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    eprintln!("patch NCC: correspondences {:.3}, shuffled {:.3}", mean(&matched), mean(&shuffled));
    // Real viewpoint changes make corresponding patches alike, not equal
    // (measured 0.80-0.82 against 0.06-0.07 over seven runs).
    assert!(
        mean(&matched) > 0.5 && mean(&shuffled) < 0.2,
        "patch NCC of correspondences {} against shuffled {}",
        mean(&matched),
        mean(&shuffled)
    );

    let mut options = tiny_run(dir.path());
    options.scenes = vec![scene];
    options.scene_share = 0.5;
    options.batch = 2;
    let mut trainer = Trainer::new(options).unwrap();
    assert_eq!(trainer.scene_pairs(), pairs.pairs());
    let record = trainer.step().unwrap();
    assert!(record.descriptor.is_finite() && record.matchability.is_finite() && record.loss.is_finite(), "{record:?}");
}
