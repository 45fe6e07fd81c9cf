//! Resume, idempotence, `--overwrite`, SIFT databases and `kill -9` in the
//! middle of a batch.
use crate::support::requirements;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::support::extract::*;
use rdd_colmap::colmap::{Camera, CameraModel, DescriptorFormat, SchemaGeneration};
use requirements::Need;

#[test]
fn rerun_skips_complete_images_and_never_duplicates_rows() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 3, 160, 120);
    let db = dir.path().join("db.db");
    assert_eq!(summary_counts(&extract_ok(&db, &images, &[])), (3, 0, 0));
    let before = keypoint_rows(&db);

    // Nothing new: nothing written, exit 0.
    assert_eq!(summary_counts(&extract_ok(&db, &images, &[])), (0, 3, 0));
    assert_eq!(keypoint_rows(&db), before, "complete images are left as they were");

    // One new image: only it is extracted.
    write_noise_image(&images.join("img_new.png"), 160, 120, 99);
    assert_eq!(summary_counts(&extract_ok(&db, &images, &[])), (1, 3, 0));
    for table in ["images", "keypoints", "descriptors"] {
        assert_eq!(count(&db, table), 4, "{table}");
    }
    let db = open(&db);
    assert_eq!(image_names(&db), ["img_0.png", "img_1.png", "img_2.png", "img_new.png"]);
    assert_every_image_complete(&db);
}

/// Image rows without features, as an import writes them (here with plain
/// SQL into a database made by COLMAP 3.8's `database_creator`), get
/// features; their rows and cameras are kept.
#[test]
fn imported_image_rows_without_features_get_them() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 3, 160, 120);
    let db_path = dir.path().join("colmap.db");
    let out = Command::new("colmap").arg("database_creator").arg("--database_path").arg(&db_path).output();
    let out = out.unwrap_or_else(|e| panic!("cannot run colmap ({e}): {INSTALL_HINT}"));
    assert!(out.status.success(), "database_creator failed: {}", String::from_utf8_lossy(&out.stderr));
    {
        let db = open(&db_path);
        let camera = Camera::with_params(CameraModel::Pinhole, 160, 120, vec![100.0, 101.0, 80.0, 60.0]).unwrap();
        let camera_id = db.add_camera(&camera).unwrap();
        let wrong_size = Camera::with_params(CameraModel::Pinhole, 20, 20, vec![1.0, 1.0, 10.0, 10.0]).unwrap();
        let wrong_id = db.add_camera(&wrong_size).unwrap();
        db.add_image("img_2.png", camera_id).unwrap(); // imported out of order on purpose
        db.add_image("img_0.png", camera_id).unwrap();
        db.add_image("img_1.png", wrong_id).unwrap();
    }
    let before = open(&db_path).images().unwrap();

    let out = extract(&db_path, &images, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(summary_counts(&stderr), (2, 0, 1));
    let complaint = lines_with(&stderr, "img_1.png");
    assert_eq!(complaint.len(), 1, "one line for the image that does not fit its camera:\n{stderr}");
    assert!(complaint[0].contains("160x120") && complaint[0].contains("20x20"), "{}", complaint[0]);

    let db = open(&db_path);
    assert_eq!(db.images().unwrap(), before, "same rows, same ids, same cameras");
    assert_eq!(db.num_cameras().unwrap(), 2, "no camera added");
    assert_eq!(db.camera(before[0].camera_id).unwrap().unwrap().params, vec![100.0, 101.0, 80.0, 60.0]);
    for image in &before {
        assert_eq!(db.has_keypoints(image.image_id).unwrap(), image.name != "img_1.png", "{}", image.name);
    }
}

#[test]
fn overwrite_re_extracts_in_place_and_drops_stale_matches() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 3, 160, 120);
    let db_path = dir.path().join("db.db");
    extract_ok(&db_path, &images, &["--max-keypoints", "40"]);
    let ids: Vec<u32> = open(&db_path).images().unwrap().iter().map(|i| i.image_id).collect();
    open(&db_path).write_matches(ids[0], ids[1], &[[0, 1], [2, 3]]).unwrap();

    let stderr = extract_ok(&db_path, &images, &["--max-keypoints", "80", "--overwrite"]);
    assert_eq!(summary_counts(&stderr), (3, 0, 0));
    let db = open(&db_path);
    assert_eq!(db.images().unwrap().iter().map(|i| i.image_id).collect::<Vec<_>>(), ids, "same image rows");
    assert_eq!(db.num_cameras().unwrap(), 3);
    for (_, rows, _) in keypoint_rows(&db_path) {
        assert!(rows > 40 && rows <= 80, "re-extracted with the new --max-keypoints ({rows})");
    }
    assert_eq!(db.matches(ids[0], ids[1]).unwrap(), None, "matches pointed into the old keypoints");
    assert_every_image_complete(&db);
    assert_eq!(count(&db_path, "keypoints"), 3);
}

