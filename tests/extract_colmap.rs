//! `rdd-colmap extract` on real photos (`../shared/images/sacre_coeur`),
//! read back by the real COLMAP: COLMAP 3.8's `colmap mapper` loads the
//! legacy database, pycolmap 4.2.1 reads every camera, image, keypoint,
//! descriptor, rig and frame of the modern one. Needs the tools of
//! `.ci/install-colmap.sh`; skipped without them (failed under `.ci/run`,
//! see `tests/requirements`).
use crate::support::requirements;

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::extract::*;
use rdd_colmap::colmap::{Database, SchemaGeneration};
use requirements::Need;
use serde_json::Value;

/// Small enough to keep CI short, large enough for real keypoints.
const FAST: [&str; 4] = ["--max-image-size", "320", "--max-keypoints", "512"];

fn sacre_coeur() -> PathBuf {
    shared("images/sacre_coeur")
}

fn jpg_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).filter(|n| n.ends_with(".jpg")).collect();
    names.sort();
    names
}

/// Checks that hold for any database `extract` wrote from sacre_coeur:
/// one row per photo, each complete, keypoints inside the photo.
fn assert_sacre_coeur_database(db: &Database) {
    let images = sacre_coeur();
    assert_eq!(image_names(db), jpg_names(&images));
    assert_every_image_complete(db);
    for image in db.images().unwrap() {
        let (w, h) = image::image_dimensions(images.join(&image.name)).unwrap();
        let camera = db.camera(image.camera_id).unwrap().unwrap();
        assert_eq!((camera.width, camera.height), (w, h), "camera of {} has the photo's stored size", image.name);
        let keypoints = db.keypoints(image.image_id).unwrap().unwrap();
        assert!(keypoints.len() <= 512, "{}: {} keypoints over --max-keypoints", image.name, keypoints.len());
        for [x, y] in keypoints {
            assert!((0.0..=w as f32).contains(&x) && (0.0..=h as f32).contains(&y), "{}: keypoint ({x}, {y}) outside {w}x{h}", image.name);
        }
        let descriptors = db.descriptors(image.image_id).unwrap().unwrap();
        for i in 0..descriptors.len() {
            let norm: f32 = descriptors.row(i).iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-3, "{}: descriptor {i} has norm {norm}", image.name);
        }
    }
}

#[test]
fn colmap_3_8_mapper_loads_the_legacy_database_with_our_counts() {
    if !requirements::met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("legacy.db");
    extract_ok(&db_path, &sacre_coeur(), &FAST);
    let db = open(&db_path);
    assert_eq!(db.schema(), SchemaGeneration::Legacy, "a new database is legacy by default");
    assert_sacre_coeur_database(&db);
    let (cameras, images) = (db.num_cameras().unwrap(), db.num_images().unwrap());
    drop(db);

    let sparse = dir.path().join("sparse");
    std::fs::create_dir(&sparse).unwrap();
    let out = Command::new("colmap")
        .arg("mapper")
        .arg("--database_path")
        .arg(&db_path)
        .arg("--image_path")
        .arg(sacre_coeur())
        .arg("--output_path")
        .arg(&sparse)
        .output()
        .unwrap_or_else(|e| panic!("cannot run colmap ({e}): {INSTALL_HINT}"));
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // COLMAP 3.8 reads cameras, images and their keypoints here; a blob it
    // could not parse would abort with a `Check failed`.
    assert!(log.contains(&format!("Loading cameras... {cameras} in")), "mapper log does not report {cameras} cameras:\n{log}");
    assert!(log.contains(&format!("Loading images... {images} in")), "mapper log does not report {images} images:\n{log}");
    assert!(!log.contains("Check failed") && !log.contains("Aborted"), "mapper crashed reading our database:\n{log}");
    // There are no matches yet (that is `rdd-colmap match`), so the mapper
    // stops right after loading, saying so: a clean exit, not a signal.
    assert!(log.contains("No images with matches found"), "unexpected mapper outcome:\n{log}");
    assert!(out.status.code().is_some(), "mapper killed by a signal:\n{log}");
}

