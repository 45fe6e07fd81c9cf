//! `extract --mask-path` / `--camera-mask-path` (COLMAP's
//! `--ImageReader.mask_path` / `camera_mask_path`): no keypoint of ours on a
//! black mask pixel, images without a mask unaffected, and COLMAP 3.8's own
//! feature extractor reads the same masks the same way (NAME.png beside the
//! image's name, black = ignore).
use crate::support::requirements;

use std::path::Path;
use std::process::Command;

use crate::support::extract::{bin, open, write_noise_image};
use image::{GrayImage, Luma};
use rdd_colmap::colmap::Database;
use requirements::Need;

const SIZE: (u32, u32) = (240, 180);

/// A mask black left of `edge` (and white right of it).
fn write_mask(path: &Path, edge: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    GrayImage::from_fn(SIZE.0, SIZE.1, |x, _| Luma([if x < edge { 0 } else { 255 }])).save(path).unwrap();
}

/// Images `sub/a.png` and `b.png`, and masks for `sub/a.png` only.
fn collection(dir: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let (images, masks) = (dir.join("images"), dir.join("masks"));
    write_noise_image(&images.join("sub/a.png"), SIZE.0, SIZE.1, 1);
    write_noise_image(&images.join("b.png"), SIZE.0, SIZE.1, 2);
    write_mask(&masks.join("sub/a.png.png"), SIZE.0 / 2);
    (images, masks)
}

fn keypoints_of(db: &Database, name: &str) -> Vec<[f32; 2]> {
    let image = db.image_by_name(name).unwrap().unwrap_or_else(|| panic!("{name} missing"));
    db.keypoints(image.image_id).unwrap().unwrap()
}

fn extract(db: &Path, images: &Path, args: &[&str]) {
    let out = bin().arg("extract").arg("--database").arg(db).arg("--image-path").arg(images).args(args).output().unwrap();
    assert!(out.status.success(), "extract failed:\n{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn masked_pixels_get_no_keypoint_and_unmasked_images_are_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let (images, masks) = collection(dir.path());
    let (plain, masked) = (dir.path().join("plain.db"), dir.path().join("masked.db"));
    extract(&plain, &images, &[]);
    extract(&masked, &images, &["--ImageReader.mask_path", masks.to_str().unwrap()]);
    let (plain, masked) = (open(&plain), open(&masked));
    let edge = (SIZE.0 / 2) as f32;
    let all = keypoints_of(&plain, "sub/a.png");
    let expected: Vec<[f32; 2]> = all.iter().copied().filter(|p| p[0] >= edge).collect();
    assert!(expected.len() < all.len() && !expected.is_empty(), "the mask covers some keypoints, not all");
    assert_eq!(keypoints_of(&masked, "sub/a.png"), expected, "the unmasked run's keypoints on white pixels, in order");
    let image = masked.image_by_name("sub/a.png").unwrap().unwrap();
    assert_eq!(masked.descriptors(image.image_id).unwrap().unwrap().len(), expected.len());
    assert_eq!(keypoints_of(&masked, "b.png"), keypoints_of(&plain, "b.png"), "no mask file: unaffected");

    // One mask for every image.
    let camera_mask = dir.path().join("camera_mask.png");
    write_mask(&camera_mask, SIZE.0 / 3);
    let both = dir.path().join("camera.db");
    extract(&both, &images, &["--camera-mask-path", camera_mask.to_str().unwrap()]);
    let both = open(&both);
    for name in ["sub/a.png", "b.png"] {
        let kept = keypoints_of(&both, name);
        let expected: Vec<[f32; 2]> = keypoints_of(&plain, name).into_iter().filter(|p| p[0] >= (SIZE.0 / 3) as f32).collect();
        assert_eq!(kept, expected, "{name}");
    }
}

#[test]
fn a_missing_mask_folder_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let (images, _) = collection(dir.path());
    let out = bin()
        .arg("extract")
        .arg("--database")
        .arg(dir.path().join("db.db"))
        .arg("--image-path")
        .arg(&images)
        .args(["--mask-path", "/no/such/masks"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(1) && stderr.contains("--mask-path") && stderr.contains("not a folder"), "{stderr}");
}

#[test]
fn colmap_reads_the_same_masks_the_same_way() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (images, masks) = collection(dir.path());
    let db = dir.path().join("colmap.db");
    let out = Command::new("colmap")
        .arg("feature_extractor")
        .arg("--database_path")
        .arg(&db)
        .arg("--image_path")
        .arg(&images)
        .arg("--ImageReader.mask_path")
        .arg(&masks)
        .args(["--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", "2"])
        .output()
        .expect("run colmap feature_extractor");
    assert!(out.status.success(), "colmap feature_extractor failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let db = open(&db);
    let edge = (SIZE.0 / 2) as f32;
    let masked = keypoints_of(&db, "sub/a.png");
    assert!(!masked.is_empty() && masked.iter().all(|p| p[0] >= edge), "COLMAP's SIFT keypoints avoid the black half too");
    assert!(keypoints_of(&db, "b.png").iter().any(|p| p[0] < edge), "COLMAP leaves the image without a mask alone");
}
