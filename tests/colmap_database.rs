//! The COLMAP database layer against the real COLMAP: COLMAP 3.8 (Debian's
//! `colmap`) and pycolmap 4.2.1 (in `.venv-colmap`), both installed by
//! `.ci/install-colmap.sh`. Without them these tests fail, saying so.
use crate::support::requirements;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Translation3, UnitQuaternion};
use rdd_colmap::colmap::*;
use rdd_colmap::geometry::{Rigid3, TwoViewConfig, TwoViewGeometry};
use requirements::Need;
use serde_json::Value;

// ---------------------------------------------------------------- tools

const INSTALL_HINT: &str = "run `bash .ci/install-colmap.sh` (installs Debian's colmap 3.8 and pycolmap 4.2.1 in .venv-colmap)";

fn colmap() -> Command {
    let found = Command::new("colmap").arg("help").output().map(|o| o.status.success()).unwrap_or(false);
    assert!(found, "COLMAP 3.8 (`colmap`) is not on PATH: {INSTALL_HINT}");
    Command::new("colmap")
}

/// Run a python snippet with pycolmap; returns its stdout parsed as JSON.
fn pycolmap_json(script: &str, args: &[&str]) -> Value {
    let out = Command::new(requirements::pycolmap_python()).arg("-c").arg(script).args(args).output().expect("run pycolmap python");
    assert!(out.status.success(), "pycolmap script failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("pycolmap script prints JSON")
}

/// `(type, name, tbl_name, sql with whitespace runs collapsed)` of
/// sqlite_master, in creation order.
fn sqlite_master(path: &Path) -> Vec<(String, String, String, Option<String>)> {
    let conn = rusqlite::Connection::open(path).unwrap();
    let mut stmt = conn.prepare("SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY rowid").unwrap();
    let rows = stmt
        .query_map([], |r| {
            let sql: Option<String> = r.get(3)?;
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, sql.map(|s| s.split_whitespace().collect::<Vec<_>>().join(" "))))
        })
        .unwrap()
        .collect::<rusqlite::Result<Vec<_>>>()
        .unwrap();
    rows
}

fn user_version(path: &Path) -> i64 {
    rusqlite::Connection::open(path).unwrap().query_row("PRAGMA user_version", [], |r| r.get(0)).unwrap()
}

/// Copy a closed database (COLMAP migrates what it opens; keep ours intact).
fn copy_for_colmap(db: &Path, dir: &Path, name: &str) -> PathBuf {
    let copy = dir.join(name);
    std::fs::copy(db, &copy).unwrap();
    copy
}

// ---------------------------------------------------------------- DDL

#[test]
fn new_legacy_database_has_colmap_3_8_ddl() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("colmap.db");
    let status = colmap().arg("database_creator").arg("--database_path").arg(&reference).output().unwrap();
    assert!(status.status.success(), "colmap database_creator failed: {}", String::from_utf8_lossy(&status.stderr));
    let ours = dir.path().join("ours.db");
    drop(Database::open(&ours, SchemaGeneration::Legacy).unwrap());
    assert_eq!(sqlite_master(&ours), sqlite_master(&reference));
    assert_eq!(user_version(&ours), user_version(&reference));
}

#[test]
fn new_modern_database_has_pycolmap_4_2_1_ddl() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("pycolmap.db");
    let script =
        "import sys, json, pycolmap\ndb = pycolmap.Database.open(sys.argv[1]); db.close()\nprint(json.dumps(pycolmap.__version__))";
    assert_eq!(pycolmap_json(script, &[reference.to_str().unwrap()]), Value::from("4.2.1"));
    let ours = dir.path().join("ours.db");
    drop(Database::open(&ours, SchemaGeneration::Modern).unwrap());
    assert_eq!(sqlite_master(&ours), sqlite_master(&reference));
    assert_eq!(user_version(&ours), user_version(&reference));
}

// ---------------------------------------------------------------- fixture

