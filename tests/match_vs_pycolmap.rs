//! Our verification in the `match` pipeline against the real COLMAP: for
//! every pair that `rdd-colmap match` wrote, pycolmap 4.2.1's
//! `estimate_two_view_geometry` runs on the same cameras, keypoints and
//! matches (all read back from the database by pycolmap itself). The same
//! configuration on >= 90 % of the pairs and a median inlier-count
//! difference within 5 %, over calibrated, uncalibrated and planar scenes,
//! some with wrong matches from repeated texture and 2 px noise.
use crate::support::requirements;

use std::collections::BTreeMap;

use crate::support::compare::median;
use crate::support::matching::*;
use rdd_colmap::colmap::SchemaGeneration;
use rdd_colmap::synthetic::MultiViewSpec;
use requirements::Need;

/// For every verified pair: our config and inliers (as pycolmap reads them
/// from the database) and pycolmap's own estimate on the same matches.
const PYCOLMAP_REVERIFY: &str = r#"
import json, sys
import numpy as np
import pycolmap
db = pycolmap.Database.open(sys.argv[1])
options = pycolmap.TwoViewGeometryOptions()
options.compute_relative_pose = True
pair_ids, geometries = db.read_two_view_geometries()
rows = []
for pair_id, ours in zip(pair_ids, geometries):
    id1, id2 = pycolmap.pair_id_to_image_pair(pair_id)
    image1, image2 = db.read_image(id1), db.read_image(id2)
    camera1, camera2 = db.read_camera(image1.camera_id), db.read_camera(image2.camera_id)
    points1 = db.read_keypoints(id1)[:, :2].astype(np.float64)
    points2 = db.read_keypoints(id2)[:, :2].astype(np.float64)
    matches = db.read_matches(id1, id2)
    theirs = pycolmap.estimate_two_view_geometry(camera1, points1, camera2, points2, matches, options)
    rows.append([int(ours.config), len(ours.inlier_matches), int(theirs.config), len(theirs.inlier_matches), len(matches)])
db.close()
print(json.dumps(rows))
"#;

#[test]
fn geometries_of_the_pipeline_agree_with_pycolmap() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scenes = [
        ("calibrated", MultiViewSpec { num_cameras: 8, seed: 11, ..Default::default() }),
        (
            "uncalibrated",
            MultiViewSpec { num_cameras: 8, prior_focal_length: false, outlier_ratio: 0.4, noise_px: 1.0, seed: 12, ..Default::default() },
        ),
        ("planar", MultiViewSpec { num_cameras: 8, half_depth: 0.0, seed: 13, ..Default::default() }),
        ("wide", MultiViewSpec { num_cameras: 8, arc_degrees: 150.0, visibility: 0.5, num_points: 800, seed: 14, ..Default::default() }),
        // Wrong matches from repeated texture, noise near the 4 px threshold.
        (
            "repeated",
            MultiViewSpec { num_cameras: 8, outlier_ratio: 0.5, repeated_ratio: 0.8, noise_px: 2.0, seed: 15, ..Default::default() },
        ),
        (
            "repeated, uncalibrated",
            MultiViewSpec {
                num_cameras: 8,
                prior_focal_length: false,
                outlier_ratio: 0.5,
                repeated_ratio: 0.8,
                noise_px: 2.0,
                seed: 16,
                ..Default::default()
            },
        ),
    ];
    let mut rows = Vec::new();
    for (name, spec) in &scenes {
        let (db, _) = synthetic_database(dir.path(), &format!("{name}.db"), SchemaGeneration::Modern, spec);
        run_match_ok(&db, &["--pairs", "exhaustive"]);
        let result = pycolmap_json(PYCOLMAP_REVERIFY, &[&db]);
        for row in result.as_array().unwrap() {
            let v: Vec<i64> = row.as_array().unwrap().iter().map(|x| x.as_i64().unwrap()).collect();
            rows.push((*name, v));
        }
    }
    let total = rows.len();
    assert_eq!(total, scenes.len() * 28, "one geometry a pair");
    let same = rows.iter().filter(|(_, v)| v[0] == v[2]).count();
    let differences: Vec<f64> = rows.iter().map(|(_, v)| (v[1] - v[3]).abs() as f64 / v[3].max(v[1]).max(1) as f64).collect();
    let wrong: i64 = rows.iter().map(|(_, v)| v[4] - v[3]).sum();
    eprintln!("{wrong} matches rejected by pycolmap over {total} pairs");
    let mut histogram: BTreeMap<(i64, i64), usize> = BTreeMap::new();
    for (_, v) in &rows {
        *histogram.entry((v[0], v[2])).or_default() += 1;
    }
    let median_difference = median(differences);
    eprintln!(
        "{same}/{total} same configuration ({:.1} %), median inlier difference {:.2} %, (ours, pycolmap) configs {histogram:?}",
        100.0 * same as f64 / total as f64,
        100.0 * median_difference
    );
    let configs: std::collections::BTreeSet<i64> = rows.iter().map(|(_, v)| v[2]).collect();
    assert!(
        configs.contains(&2) && configs.contains(&3) && configs.contains(&4),
        "calibrated, uncalibrated and planar pairs expected: {configs:?}"
    );
    assert!(same as f64 >= 0.9 * total as f64, "{same}/{total} configurations agree");
    assert!(median_difference <= 0.05, "median inlier difference {median_difference}");
}
