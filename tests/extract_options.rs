//! The `extract` command line: COLMAP's option spellings, the image walk,
//! camera options, the keypoints' default, `--quiet`, `--help`.
use crate::support::requirements;

use std::path::Path;

use crate::support::extract::*;
use rdd_colmap::colmap::{CameraModel, Database};
use requirements::Need;

#[test]
fn colmap_spellings_are_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 2, 96, 80);
    let list = dir.path().join("list.txt");
    std::fs::write(&list, "img_1.png\n").unwrap();
    let db = dir.path().join("db.db");
    let out = bin()
        .arg("extract")
        .arg("--weights")
        .arg(weights())
        .arg("--database_path")
        .arg(&db)
        .arg("--image_path")
        .arg(&images)
        .arg("--image_list_path")
        .arg(&list)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(image_names(&open(&db)), ["img_1.png"]);
}

#[test]
fn every_image_extension_in_any_case_is_found_recursively() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    let files = ["a.jpg", "sub/b.JPEG", "sub/deeper/c.png", "d.TIF", "e.tiff", "f.bmp", "g.WebP"];
    for (i, name) in files.iter().enumerate() {
        let path = images.join(name);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        // The image crate picks the encoder by extension, in lower case.
        let lower = path.with_extension(path.extension().unwrap().to_ascii_lowercase());
        noise_image(96, 80, i as u64).save(&lower).unwrap();
        std::fs::rename(&lower, &path).unwrap();
    }
    std::fs::write(images.join("notes.txt"), "not an image").unwrap();
    write_noise_image(&images.join("h.gif"), 96, 80, 9);
    let db = dir.path().join("db.db");
    assert_eq!(summary_counts(&extract_ok(&db, &images, &[])), (files.len(), 0, 0));
    let mut expected: Vec<&str> = files.to_vec();
    expected.sort();
    assert_eq!(image_names(&open(&db)), expected, "names relative to --image-path with `/`");
}

/// `(image name, camera id)` by name.
fn cameras_of(db: &Database) -> Vec<(String, u32)> {
    let mut rows: Vec<(String, u32)> = db.images().unwrap().into_iter().map(|i| (i.name, i.camera_id)).collect();
    rows.sort();
    rows
}

fn sharing_folder(dir: &Path) -> std::path::PathBuf {
    let images = dir.join("images");
    write_noise_image(&images.join("a/1.png"), 160, 120, 1);
    write_noise_image(&images.join("a/2.png"), 160, 120, 2);
    write_noise_image(&images.join("b/3.png"), 160, 120, 3);
    write_noise_image(&images.join("b/4.png"), 120, 160, 4);
    images
}

#[test]
fn camera_sharing_options_group_like_colmap() {
    let dir = tempfile::tempdir().unwrap();
    let images = sharing_folder(dir.path());
    let run = |name: &str, args: &[&str]| {
        let db = dir.path().join(name);
        let stderr = extract_ok(&db, &images, args);
        (cameras_of(&open(&db)), stderr)
    };
    let named = |pairs: &[(&str, u32)]| pairs.iter().map(|(n, c)| (n.to_string(), *c)).collect::<Vec<_>>();

    // No EXIF: every image gets its own camera (COLMAP's default without EXIF).
    let (cameras, _) = run("default.db", &[]);
    assert_eq!(cameras, named(&[("a/1.png", 1), ("a/2.png", 2), ("b/3.png", 3), ("b/4.png", 4)]));
    let (cameras, _) = run("per_image.db", &["--camera-per-image"]);
    assert_eq!(cameras, named(&[("a/1.png", 1), ("a/2.png", 2), ("b/3.png", 3), ("b/4.png", 4)]));

    // One camera: the image of another size is refused, with one line.
    let (cameras, stderr) = run("single.db", &["--single-camera"]);
    assert_eq!(cameras, named(&[("a/1.png", 1), ("a/2.png", 1), ("b/3.png", 1)]));
    assert_eq!(lines_with(&stderr, "b/4.png").len(), 1, "{stderr}");
    assert_eq!(summary_counts(&stderr), (3, 0, 1));

    let (cameras, stderr) = run("per_folder.db", &["--single-camera-per-folder"]);
    assert_eq!(cameras, named(&[("a/1.png", 1), ("a/2.png", 1), ("b/3.png", 2)]));
    assert_eq!(lines_with(&stderr, "b/4.png").len(), 1, "{stderr}");

    let out = extract(&dir.path().join("both.db"), &images, &["--single-camera", "--camera-per-image"]);
    assert_eq!(out.status.code(), Some(2), "conflicting sharing options are a usage error");
}