/// What the fixture wrote, to compare with what COLMAP reads.
struct Fixture {
    cameras: Vec<Camera>,
    images: Vec<ImageRow>,
    keypoints: Vec<Vec<[f32; 2]>>,
    descriptors: Vec<Descriptors>,
    /// (id1, id2, matches, geometry) in the order they were written.
    pairs: Vec<(ImageId, ImageId, Vec<[u32; 2]>, TwoViewGeometry)>,
}

fn fixture_cameras(schema: SchemaGeneration) -> Vec<Camera> {
    let mut prior = Camera::with_focal_length(CameraModel::SimpleRadial, 1234.5, 640, 480);
    prior.has_prior_focal_length = true;
    let mut cameras = vec![
        prior,
        Camera::with_params(CameraModel::Pinhole, 800, 600, vec![700.25, 701.5, 400.5, 299.75]).unwrap(),
        Camera::with_params(CameraModel::OpenCv, 1024, 768, vec![900.0, 905.0, 512.0, 384.0, -0.1, 0.02, 0.001, -0.002]).unwrap(),
        Camera::with_focal_length(CameraModel::FullOpenCv, 1536.0, 1280, 960),
        Camera::with_focal_length(CameraModel::ThinPrismFisheye, 300.0, 640, 640),
    ];
    if schema == SchemaGeneration::Modern {
        // Models that only COLMAP 4 knows.
        cameras.push(Camera::with_params(CameraModel::Eucm, 640, 480, vec![400.0, 401.0, 320.0, 240.0, 0.6, 1.1]).unwrap());
        cameras.push(Camera::with_focal_length(CameraModel::SimpleDivision, 500.0, 320, 240));
    }
    cameras
}

fn fixture_keypoints(i: usize) -> Vec<[f32; 2]> {
    (0..20 + 5 * i).map(|k| [k as f32 * 1.25 + 0.5, (i * 7 + k) as f32 * 0.75 + 0.5]).collect()
}

fn fixture_descriptors(i: usize, n: usize) -> Descriptors {
    let dim = if i.is_multiple_of(2) { 128 } else { 64 };
    let mut data = Vec::with_capacity(n * dim);
    for k in 0..n {
        let row: Vec<f32> = (0..dim).map(|d| (((k * 31 + d * 17 + i) % 97) as f32 - 48.0) / 13.0).collect();
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        data.extend(row.iter().map(|v| v / norm));
    }
    Descriptors::new(dim, data).unwrap()
}

fn fixture_matches(n: u32, shift: u32) -> Vec<[u32; 2]> {
    (0..n).map(|k| [k, (k + shift) % n]).collect()
}

fn write_fixture(path: &Path, schema: SchemaGeneration) -> Fixture {
    let db = Database::open(path, schema).unwrap();
    assert_eq!(db.schema(), schema);
    let mut cameras = fixture_cameras(schema);
    let names = ["root.jpg", "sub/a.jpg", "sub/deeper/b.png", "other/c.JPG", "other/d.jpg", "e.tif", "f.jpg", "g/h/i.jpeg"];
    let mut images = Vec::new();
    let (mut keypoints, mut descriptors) = (Vec::new(), Vec::new());
    for (i, name) in names.iter().take(cameras.len() + 1).enumerate() {
        let kps = fixture_keypoints(i);
        let desc = fixture_descriptors(i, kps.len());
        // Image 1 reuses camera 1; the others each bring a new camera.
        let camera = if i == 1 { CameraRef::Existing(cameras[0].camera_id) } else { CameraRef::New(&cameras[i.saturating_sub(1)]) };
        let (camera_id, image_id) = db.add_image_with_features(name, camera, &kps, &desc, "test").unwrap();
        if i != 1 {
            cameras[i.saturating_sub(1)].camera_id = camera_id;
        }
        images.push(ImageRow { image_id, name: name.to_string(), camera_id });
        keypoints.push(kps);
        descriptors.push(desc);
    }
    let pose = Rigid3::from_parts(Translation3::new(0.9, -0.1, 0.2), UnitQuaternion::from_euler_angles(0.01, -0.2, 0.05));
    let calibrated = TwoViewGeometry {
        config: TwoViewConfig::Calibrated,
        inlier_matches: fixture_matches(20, 1)[..18].to_vec(),
        f: Some(Matrix3::new(0.0, -1e-6, 3e-4, 1.1e-6, 0.0, -2e-3, -4e-4, 2.1e-3, 1.0)),
        e: Some(Matrix3::new(0.0, -0.2, 0.1, 0.3, 0.0, -0.9, -0.05, 0.95, 0.0)),
        h: None,
        cam2_from_cam1: Some(pose),
    };
    let planar = TwoViewGeometry {
        config: TwoViewConfig::Planar,
        inlier_matches: fixture_matches(20, 3),
        f: None,
        e: None,
        h: Some(Matrix3::new(1.1, 0.01, 5.0, -0.02, 0.98, -3.0, 1e-5, 2e-5, 1.0)),
        cam2_from_cam1: None,
    };
    // The first pair is written swapped (larger id first), as a matcher may.
    let pairs = vec![
        (images[1].image_id, images[0].image_id, fixture_matches(20, 1), calibrated),
        (images[0].image_id, images[2].image_id, fixture_matches(20, 3), planar),
        (images[2].image_id, images[3].image_id, fixture_matches(5, 2), TwoViewGeometry::without_models(TwoViewConfig::Degenerate)),
    ];
    for (id1, id2, matches, geometry) in &pairs {
        db.write_pair(*id1, *id2, matches, geometry).unwrap();
    }
    db.check_integrity().unwrap();
    Fixture { cameras, images, keypoints, descriptors, pairs }
}