/// COLMAP 3.8's own SIFT features are never mixed with RDD's.
#[test]
fn sift_database_is_refused_unless_overwrite() {
    if !requirements::met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for name in ["100_7100.jpg", "100_7101.jpg"] {
        std::fs::copy(shared("images/sceaux_castle").join(name), images.join(name)).unwrap();
    }
    let db_path = dir.path().join("sift.db");
    let out = Command::new("colmap")
        .args(["feature_extractor", "--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", "2"])
        .args(["--SiftExtraction.max_image_size", "400"])
        .arg("--database_path")
        .arg(&db_path)
        .arg("--image_path")
        .arg(&images)
        .output()
        .unwrap_or_else(|e| panic!("cannot run colmap ({e}): {INSTALL_HINT}"));
    assert!(out.status.success(), "colmap feature_extractor failed: {}", String::from_utf8_lossy(&out.stderr));
    let colmap_rows = open(&db_path).images().unwrap();
    let colmap_cameras = open(&db_path).cameras().unwrap();

    let out = extract(&db_path, &images, &["--max-image-size", "320", "--max-keypoints", "256"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("SIFT") && stderr.contains("--overwrite"), "the error says what and how:\n{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "one clear error:\n{stderr}");
    assert_eq!(open(&db_path).descriptor_formats().unwrap(), [DescriptorFormat::Sift], "nothing written");

    let stderr = extract_ok(&db_path, &images, &["--max-image-size", "320", "--max-keypoints", "256", "--overwrite"]);
    assert_eq!(summary_counts(&stderr), (2, 0, 0));
    assert!(stderr.contains("SIFT"), "says that SIFT features were removed:\n{stderr}");
    let db = open(&db_path);
    assert_eq!(db.descriptor_formats().unwrap(), [DescriptorFormat::Float32 { dim: 64 }]);
    assert_eq!(db.images().unwrap(), colmap_rows, "COLMAP's image rows are kept");
    assert_eq!(db.cameras().unwrap(), colmap_cameras, "COLMAP's cameras are kept");
    assert_every_image_complete(&db);
}

/// Images in `db` right now (0 while the file or its tables do not exist).
fn images_now(db: &Path) -> i64 {
    let Ok(conn) = rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY) else { return 0 };
    conn.query_row("SELECT COUNT(*) FROM keypoints", [], |r| r.get(0)).unwrap_or(0)
}

/// Start `extract` and `kill -9` it once the database holds `at_least`
/// complete images; returns how many it held after the kill.
fn extract_and_kill(db: &Path, images: &Path, args: &[&str], at_least: i64) -> i64 {
    let mut child = extract_cmd(db, images, args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(300);
    while images_now(db) < at_least {
        assert!(child.try_wait().unwrap().is_none(), "extract finished before it could be killed");
        assert!(Instant::now() < deadline, "extract made no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    images_now(db)
}

/// The sound state a kill must leave: the file passes SQLite's integrity
/// check and every image in it is complete.
fn assert_sound(db_path: &Path) {
    let db = open(db_path);
    db.check_integrity().unwrap();
    assert_every_image_complete(&db);
    for table in ["images", "keypoints", "descriptors"] {
        assert_eq!(count(db_path, table), count(db_path, "images"), "{table}: no half image");
    }
}

#[test]
fn kill_9_mid_batch_leaves_a_sound_database_and_the_rerun_completes() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    // Sceaux: 11 photos of one camera (EXIF), so the reruns must also keep
    // sharing that one camera.
    let photos = shared("images/sceaux_castle");
    let total = std::fs::read_dir(&photos).unwrap().count() as i64;
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("killed.db");
    let args = ["--max-image-size", "320", "--max-keypoints", "256", "--schema", "modern"];

    let first = extract_and_kill(&db_path, &photos, &args, 2);
    eprintln!("first kill: {first} of {total} images complete");
    assert!(first < total, "killed mid-way ({first} of {total})");
    assert_sound(&db_path);

    let second = extract_and_kill(&db_path, &photos, &args, first + 3);
    eprintln!("second kill: {second} of {total} images complete");
    assert!(second < total, "killed mid-way again ({second} of {total})");
    assert_sound(&db_path);

    let stderr = extract_ok(&db_path, &photos, &args);
    let (extracted, skipped, failed) = summary_counts(&stderr);
    assert_eq!((extracted as i64, skipped as i64, failed), (total - second, second, 0));
    assert_sound(&db_path);
    let db = open(&db_path);
    assert_eq!(db.schema(), SchemaGeneration::Modern);
    assert_eq!(db.num_images().unwrap() as i64, total);
    assert_eq!(db.num_cameras().unwrap(), 1, "one camera, as one uninterrupted run makes for these photos");
    assert_eq!(count(&db_path, "rigs"), 1);
    assert_eq!(count(&db_path, "frames"), total);
}
