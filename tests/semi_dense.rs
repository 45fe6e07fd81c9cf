//! RDD* in COLMAP: `extract --dense N` stores each image's dense points as
//! ordinary keypoints after its sparse ones (the split in a table of ours),
//! plain `match` keeps to the sparse keypoints, `match --semi-dense` adds
//! the dense matches between stored points, and COLMAP 3.8's mapper and
//! pycolmap 4.2.1 read the database and build more points from it, on six
//! fountain-P11 photos; and the dense matching against the reference's own
//! on the fixture of `fixtures/semi_dense` (needs nothing outside the repository).
use crate::support::requirements;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::support::matching::{colmap_3_8_largest_model, pycolmap_json};
use rdd_colmap::colmap::{Database, SchemaGeneration};
use requirements::Need;

/// Dense points an image: the N at which RDD*'s goal (at least twice sparse matching's 3D points) is set.
const DENSE: usize = 8192;

fn rdd_colmap(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rdd-colmap")).args(args).output().unwrap()
}

fn ok(args: &[&str]) {
    let out = rdd_colmap(args);
    assert!(out.status.success(), "rdd-colmap {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
}

/// Six fountain-P11 photos in `dir/images`.
fn photos(dir: &Path) -> PathBuf {
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/images/strecha/fountain-P11/images");
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for k in 0..6 {
        let name = format!("{k:04}.jpg");
        std::fs::copy(source.join(&name), images.join(&name)).unwrap();
    }
    images
}

/// Per image id: (keypoints, sparse keypoints recorded).
fn points(db: &Path) -> HashMap<u32, (usize, Option<usize>)> {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    let sparse = db.sparse_counts().unwrap();
    db.images()
        .unwrap()
        .into_iter()
        .map(|i| (i.image_id, (db.keypoints(i.image_id).unwrap().unwrap().len(), sparse.get(&i.image_id).copied())))
        .collect()
}

/// A pair of image ids and its matches.
type PairMatches = ((u32, u32), Vec<[u32; 2]>);

/// Every pair's matches.
fn all_matches(db: &Path) -> Vec<PairMatches> {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    db.matched_pairs().unwrap().into_iter().map(|(a, b)| ((a, b), db.matches(a, b).unwrap().unwrap())).collect()
}

#[test]
fn dense_points_are_keypoints_that_semi_dense_matching_tracks() {
    if !requirements::met(&[Need::Shared, Need::Colmap, Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = photos(dir.path());
    let db = dir.path().join("dense.db");
    let db_arg = db.to_str().unwrap();
    // The reference's 4096 keypoints beside the dense points, as RDD* pairs
    // them (the built-in model's own default of 8192 sparse keypoints
    // already gives 7279 points here, and semi-dense 1.96x that).
    let (images_arg, dense) = (images.to_str().unwrap(), DENSE.to_string());
    ok(&["extract", "--quiet", "--database", db_arg, "--image-path", images_arg, "--max-keypoints", "4096", "--dense", &dense]);
    let counts = points(&db);
    assert_eq!(counts.len(), 6);
    for (id, (all, sparse)) in &counts {
        let sparse = sparse.unwrap_or_else(|| panic!("image {id} records its sparse keypoints"));
        assert_eq!(*all, sparse + DENSE, "image {id}: keypoints then {DENSE} dense points");
    }
    // pycolmap reads every point as a keypoint, with its descriptor.
    let script = "import sys, json, pycolmap\ndb = pycolmap.Database.open(sys.argv[1])\nprint(json.dumps({i.image_id: [len(db.read_keypoints(i.image_id)), db.read_descriptors(i.image_id).data.shape[0]] for i in db.read_all_images()}))";
    let copy = dir.path().join("pycolmap.db");
    std::fs::copy(&db, &copy).unwrap();
    let read = pycolmap_json(script, &[&copy]);
    for (id, (all, _)) in &counts {
        assert_eq!(read[id.to_string()], serde_json::json!([all, all]), "pycolmap reads image {id}");
    }

    let sparse_db = dir.path().join("sparse.db");
    std::fs::copy(&db, &sparse_db).unwrap();
    ok(&["match", "--quiet", "--database", sparse_db.to_str().unwrap()]);
    let sparse_of = |id: u32| counts[&id].1.unwrap() as u32;
    for ((a, b), matches) in all_matches(&sparse_db) {
        assert!(matches.iter().all(|m| m[0] < sparse_of(a) && m[1] < sparse_of(b)), "plain match keeps to the keypoints ({a}, {b})");
    }

    ok(&["match", "--quiet", "--semi-dense", "--database", db_arg]);
    let semi = all_matches(&db);
    let dense_matches: usize =
        semi.iter().map(|((a, b), m)| m.iter().filter(|m| m[0] >= sparse_of(*a) && m[1] >= sparse_of(*b)).count()).sum();
    let mixed = semi.iter().any(|((a, b), m)| m.iter().any(|m| (m[0] >= sparse_of(*a)) != (m[1] >= sparse_of(*b))));
    assert!(!mixed, "a match joins two keypoints or two dense points");
    let sparse_total: usize = all_matches(&sparse_db).iter().map(|(_, m)| m.len()).sum();
    assert!(dense_matches > sparse_total / 2, "{dense_matches} dense matches beside {sparse_total} sparse ones");

    let (registered_sparse, points_sparse) = colmap_3_8_largest_model(&sparse_db, &images, &dir.path().join("a"));
    let (registered_semi, points_semi) = colmap_3_8_largest_model(&db, &images, &dir.path().join("b"));
    eprintln!(
        "COLMAP 3.8: sparse {registered_sparse} images, {points_sparse} points; semi-dense {registered_semi} images, {points_semi} points"
    );
    assert_eq!((registered_sparse, registered_semi), (6, 6), "every image registered both ways");
    assert!(points_semi >= 2 * points_sparse, "semi-dense at least doubles the points");
}

#[test]
fn semi_dense_matching_needs_dense_points() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = photos(dir.path());
    let db = dir.path().join("plain.db");
    let db_arg = db.to_str().unwrap();
    ok(&["extract", "--quiet", "--database", db_arg, "--image-path", images.to_str().unwrap(), "--max-keypoints", "256"]);
    let out = rdd_colmap(&["match", "--quiet", "--semi-dense", "--database", db_arg]);
    assert_eq!(out.status.code(), Some(3), "an unsuitable database");
    assert!(String::from_utf8_lossy(&out.stderr).contains("extract --dense N"), "{}", String::from_utf8_lossy(&out.stderr));
}

// ------------------------------------------------- parity with the reference

/// The reference's dense matching on a synthetic pair
/// (`scripts/make_semi_dense_fixture.py`): the same anchors; with the
/// reference's fundamental matrix (poselib's, which ours need not equal) and
/// its either-offset test, the same dense matches kept, moved onto their
/// epipolar lines to within 0.01 px (the reference computes in float32:
/// about 1e-4 px at these coordinates).
#[test]
fn dense_matching_matches_the_reference() {
    use candle_core::{DType, Device, Tensor};
    use nalgebra::{Matrix3, Vector2};
    use rdd_colmap::matching::{DualSoftmaxMatcher, LineTest, PointSet, SemiDenseMatcher, SemiDenseOptions};
    use std::collections::HashSet;

    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/semi_dense/pair.safetensors");
    let fixture = candle_core::safetensors::load(path, &Device::Cpu).unwrap();
    let floats = |key: &str| fixture[key].to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1::<f64>().unwrap();
    let pairs = |key: &str| -> Vec<[u32; 2]> {
        let t: &Tensor = &fixture[key];
        t.to_dtype(DType::I64).unwrap().to_vec2::<i64>().unwrap().into_iter().map(|r| [r[0] as u32, r[1] as u32]).collect()
    };
    let points = |key: &str| floats(key).chunks(2).map(|p| Vector2::new(p[0], p[1])).collect::<Vec<_>>();
    let dim = fixture["descriptors_a"].dim(1).unwrap();
    let matcher = DualSoftmaxMatcher { inv_temperature: 20.0, threshold: 0.01, ..Default::default() };
    let descriptors = |k: &str| floats(k).into_iter().map(|v| v as f32).collect::<Vec<f32>>();

    let (da, db) = (descriptors("descriptors_a"), descriptors("descriptors_b"));
    let anchors: Vec<[u32; 2]> =
        matcher.match_descriptors(&da, da.len() / dim, &db, db.len() / dim, dim).unwrap().into_iter().map(|m| [m.i, m.j]).collect();
    assert_eq!(anchors, pairs("anchors"), "the same anchors, in the same order");

    // Dense points only (sparse = 0): indices are the dense ones.
    let (pa, pb) = (points("dense_a"), points("dense_b"));
    let (dda, ddb) = (descriptors("dense_descriptors_a"), descriptors("dense_descriptors_b"));
    let (a, b) = (PointSet { points: &pa, descriptors: &dda, sparse: 0 }, PointSet { points: &pb, descriptors: &ddb, sparse: 0 });
    let f = Matrix3::from_row_slice(&floats("fundamental"));
    let reference = SemiDenseMatcher { matcher, options: SemiDenseOptions { line_test: LineTest::EitherOffset, ..Default::default() } };
    let ours = reference.dense_matches(&f, &a, &b, dim).unwrap();
    let kept = pairs("kept");
    let refined = points("refined_b");
    let theirs: HashMap<[u32; 2], Vector2<f64>> = kept.iter().copied().zip(refined).collect();
    let common: Vec<_> = ours.iter().filter(|m| theirs.contains_key(&m.indices)).collect();
    assert!(
        common.len() as f64 >= 0.99 * kept.len().max(ours.len()) as f64,
        "{} common of {} ours, {} theirs",
        common.len(),
        ours.len(),
        kept.len()
    );
    let worst = common.iter().map(|m| (m.on_line - theirs[&m.indices]).norm()).fold(0.0, f64::max);
    assert!(worst < 0.01, "refined positions differ by up to {worst} px");
    let dense_found: HashSet<[u32; 2]> = ours.iter().map(|m| m.indices).collect();
    assert!(kept.iter().all(|m| dense_found.contains(m)), "every match the reference keeps");
    // Our distance test keeps a subset.
    let strict = SemiDenseMatcher { options: SemiDenseOptions::default(), ..reference.clone() }.dense_matches(&f, &a, &b, dim).unwrap();
    assert!(strict.len() <= ours.len() && strict.iter().all(|m| dense_found.contains(&m.indices)));
    eprintln!(
        "dense parity: {} of {} kept as the reference, worst {worst:.2e} px; the distance test keeps {}",
        common.len(),
        kept.len(),
        strict.len()
    );
}