// ---------------------------------------------------------------- read back

/// Dumps, as pycolmap 4.2.1 reads them, every camera, image, keypoint,
/// descriptor, the matches and geometries of the pairs in argv[2] (read in
/// that order), rigs and frames.
const PYCOLMAP_DUMP: &str = r#"
import sys, json
import numpy as np
import pycolmap
db = pycolmap.Database.open(sys.argv[1])
pairs = json.loads(sys.argv[2])
def mat(m):
    return None if m is None else np.asarray(m).tolist()
out = {"cameras": [], "images": [], "keypoints": {}, "descriptors": {}, "pairs": [], "rigs": [], "frames": []}
for c in db.read_all_cameras():
    out["cameras"].append({"id": c.camera_id, "model": c.model.name, "width": c.width, "height": c.height,
                           "params": [float(p) for p in c.params], "prior": bool(c.has_prior_focal_length)})
for im in db.read_all_images():
    frame = None if im.frame_id == 4294967295 else im.frame_id
    out["images"].append({"id": im.image_id, "name": im.name, "camera_id": im.camera_id, "frame_id": frame})
    out["keypoints"][str(im.image_id)] = np.asarray(db.read_keypoints(im.image_id)).tolist()
    d = db.read_descriptors(im.image_id)
    data = np.ascontiguousarray(d.data)
    out["descriptors"][str(im.image_id)] = {"type": d.type.name, "shape": list(data.shape),
                                            "values": data.view("<f4").reshape(-1).tolist()}
for i, j in pairs:
    g = db.read_two_view_geometry(i, j)
    pose = None
    if g.cam2_from_cam1 is not None:
        pose = {"xyzw": np.asarray(g.cam2_from_cam1.rotation.quat).tolist(),
                "t": np.asarray(g.cam2_from_cam1.translation).tolist()}
    out["pairs"].append({"pair": [i, j], "matches": np.asarray(db.read_matches(i, j)).tolist(),
                         "config": int(g.config), "inliers": np.asarray(g.inlier_matches).tolist(),
                         "F": mat(g.F), "E": mat(g.E), "H": mat(g.H), "pose": pose})
for r in db.read_all_rigs():
    out["rigs"].append({"id": r.rig_id, "ref": [r.ref_sensor_id.type.name, r.ref_sensor_id.id], "others": len(r.non_ref_sensors)})
for f in db.read_all_frames():
    out["frames"].append({"id": f.frame_id, "rig_id": f.rig_id,
                          "data": sorted([d.sensor_id.type.name, d.sensor_id.id, d.id] for d in f.data_ids)})
db.close()
print(json.dumps(out))
"#;

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
}

