//! End to end: a synthetic scene (10 cameras, 0.5 px noise, 20 % outliers,
//! noisy 256-d unit descriptors) written through our database layer,
//! `rdd-colmap match`, then the real mappers: COLMAP 3.8's `colmap mapper`
//! on a legacy database and pycolmap 4.2.1's `incremental_mapping` on a
//! modern one must each register every camera in one model, with relative
//! rotations within 0.1 degree of the truth.
use crate::support::requirements;

use std::path::Path;

use crate::support::matching::*;
use nalgebra::{Quaternion, UnitQuaternion};
use rdd_colmap::colmap::{Database, SchemaGeneration};
use rdd_colmap::geometry::TwoViewConfig;
use rdd_colmap::synthetic::{MultiViewScene, MultiViewSpec};
use requirements::Need;

const MAX_ROTATION_ERROR_DEG: f64 = 0.1;

fn spec(seed: u64) -> MultiViewSpec {
    MultiViewSpec { num_cameras: 10, seed, ..Default::default() }
}

/// Matching must verify every pair of this scene as CALIBRATED.
fn assert_all_pairs_calibrated(db: &Path, summary: &str, cameras: usize) {
    let pairs = cameras * (cameras - 1) / 2;
    assert_eq!(summary_count(summary, "matched"), pairs, "{summary}");
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    let images = db.images().unwrap();
    for (k, a) in images.iter().enumerate() {
        for b in &images[k + 1..] {
            let g = db.two_view_geometry(a.image_id, b.image_id).unwrap().expect("a geometry for every pair");
            assert_eq!(g.config, TwoViewConfig::Calibrated, "{} {}", a.name, b.name);
            assert!(g.inlier_matches.len() > 500, "{} {}: {} inliers", a.name, b.name, g.inlier_matches.len());
        }
    }
}

/// `(name, cam_from_world rotation)` of the images of `model/images.txt`.
fn read_colmap_text_rotations(model: &Path) -> Vec<(String, UnitQuaternion<f64>)> {
    let text = std::fs::read_to_string(model.join("images.txt")).expect("images.txt");
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    // Two lines an image: the pose, then its 2D points.
    lines
        .chunks(2)
        .map(|pair| {
            let f: Vec<&str> = pair[0].split_whitespace().collect();
            let q: Vec<f64> = f[1..5].iter().map(|v| v.parse().unwrap()).collect();
            (f[9].to_string(), UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])))
        })
        .collect()
}

#[test]
fn colmap_3_8_mapper_registers_every_camera_from_a_legacy_database() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (db, scene) = synthetic_database(dir.path(), "legacy.db", SchemaGeneration::Legacy, &spec(1));
    let summary = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_all_pairs_calibrated(&db, &summary, scene.views.len());

    let (images, sparse, text) = (dir.path().join("images"), dir.path().join("sparse"), dir.path().join("text"));
    for d in [&images, &sparse, &text] {
        std::fs::create_dir_all(d).unwrap();
    }
    let out = colmap()
        .arg("mapper")
        .arg("--database_path")
        .arg(&db)
        .arg("--image_path")
        .arg(&images)
        .arg("--output_path")
        .arg(&sparse)
        .output()
        .expect("run colmap mapper");
    let log = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "colmap mapper failed:\n{log}");
    let models: Vec<_> = std::fs::read_dir(&sparse).unwrap().collect();
    assert_eq!(models.len(), 1, "one model expected:\n{log}");
    let out = colmap()
        .arg("model_converter")
        .arg("--input_path")
        .arg(sparse.join("0"))
        .arg("--output_path")
        .arg(&text)
        .arg("--output_type")
        .arg("TXT")
        .output()
        .expect("run colmap model_converter");
    assert!(out.status.success(), "model_converter failed: {}", String::from_utf8_lossy(&out.stderr));
    let rotations = read_colmap_text_rotations(&text);
    assert_eq!(rotations.len(), scene.views.len(), "registered images:\n{log}");
    let error = max_relative_rotation_error(&rotations, &scene);
    eprintln!("COLMAP 3.8 mapper: {} of {} registered, worst relative rotation error {error:.4} deg", rotations.len(), scene.views.len());
    assert!(error < MAX_ROTATION_ERROR_DEG, "rotation error {error} deg");
}

/// Runs pycolmap's incremental mapping; prints, per model, the names and
/// cam_from_world quaternions (w, x, y, z) of its registered images.
const PYCOLMAP_MAPPING: &str = r#"
import json, sys
import pycolmap
database, images, output = sys.argv[1:4]
models = pycolmap.incremental_mapping(database, images, output)
result = []
for index, reconstruction in models.items():
    registered = []
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        x, y, z, w = [float(v) for v in pose.rotation.quat]
        registered.append([image.name, [w, x, y, z]])
    result.append(registered)
print(json.dumps(result))
"#;

#[test]
fn pycolmap_4_2_1_incremental_mapping_registers_every_camera_from_a_modern_database() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (db, scene) = synthetic_database(dir.path(), "modern.db", SchemaGeneration::Modern, &spec(2));
    let summary = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_all_pairs_calibrated(&db, &summary, scene.views.len());

    let (images, sparse) = (dir.path().join("images"), dir.path().join("sparse"));
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&sparse).unwrap();
    let models = pycolmap_json(PYCOLMAP_MAPPING, &[&db, &images, &sparse]);
    let models = models.as_array().expect("a list of models");
    assert_eq!(models.len(), 1, "one model expected: {models:?}");
    let rotations: Vec<(String, UnitQuaternion<f64>)> = models[0]
        .as_array()
        .unwrap()
        .iter()
        .map(|entry| {
            let q: Vec<f64> = entry[1].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            (entry[0].as_str().unwrap().to_string(), UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])))
        })
        .collect();
    assert_eq!(rotations.len(), scene.views.len(), "every camera registered");
    let error = max_relative_rotation_error(&rotations, &scene);
    eprintln!("pycolmap 4.2.1: {} of {} registered, worst relative rotation error {error:.4} deg", rotations.len(), scene.views.len());
    assert!(error < MAX_ROTATION_ERROR_DEG, "rotation error {error} deg");
}

#[test]
fn the_ground_truth_comparison_is_invariant_to_a_similarity_only() {
    // Guards the metric itself: the truth against itself under a global
    // rotation is 0; a perturbed camera is caught.
    let scene = MultiViewScene::generate(&MultiViewSpec { num_cameras: 4, num_points: 50, ..Default::default() });
    let global = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
    let mut estimated: Vec<(String, UnitQuaternion<f64>)> =
        scene.views.iter().map(|v| (v.name.clone(), v.cam_from_world.rotation * global)).collect();
    assert!(max_relative_rotation_error(&estimated, &scene) < 1e-9);
    estimated[2].1 = UnitQuaternion::from_euler_angles(0.0, 0.01, 0.0) * estimated[2].1;
    let error = max_relative_rotation_error(&estimated, &scene);
    assert!((error - 0.01f64.to_degrees()).abs() < 1e-6, "{error}");
}
