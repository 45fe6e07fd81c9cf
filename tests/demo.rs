//! `rdd-colmap demo` end to end at a small size, with the built-in model:
//! the rendered views, their ground-truth cameras, and a database with
//! keypoints for every view and verified pairs. COLMAP is kept off PATH so
//! that the outcome does not depend on how well the model registers the
//! views; the demo must then print the mapper command to run.
use std::path::Path;
use std::process::Command;

use rdd_colmap::colmap::{Database, SchemaGeneration};
use rdd_colmap::geometry::TwoViewConfig;

const VIEWS: usize = 6;
const WIDTH: u32 = 320;

#[test]
fn demo_renders_extracts_and_matches_without_colmap() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let no_colmap = dir.path().join("empty-path");
    std::fs::create_dir(&no_colmap).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_rdd-colmap"))
        .args(["demo", "--views", &VIEWS.to_string(), "--size", &WIDTH.to_string(), "--output"])
        .arg(&out)
        .env("PATH", &no_colmap)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "demo failed: {stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("COLMAP was not found"), "{stdout}");
    let db = out.join("database.db");
    let command = format!("colmap mapper --database_path {} --image_path {}", db.display(), out.join("images").display());
    assert!(stdout.contains(&command), "{stdout}");

    let names = check_images(&out.join("images"));
    check_cameras(&out.join("cameras.txt"), &names);
    check_database(&db, &names);
}

/// `VIEWS` PNGs of WIDTH x 3/4 WIDTH; returns their names.
fn check_images(images: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(images).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names.len(), VIEWS, "{names:?}");
    for name in &names {
        let image = image::open(images.join(name)).unwrap();
        assert_eq!((image.width(), image.height()), (WIDTH, WIDTH * 3 / 4), "{name}");
    }
    names
}

/// One line per image: the name, fx = 1.2 width, the principal point at the
/// centre, a unit quaternion and a translation.
fn check_cameras(path: &Path, names: &[String]) {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), names.len(), "{text}");
    for (line, name) in lines.iter().zip(names) {
        let fields: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(fields.len(), 11, "{line}");
        assert_eq!(fields[0], name);
        let v: Vec<f64> = fields[1..].iter().map(|f| f.parse().unwrap()).collect();
        assert_eq!(&v[..3], &[1.2 * WIDTH as f64, WIDTH as f64 / 2.0, (WIDTH * 3 / 4) as f64 / 2.0], "{line}");
        let norm: f64 = v[3..7].iter().map(|q| q * q).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-9, "{line}");
    }
}

/// Keypoints and descriptors for every view, a two-view geometry for every
/// pair (exhaustive matching with verification), some of them verified.
fn check_database(path: &Path, names: &[String]) {
    let db = Database::open(path, SchemaGeneration::Legacy).unwrap();
    let images = db.images().unwrap();
    let mut in_db: Vec<String> = images.iter().map(|i| i.name.clone()).collect();
    in_db.sort();
    assert_eq!(in_db, names);
    assert_eq!(db.num_cameras().unwrap(), 1, "the views share one camera");
    for image in &images {
        let keypoints = db.keypoints(image.image_id).unwrap().unwrap_or_default();
        assert!(!keypoints.is_empty(), "{} has no keypoints", image.name);
        assert!(db.has_descriptors(image.image_id).unwrap(), "{}", image.name);
    }
    let pairs = db.verified_pairs().unwrap();
    assert_eq!(pairs.len(), VIEWS * (VIEWS - 1) / 2, "every pair verified (exhaustive)");
    let with_model = pairs
        .iter()
        .filter(|&&(a, b)| {
            let geometry = db.two_view_geometry(a, b).unwrap().unwrap();
            !matches!(geometry.config, TwoViewConfig::Degenerate | TwoViewConfig::Undefined) && !geometry.inlier_matches.is_empty()
        })
        .count();
    assert!(with_model > 0, "no pair of the {} has a two-view geometry with inliers", pairs.len());
}