fn u32_pairs(v: &Value) -> Vec<[u32; 2]> {
    v.as_array().unwrap().iter().map(|p| [p[0].as_u64().unwrap() as u32, p[1].as_u64().unwrap() as u32]).collect()
}

fn assert_matrix(got: &Value, want: &Option<Matrix3<f64>>, what: &str) {
    match want {
        None => assert!(got.is_null(), "{what}: expected NULL, pycolmap read {got}"),
        Some(m) => {
            let rows: Vec<Vec<f64>> = got.as_array().unwrap_or_else(|| panic!("{what} missing")).iter().map(f64s).collect();
            for r in 0..3 {
                for c in 0..3 {
                    assert!(
                        (rows[r][c] - m[(r, c)]).abs() <= 1e-12 * m[(r, c)].abs().max(1.0),
                        "{what}[{r}][{c}]: {} vs {}",
                        rows[r][c],
                        m[(r, c)]
                    );
                }
            }
        }
    }
}

fn assert_pycolmap_reads_fixture(db_path: &Path, fixture: &Fixture, schema: SchemaGeneration) {
    let pairs: Vec<[u32; 2]> = fixture.pairs.iter().map(|p| [p.0, p.1]).collect();
    let dump = pycolmap_json(PYCOLMAP_DUMP, &[db_path.to_str().unwrap(), &serde_json::to_string(&pairs).unwrap()]);

    let cams = dump["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), fixture.cameras.len());
    for (got, want) in cams.iter().zip(&fixture.cameras) {
        assert_eq!(got["id"].as_u64().unwrap() as u32, want.camera_id);
        assert_eq!(got["model"].as_str().unwrap(), want.model.name());
        assert_eq!((got["width"].as_u64().unwrap() as u32, got["height"].as_u64().unwrap() as u32), (want.width, want.height));
        assert_eq!(f64s(&got["params"]), want.params, "camera {}", want.camera_id);
        assert_eq!(got["prior"].as_bool().unwrap(), want.has_prior_focal_length);
    }

    let images = dump["images"].as_array().unwrap();
    assert_eq!(images.len(), fixture.images.len());
    for (i, (got, want)) in images.iter().zip(&fixture.images).enumerate() {
        assert_eq!(got["id"].as_u64().unwrap() as u32, want.image_id);
        assert_eq!(got["name"].as_str().unwrap(), want.name);
        assert_eq!(got["camera_id"].as_u64().unwrap() as u32, want.camera_id);
        let key = want.image_id.to_string();
        let kps: Vec<[f32; 2]> = dump["keypoints"][&key]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32])
            .collect();
        assert_eq!(kps, fixture.keypoints[i], "keypoints of {}", want.name);
        let desc = &dump["descriptors"][&key];
        let want_desc = &fixture.descriptors[i];
        assert_eq!(desc["shape"], serde_json::json!([want_desc.len(), want_desc.dim() * 4]), "descriptor bytes of {}", want.name);
        let expected_type = if schema == SchemaGeneration::Modern { "UNDEFINED" } else { "SIFT" };
        assert_eq!(desc["type"].as_str().unwrap(), expected_type, "a legacy database has no type column: COLMAP 4 assumes SIFT");
        let values: Vec<f32> = f64s(&desc["values"]).into_iter().map(|v| v as f32).collect();
        assert_eq!(values, want_desc.as_slice(), "descriptor values of {}", want.name);
    }

    let got_pairs = dump["pairs"].as_array().unwrap();
    for (got, (id1, id2, matches, geometry)) in got_pairs.iter().zip(&fixture.pairs) {
        let what = format!("pair ({id1}, {id2})");
        assert_eq!(u32_pairs(&got["matches"]), *matches, "{what} matches");
        assert_eq!(got["config"].as_i64().unwrap(), i64::from(geometry.config.code()), "{what} config");
        assert_eq!(u32_pairs(&got["inliers"]), geometry.inlier_matches, "{what} inliers");
        assert_matrix(&got["F"], &geometry.f, &format!("{what} F"));
        assert_matrix(&got["E"], &geometry.e, &format!("{what} E"));
        assert_matrix(&got["H"], &geometry.h, &format!("{what} H"));
        match &geometry.cam2_from_cam1 {
            None => assert!(got["pose"].is_null(), "{what}: pose should be NULL"),
            Some(pose) => {
                let q = f64s(&got["pose"]["xyzw"]);
                let t = f64s(&got["pose"]["t"]);
                let r = pose.rotation;
                let want_q = [r.i, r.j, r.k, r.w];
                for k in 0..4 {
                    assert!((q[k] - want_q[k]).abs() < 1e-12, "{what} rotation {q:?} vs {want_q:?}");
                }
                assert_eq!(t.len(), 3, "{what} translation {t:?}");
                for (got, want) in t.iter().zip(pose.translation.vector.iter()) {
                    assert!((got - want).abs() < 1e-12, "{what} translation {t:?} vs {:?}", pose.translation.vector);
                }
            }
        }
    }

    if schema == SchemaGeneration::Modern {
        // One rig per camera, one frame per image, as COLMAP 4's extractor.
        let rigs = dump["rigs"].as_array().unwrap();
        assert_eq!(rigs.len(), fixture.cameras.len());
        for (rig, camera) in rigs.iter().zip(&fixture.cameras) {
            assert_eq!(rig["ref"], serde_json::json!(["CAMERA", camera.camera_id]));
            assert_eq!(rig["others"], 0);
        }
        let frames = dump["frames"].as_array().unwrap();
        assert_eq!(frames.len(), fixture.images.len());
        for (image, got) in fixture.images.iter().zip(images) {
            let frame = frames.iter().find(|f| f["id"] == got["frame_id"]).unwrap_or_else(|| panic!("no frame for {}", image.name));
            assert_eq!(frame["data"], serde_json::json!([["CAMERA", image.camera_id, image.image_id]]));
            let rig = rigs.iter().find(|r| r["id"] == frame["rig_id"]).unwrap();
            assert_eq!(rig["ref"][1].as_u64().unwrap() as u32, image.camera_id);
        }
    }
}