/// Dumps, as pycolmap 4.2.1 reads them, every camera, image (with its
/// frame), keypoint matrix, descriptor matrix, rig and frame. Numbers
/// travel as the hex of their little-endian bytes, so that the comparison
/// is exact.
const PYCOLMAP_DUMP: &str = r#"
import sys, json
import numpy as np
import pycolmap
db = pycolmap.Database.open(sys.argv[1])
out = {"cameras": [], "images": [], "keypoints": {}, "descriptors": {}, "rigs": [], "frames": []}
for c in db.read_all_cameras():
    out["cameras"].append({"id": c.camera_id, "model": c.model.name, "width": c.width, "height": c.height,
                           "params": np.asarray(c.params, dtype="<f8").tobytes().hex(), "prior": bool(c.has_prior_focal_length)})
for im in db.read_all_images():
    frame = None if im.frame_id == 4294967295 else im.frame_id
    out["images"].append({"id": im.image_id, "name": im.name, "camera_id": im.camera_id, "frame_id": frame})
    kp = np.asarray(db.read_keypoints(im.image_id), dtype="<f4")[:, :2]
    out["keypoints"][str(im.image_id)] = np.ascontiguousarray(kp).tobytes().hex()
    d = db.read_descriptors(im.image_id)
    data = np.ascontiguousarray(d.data)
    out["descriptors"][str(im.image_id)] = {"type": d.type.name, "shape": list(data.shape),
                                            "values": data.tobytes().hex()}
for r in db.read_all_rigs():
    out["rigs"].append({"id": r.rig_id, "ref": [r.ref_sensor_id.type.name, r.ref_sensor_id.id], "others": len(r.non_ref_sensors)})
for f in db.read_all_frames():
    out["frames"].append({"id": f.frame_id, "rig_id": f.rig_id,
                          "data": sorted([d.sensor_id.type.name, d.sensor_id.id, d.id] for d in f.data_ids)})
db.close()
print(json.dumps(out))
"#;

