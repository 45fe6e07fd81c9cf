//! The command line of `rdd-colmap match`: pair strategies and pairs
//! files, the errors a user meets (missing database, SIFT database, no
//! features, bad pairs file, bad options) and their exit codes.

use std::path::Path;

use crate::support::matching::*;
use rdd_colmap::colmap::{Camera, CameraModel, CameraRef, Database, SchemaGeneration};
use rdd_colmap::synthetic::MultiViewSpec;

fn scene() -> MultiViewSpec {
    MultiViewSpec { num_cameras: 8, num_points: 500, seed: 21, ..Default::default() }
}

/// Points seen from within 20 degrees of their facing direction only: the
/// neighbours on the arc overlap most, as retrieval expects of a real
/// collection. (Where every image sees the same points, as in `scene`, the
/// collection-trained VLADs all have negative mutual similarities.)
fn retrieval_scene() -> MultiViewSpec {
    MultiViewSpec { num_cameras: 8, num_points: 1000, visibility_window_degrees: 40.0, seed: 21, ..Default::default() }
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

fn verified_pairs(db: &Path) -> Vec<(u32, u32)> {
    Database::open(db, SchemaGeneration::Legacy).unwrap().verified_pairs().unwrap()
}

#[test]
fn sequential_and_retrieval_select_their_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = synthetic_database(dir.path(), "seq.db", SchemaGeneration::Legacy, &retrieval_scene());
    // Each of 8 frames with the next 2: 7 + 6 pairs.
    let summary = run_match_ok(&db, &["--pairs", "sequential", "--overlap", "2"]);
    assert_eq!(summary_count(&summary, "selected"), 13, "{summary}");
    let pairs = verified_pairs(&db);
    assert_eq!(pairs.len(), 13);
    assert!(pairs.iter().all(|&(a, b)| b - a <= 2), "{pairs:?}");

    // Retrieval finds the neighbours on the arc (image ids follow it).
    let (retrieval_db, _) = synthetic_database(dir.path(), "retrieval.db", SchemaGeneration::Legacy, &retrieval_scene());
    let summary = run_match_ok(&retrieval_db, &["--pairs", "retrieval", "--num-neighbors", "2"]);
    let selected = summary_count(&summary, "selected");
    assert!((7..=16).contains(&selected), "{summary}");
    assert!(summary.contains("retrieval, 2 neighbours"), "{summary}");
    let pairs = verified_pairs(&retrieval_db);
    assert!(pairs.iter().all(|&(a, b)| b - a <= 3), "retrieved pairs are arc neighbours: {pairs:?}");
    assert!(pairs.iter().filter(|&&(a, b)| b - a == 1).count() >= 6, "{pairs:?}");

    // auto on 8 images is exhaustive.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rdd-colmap")).arg("match").arg("--database_path").arg(&db).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let summary = String::from_utf8(out.stdout).unwrap();
    assert!(summary.contains("(exhaustive)"), "{summary}");
    assert_eq!(summary_count(&summary, "selected"), 28, "{summary}");
    assert_eq!(verified_pairs(&db).len(), 28);
}

#[test]
fn auto_switches_to_retrieval_above_the_threshold_and_loop_closure_adds_pairs() {
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = synthetic_database(dir.path(), "auto.db", SchemaGeneration::Legacy, &retrieval_scene());
    let summary = run_match_ok(&db, &["--exhaustive-if-fewer", "5", "--num-neighbors", "2", "--no-verify"]);
    assert!(summary.contains("(retrieval, 2 neighbours, re-ranked from 50 by the matches of 256 keypoints)"), "{summary}");
    assert!(summary_count(&summary, "selected") <= 16, "{summary}");
    let summary = run_match_ok(
        &db,
        &["--pairs", "sequential", "--overlap", "1", "--loop-closure-every", "2", "--num-neighbors", "3", "--no-verify", "--overwrite"],
    );
    assert!(summary.contains("loop closure every 2 frames with 3 neighbours"), "{summary}");
    assert!(summary_count(&summary, "selected") > 7, "loop closure adds pairs to the 7 sequential ones: {summary}");
}