fn assert_we_read_fixture(db: &Database, fixture: &Fixture) {
    assert_eq!(db.cameras().unwrap(), fixture.cameras);
    assert_eq!(db.images().unwrap(), fixture.images);
    for (i, image) in fixture.images.iter().enumerate() {
        assert_eq!(db.image_by_name(&image.name).unwrap().as_ref(), Some(image));
        assert!(db.has_keypoints(image.image_id).unwrap());
        assert_eq!(db.keypoints(image.image_id).unwrap().unwrap(), fixture.keypoints[i]);
        assert_eq!(db.descriptors(image.image_id).unwrap().unwrap(), fixture.descriptors[i]);
    }
    for (id1, id2, matches, geometry) in &fixture.pairs {
        assert_eq!(db.matches(*id1, *id2).unwrap().as_ref(), Some(matches));
        let swapped: Vec<[u32; 2]> = matches.iter().map(|&[a, b]| [b, a]).collect();
        assert_eq!(db.matches(*id2, *id1).unwrap(), Some(swapped));
        let got = db.two_view_geometry(*id1, *id2).unwrap().unwrap();
        assert_eq!(got.config, geometry.config);
        assert_eq!(got.inlier_matches, geometry.inlier_matches);
        assert_eq!(got.f, geometry.f);
        assert_eq!(got.e, geometry.e);
        assert_eq!(got.h.is_some(), geometry.h.is_some());
    }
    let mut expected_pairs: Vec<(u32, u32)> = fixture.pairs.iter().map(|p| (p.0.min(p.1), p.0.max(p.1))).collect();
    expected_pairs.sort();
    assert_eq!(db.matched_pairs().unwrap(), expected_pairs);
    assert_eq!(db.verified_pairs().unwrap(), expected_pairs);
    assert_eq!(db.descriptor_formats().unwrap(), vec![DescriptorFormat::Float32 { dim: 128 }, DescriptorFormat::Float32 { dim: 64 }]);
    assert!(!db.has_sift_descriptors().unwrap());
}

