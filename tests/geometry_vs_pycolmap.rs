//! Our two-view geometries against the real COLMAP (`pycolmap.estimate_two_view_geometry`,
//! pycolmap 4.2.1) on the same cameras and matches: the same configuration on
//! >= 90 % of the pairs and a median inlier-count difference within 5 %.
//!
//! Needs the virtual environment `.venv-colmap` (created by `.ci/install-colmap.sh`,
//! or `python3 -m venv .venv-colmap && .venv-colmap/bin/pip install pycolmap==4.2.1 numpy`).
use crate::support::requirements;

use std::process::Command;

use crate::support::compare::median;
use rdd_colmap::geometry::{estimate_two_view_geometry, TwoViewConfig, TwoViewGeometryOptions};
use rdd_colmap::synthetic::{SceneKind, TwoViewScene, TwoViewSpec};
use requirements::Need;
use serde_json::{json, Value};

/// Calls pycolmap on every scene; returns (config code, inlier count) per scene.
const SCRIPT: &str = r#"
import json, sys
import numpy as np
import pycolmap

scenes = json.load(open(sys.argv[1]))
options = pycolmap.TwoViewGeometryOptions()
options.compute_relative_pose = True
results = []
for scene in scenes:
    cameras = []
    for camera_id, c in enumerate(scene["cameras"], start=1):
        # Distinct ids: a shared unknown focal takes COLMAP's shared-focal path.
        camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=c["width"], height=c["height"],
                                 params=c["params"], camera_id=camera_id)
        camera.has_prior_focal_length = c["has_prior_focal_length"]
        cameras.append(camera)
    geometry = pycolmap.estimate_two_view_geometry(
        cameras[0], np.array(scene["points1"], dtype=np.float64),
        cameras[1], np.array(scene["points2"], dtype=np.float64),
        np.array(scene["matches"], dtype=np.uint32), options)
    results.append([int(geometry.config), len(geometry.inlier_matches)])
json.dump(results, open(sys.argv[2], "w"))
"#;

/// Varied "real-ish" pairs: every scene kind, calibrated or not, 60 to 2500
/// matches, 10-50 % outliers, 0.5-2 px noise.
fn scenes() -> Vec<TwoViewScene> {
    let kinds = [
        (SceneKind::General, true),
        (SceneKind::General, false),
        (SceneKind::Planar, true),
        (SceneKind::Planar, false),
        (SceneKind::Rotation, true),
        (SceneKind::Rotation, false),
    ];
    let sizes = [(60, 10), (250, 100), (800, 400), (1500, 1000), (400, 400)];
    let mut scenes = Vec::new();
    let mut seed = 100;
    for (kind, calibrated) in kinds {
        for (i, &(num_inliers, num_outliers)) in sizes.iter().enumerate() {
            seed += 1;
            scenes.push(TwoViewScene::generate(&TwoViewSpec {
                kind,
                num_inliers,
                num_outliers,
                noise_px: [0.5, 1.0, 1.5, 2.0, 1.0][i],
                has_prior_focal_length: calibrated,
                seed,
                ..Default::default()
            }));
        }
    }
    scenes
}

fn to_json(scene: &TwoViewScene) -> Value {
    let camera = |c: &rdd_colmap::geometry::SimpleRadialCamera| {
        json!({
            "width": c.width, "height": c.height,
            "params": [c.focal_length, c.principal_point.x, c.principal_point.y, c.k],
            "has_prior_focal_length": c.has_prior_focal_length,
        })
    };
    let points = |p: &[nalgebra::Vector2<f64>]| p.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>();
    json!({
        "cameras": [camera(&scene.camera1), camera(&scene.camera2)],
        "points1": points(&scene.points1),
        "points2": points(&scene.points2),
        "matches": scene.matches,
    })
}

fn run_pycolmap(scenes: &[TwoViewScene]) -> Vec<(i32, usize)> {
    let python = requirements::pycolmap_python();
    let dir = tempfile::tempdir().expect("temporary directory");
    let (input, output, script) = (dir.path().join("scenes.json"), dir.path().join("results.json"), dir.path().join("verify.py"));
    std::fs::write(&input, serde_json::to_string(&scenes.iter().map(to_json).collect::<Vec<_>>()).unwrap()).unwrap();
    std::fs::write(&script, SCRIPT).unwrap();
    let status = Command::new(&python).arg(&script).arg(&input).arg(&output).status().expect("run pycolmap");
    assert!(status.success(), "pycolmap script failed ({status})");
    let results: Vec<(i32, usize)> = serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    assert_eq!(results.len(), scenes.len());
    results
}

#[test]
fn agrees_with_pycolmap_on_configurations_and_inliers() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let scenes = scenes();
    let reference = run_pycolmap(&scenes);
    let options = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
    let mut same_config = 0;
    let mut differences = Vec::new();
    for (i, (scene, &(colmap_config, colmap_inliers))) in scenes.iter().zip(&reference).enumerate() {
        let ours = estimate_two_view_geometry(&scene.camera1, &scene.points1, &scene.camera2, &scene.points2, &scene.matches, &options)
            .expect("valid scene");
        let agree = ours.config.code() == colmap_config;
        same_config += agree as usize;
        let our_inliers = ours.inlier_matches.len();
        if colmap_inliers > 0 || our_inliers > 0 {
            differences.push((our_inliers as f64 - colmap_inliers as f64).abs() / colmap_inliers.max(our_inliers) as f64);
        }
        eprintln!(
            "pair {i:2}: ours {:?} {our_inliers:4} inliers, pycolmap {:?} {colmap_inliers:4}{}",
            ours.config,
            TwoViewConfig::from_code(colmap_config),
            if agree { "" } else { "  <- differs" }
        );
    }
    let agreement = same_config as f64 / scenes.len() as f64;
    let median_difference = median(differences);
    eprintln!(
        "same configuration: {same_config}/{} ({:.1} %), median inlier difference {:.2} %",
        scenes.len(),
        100.0 * agreement,
        100.0 * median_difference
    );
    assert!(agreement >= 0.9, "configurations agree on {:.1} % of the pairs", 100.0 * agreement);
    assert!(median_difference <= 0.05, "median inlier difference {:.2} %", 100.0 * median_difference);
}