#[test]
fn a_pairs_file_is_matched_canonically_and_its_errors_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let (db, scene) = synthetic_database(dir.path(), "file.db", SchemaGeneration::Modern, &scene());
    let name = |k: usize| scene.views[k].name.clone();
    let file = dir.path().join("pairs.txt");
    let text =
        format!("# hloc pairs\n{} {}\n{} {}\n\n{} {}\n{} {}\n", name(3), name(0), name(0), name(3), name(5), name(6), name(2), name(2));
    std::fs::write(&file, text).unwrap();
    let summary = run_match_ok(&db, &["--pairs-file", file.to_str().unwrap()]);
    assert_eq!(summary_count(&summary, "selected"), 2, "reversed duplicate and self pair dropped: {summary}");
    assert_eq!(verified_pairs(&db), vec![(1, 4), (6, 7)]);

    let unknown = dir.path().join("unknown.txt");
    std::fs::write(&unknown, format!("{} {}\n{} nowhere.png\n", name(0), name(1), name(1))).unwrap();
    let out = run_match(&db, &["--pairs-file", unknown.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("unknown.txt, line 2: unknown image `nowhere.png`"), "{}", stderr(&out));

    let malformed = dir.path().join("malformed.txt");
    std::fs::write(&malformed, format!("{}\n", name(0))).unwrap();
    let out = run_match(&db, &["--pairs-file", malformed.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("malformed.txt, line 1: expected `name1 name2`"), "{}", stderr(&out));

    let missing = dir.path().join("missing.txt");
    let out = run_match(&db, &["--pairs-file", missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("missing.txt"), "{}", stderr(&out));
    assert_eq!(verified_pairs(&db).len(), 2, "failed runs wrote nothing");
}

#[test]
fn a_sift_database_is_refused_with_exit_code_3() {
    for schema in [SchemaGeneration::Legacy, SchemaGeneration::Modern] {
        let dir = tempfile::tempdir().unwrap();
        let (db, _) = synthetic_database(dir.path(), "sift.db", schema, &scene());
        // What COLMAP's SIFT extractor leaves: 128 uint8 columns (type 0 in a modern database).
        let conn = rusqlite::Connection::open(&db).unwrap();
        conn.execute("UPDATE descriptors SET cols = 128, data = zeroblob(rows * 128)", []).unwrap();
        if schema == SchemaGeneration::Modern {
            conn.execute("UPDATE descriptors SET type = 0", []).unwrap();
        }
        drop(conn);
        let out = run_match(&db, &[]);
        assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
        assert!(stderr(&out).contains("COLMAP SIFT"), "{}", stderr(&out));
        assert_eq!(verified_pairs(&db).len(), 0);
    }
}

#[test]
fn missing_or_featureless_databases_exit_with_3_and_bad_options_with_1_or_2() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.db");
    let out = run_match(&missing, &[]);
    assert_eq!(out.status.code(), Some(3));
    assert!(stderr(&out).contains("does not exist"), "{}", stderr(&out));
    assert!(!missing.exists(), "matching never creates a database");

    let empty = dir.path().join("empty.db");
    {
        let db = Database::open(&empty, SchemaGeneration::Legacy).unwrap();
        let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 500.0, 640, 480);
        db.add_image_with_camera("a.png", CameraRef::New(&camera)).unwrap();
    }
    let out = run_match(&empty, &[]);
    assert_eq!(out.status.code(), Some(3));
    assert!(stderr(&out).contains("no images with keypoints and descriptors"), "{}", stderr(&out));

    let (db, _) = synthetic_database(dir.path(), "ok.db", SchemaGeneration::Legacy, &scene());
    let out = run_match(&db, &["--min-confidence", "2"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("min-confidence"), "{}", stderr(&out));
    let out = run_match(&db, &["--pairs", "sequential", "--overlap", "0"]);
    assert_eq!(out.status.code(), Some(2), "clap's usage error");
    let out = run_match(&db, &["--pairs", "everything"]);
    assert_eq!(out.status.code(), Some(2));
    assert_eq!(verified_pairs(&db).len(), 0);
}

/// Total inliers over the verified pairs with a model (config above DEGENERATE).
fn inliers(db: &Path) -> (usize, usize) {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    let pairs = db.verified_pairs().unwrap();
    let geometries: Vec<_> = pairs.iter().map(|&(a, b)| db.two_view_geometry(a, b).unwrap().unwrap()).collect();
    let with_model: Vec<_> = geometries.iter().filter(|g| !g.inlier_matches.is_empty()).collect();
    (with_model.len(), with_model.iter().map(|g| g.inlier_matches.len()).sum())
}

#[test]
fn colmap_verification_options_in_either_spelling_take_effect() {
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = synthetic_database(dir.path(), "scene.db", SchemaGeneration::Legacy, &MultiViewSpec { noise_px: 1.5, ..scene() });
    run_match_ok(&db, &["--pairs", "exhaustive"]);
    let (pairs, default_inliers) = inliers(&db);
    assert_eq!(pairs, 28, "every pair verified at COLMAP's defaults");

    // 3.8's spelling: a tighter error bound keeps fewer inliers.
    run_match_ok(&db, &["--pairs", "exhaustive", "--overwrite", "--SiftMatching.max_error", "1", "--SiftMatching.multiple_models", "0"]);
    let (_, tight) = inliers(&db);
    assert!(tight < default_inliers, "max_error 1 px: {tight} inliers, 4 px: {default_inliers}");
    // 4.x's spelling: more inliers required than any pair has.
    run_match_ok(&db, &["--pairs", "exhaustive", "--overwrite", "--TwoViewGeometry.min_num_inliers", "100000"]);
    assert_eq!(inliers(&db).0, 0, "no pair has 100000 inliers");
    run_match_ok(
        &db,
        &[
            "--pairs",
            "exhaustive",
            "--overwrite",
            "--max-error",
            "4",
            "--confidence",
            "0.999",
            "--max-num-trials",
            "10000",
            "--min-inlier-ratio",
            "0.25",
        ],
    );
    assert_eq!(inliers(&db), (pairs, default_inliers), "COLMAP's defaults given explicitly change nothing");
    let out = run_match(&db, &["--SiftMatching.multiple_models", "maybe"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
}