/// Writes the fixture in `written`, reopens it asking for `other` (the
/// existing generation must win), reads it back ourselves, then with pycolmap.
fn assert_round_trip(file_name: &str, written: SchemaGeneration, other: SchemaGeneration) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(file_name);
    let fixture = write_fixture(&path, written);
    let db = Database::open(&path, other).unwrap();
    assert_eq!(db.schema(), written, "an existing database keeps its generation");
    assert_we_read_fixture(&db, &fixture);
    drop(db);
    assert_pycolmap_reads_fixture(&copy_for_colmap(&path, dir.path(), "copy.db"), &fixture, written);
}

#[test]
fn pycolmap_reads_back_a_legacy_database() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    assert_round_trip("legacy.db", SchemaGeneration::Legacy, SchemaGeneration::Modern);
}

#[test]
fn pycolmap_reads_back_a_modern_database() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    assert_round_trip("modern.db", SchemaGeneration::Modern, SchemaGeneration::Legacy);
}

#[test]
fn colmap_3_8_mapper_loads_our_legacy_database() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("legacy.db");
    let fixture = write_fixture(&path, SchemaGeneration::Legacy);
    let (images, sparse) = (dir.path().join("images"), dir.path().join("sparse"));
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&sparse).unwrap();
    let out = colmap()
        .arg("mapper")
        .arg("--database_path")
        .arg(&path)
        .arg("--image_path")
        .arg(&images)
        .arg("--output_path")
        .arg(&sparse)
        .args(["--Mapper.num_threads", "2"])
        .output()
        .unwrap();
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    // The synthetic matches cannot make a model; what counts is that
    // COLMAP 3.8 loads every row of our database without complaint.
    let num_cameras = fixture.cameras.len();
    let num_images = fixture.images.len();
    // COLMAP 3.8 loads the verified pairs (not the degenerate one); both
    // have >= 15 inliers, so their three images join the correspondence graph.
    let verified = fixture.pairs.iter().filter(|p| p.3.config != TwoViewConfig::Degenerate).count();
    assert!(log.contains(&format!("Loading cameras... {num_cameras} in")), "mapper log:\n{log}");
    assert!(log.contains(&format!("Loading matches... {verified} in")), "mapper log:\n{log}");
    assert!(log.contains(&format!("Loading images... {num_images} in")) && log.contains("(connected 3)"), "mapper log:\n{log}");
    assert!(!log.contains("Check failed"), "mapper log:\n{log}");
}

// ---------------------------------------------------------------- robustness

#[test]
fn files_that_are_not_colmap_databases_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.db");
    std::fs::write(&text, b"this is not an SQLite file, just text that is long enough to have a header of 100 bytes ............").unwrap();
    assert!(matches!(Database::open(&text, SchemaGeneration::Legacy), Err(ColmapError::NotSqlite { .. })));

    let other = dir.path().join("other.db");
    rusqlite::Connection::open(&other).unwrap().execute_batch("CREATE TABLE photos(id INTEGER)").unwrap();
    match Database::open(&other, SchemaGeneration::Legacy) {
        Err(ColmapError::NotColmap { reason, .. }) => assert!(reason.contains("cameras"), "{reason}"),
        Err(e) => panic!("expected NotColmap, got {e}"),
        Ok(_) => panic!("expected NotColmap, got a database"),
    }
    let mode: String = rusqlite::Connection::open(&other).unwrap().query_row("PRAGMA journal_mode", [], |r| r.get(0)).unwrap();
    assert_eq!(mode, "delete", "a foreign database is left as it was");
}