fn pycolmap_dump(db: &Path) -> Value {
    let out = Command::new(requirements::pycolmap_python()).arg("-c").arg(PYCOLMAP_DUMP).arg(db).output().expect("run pycolmap");
    assert!(out.status.success(), "pycolmap could not read {}: {}", db.display(), String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("pycolmap dump is JSON")
}

fn hex_bytes(v: &Value) -> Vec<u8> {
    let hex = v.as_str().expect("hex string");
    (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect()
}

fn hex_f32s(v: &Value) -> Vec<f32> {
    hex_bytes(v).chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}

fn hex_f64s(v: &Value) -> Vec<f64> {
    hex_bytes(v).chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
}

#[test]
fn pycolmap_4_2_1_reads_back_the_modern_database_as_written() {
    if !requirements::met(&[Need::Shared, Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("modern.db");
    extract_ok(&db_path, &sacre_coeur(), &[&FAST[..], &["--schema", "modern"]].concat());
    let db = open(&db_path);
    assert_eq!(db.schema(), SchemaGeneration::Modern);
    assert_sacre_coeur_database(&db);

    // COLMAP migrates what it opens: let pycolmap read a copy.
    let copy = dir.path().join("copy.db");
    std::fs::copy(&db_path, &copy).unwrap();
    let dump = pycolmap_dump(&copy);

    let cameras = db.cameras().unwrap();
    let theirs = dump["cameras"].as_array().unwrap();
    assert_eq!(theirs.len(), cameras.len());
    for (camera, got) in cameras.iter().zip(theirs) {
        assert_eq!(got["id"].as_u64().unwrap() as u32, camera.camera_id);
        assert_eq!(got["model"].as_str().unwrap(), camera.model.name());
        assert_eq!((got["width"].as_u64().unwrap() as u32, got["height"].as_u64().unwrap() as u32), (camera.width, camera.height));
        assert_eq!(hex_f64s(&got["params"]), camera.params, "camera {}", camera.camera_id);
        assert_eq!(got["prior"].as_bool().unwrap(), camera.has_prior_focal_length);
    }

    let images = db.images().unwrap();
    let theirs = dump["images"].as_array().unwrap();
    assert_eq!(theirs.len(), images.len());
    for (image, got) in images.iter().zip(theirs) {
        assert_eq!(got["id"].as_u64().unwrap() as u32, image.image_id);
        assert_eq!(got["name"].as_str().unwrap(), image.name);
        assert_eq!(got["camera_id"].as_u64().unwrap() as u32, image.camera_id);
        let key = image.image_id.to_string();
        let keypoints: Vec<f32> = db.keypoints(image.image_id).unwrap().unwrap().into_iter().flatten().collect();
        let their_keypoints = hex_f32s(&dump["keypoints"][&key]);
        assert_eq!(their_keypoints, keypoints, "keypoints of {}", image.name);
        let descriptors = db.descriptors(image.image_id).unwrap().unwrap();
        let desc = &dump["descriptors"][&key];
        assert_eq!(desc["type"].as_str().unwrap(), "UNDEFINED", "RDD descriptors are not one of COLMAP's own types");
        assert_eq!(desc["shape"], serde_json::json!([descriptors.len(), descriptors.dim() * 4]));
        assert_eq!(hex_f32s(&desc["values"]), descriptors.as_slice(), "descriptors of {}", image.name);

        // One frame per image, of the camera's own rig, as COLMAP 4's extractor writes.
        let frame = dump["frames"].as_array().unwrap().iter().find(|f| f["id"] == got["frame_id"]);
        let frame = frame.unwrap_or_else(|| panic!("pycolmap finds no frame for {}", image.name));
        assert_eq!(frame["data"], serde_json::json!([["CAMERA", image.camera_id, image.image_id]]));
        let rig = dump["rigs"].as_array().unwrap().iter().find(|r| r["id"] == frame["rig_id"]).unwrap();
        assert_eq!(rig["ref"], serde_json::json!(["CAMERA", image.camera_id]));
        assert_eq!(rig["others"], 0);
    }
    assert_eq!(dump["rigs"].as_array().unwrap().len(), cameras.len(), "one rig per camera");
    assert_eq!(dump["frames"].as_array().unwrap().len(), images.len(), "one frame per image");
}

/// The keypoints in the database are the network's, in the photo's
/// pixels, shifted by +0.5 to COLMAP's convention: compared with
/// `rdd-colmap features` on one photo (same sizes, same weights).
#[test]
fn database_keypoints_are_the_networks_plus_half_a_pixel() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let photos = sacre_coeur();
    let name = jpg_names(&photos)[0].clone();
    let list = dir.path().join("list.txt");
    std::fs::write(&list, format!("{name}\n")).unwrap();
    let db_path = dir.path().join("one.db");
    extract_ok(&db_path, &photos, &[&FAST[..], &["--image-list", list.to_str().unwrap()]].concat());
    let db = open(&db_path);
    assert_eq!(image_names(&db), [name.as_str()], "--image-list restricts the batch");
    let image = db.image_by_name(&name).unwrap().unwrap();
    let ours = db.keypoints(image.image_id).unwrap().unwrap();
    let ours_desc = db.descriptors(image.image_id).unwrap().unwrap();

    let features = dir.path().join("one.safetensors");
    let out =
        bin().arg("features").arg(photos.join(&name)).arg("--weights").arg(weights()).args(FAST).arg("-o").arg(&features).output().unwrap();
    assert!(out.status.success(), "features failed: {}", String::from_utf8_lossy(&out.stderr));
    let tensors = candle_core::safetensors::load(&features, &candle_core::Device::Cpu).unwrap();
    let reference: Vec<Vec<f32>> = tensors["keypoints"].to_vec2().unwrap();
    let reference_desc: Vec<f32> = tensors["descriptors"].flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(ours.len(), reference.len());
    for (got, want) in ours.iter().zip(&reference) {
        assert_eq!(*got, [want[0] + 0.5, want[1] + 0.5]);
    }
    assert_eq!(ours_desc.as_slice(), &reference_desc[..], "descriptors stored losslessly");
}