#[test]
fn camera_model_and_params_are_used_for_new_cameras() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 2, 160, 120);
    let db_path = dir.path().join("default.db");
    extract_ok(&db_path, &images, &[]);
    let camera = open(&db_path).cameras().unwrap().remove(0);
    assert_eq!(camera.model, CameraModel::SimpleRadial, "COLMAP's default model");
    assert_eq!((camera.params.clone(), camera.has_prior_focal_length), (vec![192.0, 80.0, 60.0, 0.0], false), "1.2 * max(w, h), centre");

    let db_path = dir.path().join("pinhole.db");
    extract_ok(&db_path, &images, &["--camera-model", "PINHOLE", "--camera-params", "100,101,80.5,60.5", "--single-camera"]);
    let cameras = open(&db_path).cameras().unwrap();
    assert_eq!(cameras.len(), 1);
    assert_eq!(cameras[0].model, CameraModel::Pinhole);
    assert_eq!((cameras[0].params.clone(), cameras[0].has_prior_focal_length), (vec![100.0, 101.0, 80.5, 60.5], true));

    let out = extract(&dir.path().join("bad.db"), &images, &["--camera-model", "PINHOLE", "--camera-params", "100,80"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("PINHOLE") && stderr.contains("4 parameters"), "{stderr}");
    let out = extract(&dir.path().join("bad2.db"), &images, &["--camera-model", "NO_SUCH_MODEL"]);
    assert_eq!(out.status.code(), Some(2), "unknown model is a usage error");
}

/// The focal length from EXIF, by the rule of the COLMAP that reads the
/// schema: COLMAP 3.8 (legacy) `f35 / 35 * max(w, h)`, COLMAP 4 (modern)
/// `f35 / 43.27 * diagonal`. Sceaux photos: 1416x1064, 35 mm equivalent 35.
#[test]
fn exif_focal_length_follows_the_schemas_colmap() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let list = dir.path().join("list.txt");
    std::fs::write(&list, "100_7100.jpg\n100_7101.jpg\n").unwrap();
    let sceaux = shared("images/sceaux_castle");
    let fast = ["--max-image-size", "256", "--max-keypoints", "64", "--image-list", list.to_str().unwrap()];
    for (schema, focal) in [("legacy", 1416.0), ("modern", 35.0 / 43.27 * (1416f64 * 1416.0 + 1064.0 * 1064.0).sqrt())] {
        let db_path = dir.path().join(format!("{schema}.db"));
        extract_ok(&db_path, &sceaux, &[&fast[..], &["--schema", schema]].concat());
        let cameras = open(&db_path).cameras().unwrap();
        assert_eq!(cameras.len(), 1, "{schema}: one camera for photos of one camera");
        assert!((cameras[0].params[0] - focal).abs() < 1e-6 * focal, "{schema}: focal {} vs {focal}", cameras[0].params[0]);
        assert!(cameras[0].has_prior_focal_length);
    }
}

#[test]
fn keypoints_default_to_the_models_top_k() {
    // The test weights' config keeps 512 keypoints (its TOP_K); a noise
    // image of 256 x 256 has more candidates than either count below.
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 1, 256, 256);
    for (args, want) in [(&[][..], 512), (&["--max-keypoints", "100"][..], 100)] {
        let db = dir.path().join(format!("{want}.db"));
        extract_ok(&db, &images, &[args, &["--max-image-size", "256"]].concat());
        let rows: Vec<i64> = keypoint_rows(&db).into_iter().map(|(_, rows, _)| rows).collect();
        assert_eq!(rows, [want], "keypoints kept with {args:?}");
    }
}

#[test]
fn quiet_prints_nothing_and_no_bar_without_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 2, 96, 80);
    let stderr = extract_ok(&dir.path().join("quiet.db"), &images, &["--quiet"]);
    assert_eq!(stderr, "", "--quiet on a clean batch");
    let stderr = extract_ok(&dir.path().join("loud.db"), &images, &[]);
    assert!(!stderr.contains('\r') && !stderr.contains("ETA"), "no progress bar when stderr is not a terminal:\n{stderr}");
    assert!(stderr.contains("mean") && stderr.contains("keypoints") && stderr.contains("s per image"), "{stderr}");
}

#[test]
fn help_documents_options_and_exit_codes() {
    let out = bin().args(["extract", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for needle in
        ["--database_path", "--image_path", "--image_list_path", "--max-keypoints", "--schema", "--overwrite", "Exit codes", "  3  "]
    {
        assert!(help.contains(needle), "help lacks `{needle}`:\n{help}");
    }
}