#[test]
fn a_locked_database_fails_after_the_busy_timeout() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("db.db");
    drop(Database::open(&path, SchemaGeneration::Legacy).unwrap());
    let holder = rusqlite::Connection::open(&path).unwrap();
    holder
        .execute_batch("BEGIN IMMEDIATE; INSERT INTO cameras(model, width, height, params, prior_focal_length) VALUES(0, 1, 1, NULL, 0);")
        .unwrap();
    let start = Instant::now();
    let result = Database::open(&path, SchemaGeneration::Legacy);
    let waited = start.elapsed();
    match result {
        Err(e @ ColmapError::Locked { .. }) => assert!(e.to_string().contains("locked"), "{e}"),
        Err(e) => panic!("expected Locked, got {e}"),
        Ok(_) => panic!("expected Locked, got a database"),
    }
    assert!(waited >= BUSY_TIMEOUT - Duration::from_millis(500), "gave up after {waited:?}");
    holder.execute_batch("ROLLBACK").unwrap();
    assert!(Database::open(&path, SchemaGeneration::Legacy).is_ok());
}

#[test]
fn an_aborted_transaction_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let db = Database::open(dir.path().join("db.db"), SchemaGeneration::Modern).unwrap();
    let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 100.0, 64, 64);
    {
        let tx = db.begin().unwrap();
        tx.add_image_with_camera("a.jpg", CameraRef::New(&camera)).unwrap();
        // Dropped without commit.
    }
    assert_eq!((db.num_cameras().unwrap(), db.num_images().unwrap()), (0, 0));
    let tx = db.begin().unwrap();
    let (camera_id, image_id) = tx.add_image_with_camera("a.jpg", CameraRef::New(&camera)).unwrap();
    tx.commit().unwrap();
    assert_eq!(db.images().unwrap(), vec![ImageRow { image_id, name: "a.jpg".into(), camera_id }]);
    // Keypoints and descriptors of different lengths are refused whole.
    let descriptors = Descriptors::new(64, vec![0.125; 64 * 3]).unwrap();
    assert!(db.write_features(image_id, &[[0.5, 0.5]], &descriptors, "test").is_err());
    assert!(!db.has_keypoints(image_id).unwrap() && !db.has_descriptors(image_id).unwrap());
    assert!(db.add_image("a.jpg", camera_id).is_err(), "names are unique");
    assert!(db.add_image("dir\\b.jpg", camera_id).is_err(), "COLMAP names use /");
}

#[test]
fn overwrite_removes_features_and_the_pairs_that_used_them() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("db.db");
    let fixture = write_fixture(&path, SchemaGeneration::Legacy);
    let db = Database::open(&path, SchemaGeneration::Legacy).unwrap();
    let first = fixture.images[0].image_id;
    db.delete_features(first).unwrap();
    assert!(!db.has_keypoints(first).unwrap() && !db.has_descriptors(first).unwrap());
    let (a, b) = (fixture.images[2].image_id, fixture.images[3].image_id);
    assert_eq!(db.matched_pairs().unwrap(), vec![(a, b)], "only the pair without image {first} is left");
    db.clear_features().unwrap();
    assert_eq!(db.num_keypoints().unwrap(), 0);
    assert!(db.matched_pairs().unwrap().is_empty() && db.verified_pairs().unwrap().is_empty());
    assert_eq!(db.num_images().unwrap(), fixture.images.len(), "images stay");
}

#[test]
fn pycolmap_sift_descriptors_are_recognised() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sift.db");
    let script = r#"
import sys, json, numpy as np, pycolmap
db = pycolmap.Database.open(sys.argv[1])
cam = pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.SIMPLE_RADIAL, 500.0, 640, 480)
cam_id = db.write_camera(cam, use_camera_id=False)
im = pycolmap.Image(name="s.jpg", camera_id=cam_id)
image_id = db.write_image(im, use_image_id=False)
db.write_keypoints(image_id, np.zeros((2, 4), dtype=np.float32))
db.write_descriptors(image_id, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, np.zeros((2, 128), dtype=np.uint8)))
db.close()
print(json.dumps(image_id))
"#;
    let image_id = pycolmap_json(script, &[path.to_str().unwrap()]).as_u64().unwrap() as ImageId;
    let db = Database::open(&path, SchemaGeneration::Legacy).unwrap();
    assert!(db.has_sift_descriptors().unwrap());
    assert!(db.descriptors(image_id).is_err(), "SIFT rows are not read as RDD descriptors");
    assert_eq!(db.keypoints(image_id).unwrap().unwrap(), vec![[0.0, 0.0]; 2], "4-column keypoints read as x, y");
}

#[test]
fn our_features_are_still_ours_after_pycolmap_migrates_a_legacy_database() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("legacy.db");
    let fixture = write_fixture(&path, SchemaGeneration::Legacy);
    // Opening it is what COLMAP 4's tools do: the migration to the modern
    // schema gives our descriptor rows type 0, COLMAP's SIFT.
    let script = r#"
import sys, json, pycolmap, sqlite3
pycolmap.Database.open(sys.argv[1]).close()
print(json.dumps(sorted({t for (t,) in sqlite3.connect(sys.argv[1]).execute("SELECT type FROM descriptors")})))
"#;
    assert_eq!(pycolmap_json(script, &[path.to_str().unwrap()]), serde_json::json!([0]), "the migration's descriptor type");
    let db = Database::open(&path, SchemaGeneration::Legacy).unwrap();
    assert_eq!(db.schema(), SchemaGeneration::Modern);
    assert!(!db.has_sift_descriptors().unwrap());
    assert_we_read_fixture(&db, &fixture);
}

// ---------------------------------------------------------------- kill -9

const KILL_DB_ENV: &str = "RDD_COLMAP_KILL_TEST_DB";

/// The writer process of `kill_9_leaves_only_complete_images`: adds big
/// images one transaction at a time until it is killed.
#[test]
#[ignore = "helper process, started (with --ignored) by kill_9_leaves_only_complete_images"]
fn kill_9_child_writer() {
    let path = std::env::var(KILL_DB_ENV).expect("run by kill_9_leaves_only_complete_images, which sets the database path");
    let db = Database::open(&path, SchemaGeneration::Modern).unwrap();
    let keypoints: Vec<[f32; 2]> = (0..4096).map(|k| [k as f32 + 0.5, 0.5]).collect();
    let descriptors = Descriptors::new(256, vec![0.0625; 4096 * 256]).unwrap();
    for i in 0.. {
        let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 100.0 + i as f64, 640, 480);
        let name = format!("writer{}/{i:05}.jpg", std::process::id());
        db.add_image_with_features(&name, CameraRef::New(&camera), &keypoints, &descriptors, "test").unwrap();
    }
}

#[test]
fn kill_9_leaves_only_complete_images() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.db");
    for round in 0..3 {
        // The test's name in the harness: its module path without the crate's name.
        let writer = format!("{}::kill_9_child_writer", module_path!().split_once("::").map_or("", |(_, module)| module));
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--exact", writer.as_str(), "--ignored", "--nocapture"])
            .env(KILL_DB_ENV, &path)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Let it write a few images, then kill it at an arbitrary moment.
        let target = 3 * (round + 1);
        let start = Instant::now();
        while count_rows(&path, "images") < target {
            assert!(start.elapsed() < Duration::from_secs(60), "child wrote too slowly");
            assert!(child.try_wait().unwrap().is_none(), "child writer died on its own");
            std::thread::sleep(Duration::from_millis(20 + 7 * round as u64));
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        let db = Database::open(&path, SchemaGeneration::Legacy).unwrap();
        db.check_integrity().unwrap();
        let images = db.images().unwrap();
        assert!(images.len() >= target);
        assert_eq!(db.num_cameras().unwrap(), images.len());
        for image in &images {
            assert_eq!(db.keypoints(image.image_id).unwrap().map(|k| k.len()), Some(4096), "{} incomplete", image.name);
            assert_eq!(db.descriptors(image.image_id).unwrap().map(|d| d.len()), Some(4096), "{} incomplete", image.name);
            assert!(db.camera(image.camera_id).unwrap().is_some());
        }
        drop(db);
        assert_eq!(count_rows(&path, "frame_data"), images.len(), "one frame per image");
    }
}

/// Rows of `table`, read without creating anything; 0 while the database
/// or its tables do not exist yet.
fn count_rows(path: &Path, table: &str) -> usize {
    let Ok(conn) = rusqlite::Connection::open_with_flags(path, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY) else { return 0 };
    conn.query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get::<_, i64>(0)).map(|n| n as usize).unwrap_or(0)
}
