//! Cameras as COLMAP makes them: our EXIF focal lengths, camera models and
//! camera sharing against COLMAP 3.8's `colmap feature_extractor` and
//! pycolmap 4.2.1's `extract_features` on the EXIF photos of
//! `../shared/images/sceaux_castle`, and our projection against pycolmap's.
//! Needs the tools of `.ci/install-colmap.sh`; skipped without them
//! (failed under `.ci/run`, see `tests/requirements`).
use crate::support::requirements;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use rdd_colmap::colmap::*;
use requirements::Need;
use serde_json::Value;

const INSTALL_HINT: &str = "run `bash .ci/install-colmap.sh` (installs Debian's colmap 3.8 and pycolmap 4.2.1 in .venv-colmap)";

fn sceaux() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sceaux_castle");
    assert!(dir.is_dir(), "{} is missing (the shared image sets)", dir.display());
    dir
}

fn run_python(script: &str, args: &[&str]) -> Vec<u8> {
    let out = Command::new(requirements::pycolmap_python()).arg("-c").arg(script).args(args).output().expect("run pycolmap");
    assert!(out.status.success(), "pycolmap script failed: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

/// The images of `dir` in COLMAP's order (sorted names).
fn image_names(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.to_lowercase().ends_with(".jpg"))
        .collect();
    names.sort();
    assert!(names.len() >= 2, "expected the sceaux images in {}", dir.display());
    names
}

/// Our camera for every image of `dir`, assigned in COLMAP's order, with
/// camera ids numbered as COLMAP numbers new cameras.
fn our_cameras(dir: &Path, rule: ExifRule) -> HashMap<String, Camera> {
    let options = CameraOptions { model: CameraModel::SimpleRadial, params: None, sharing: CameraSharing::ByExif, focal_rule: rule };
    let mut assigner = CameraAssigner::new(options).unwrap();
    let mut cameras: HashMap<CameraId, Camera> = HashMap::new();
    let mut by_image = HashMap::new();
    for name in image_names(dir) {
        let path = dir.join(&name);
        let (width, height) = image::image_dimensions(&path).unwrap();
        let exif = ImageExif::read(&path).unwrap().camera;
        let decision = assigner.assign(&name, width, height, &exif).unwrap();
        let camera_id = match &decision.choice {
            CameraChoice::Existing(id) => *id,
            CameraChoice::New(camera) => {
                let id = cameras.len() as CameraId + 1;
                cameras.insert(id, Camera { camera_id: id, ..camera.clone() });
                id
            }
        };
        assigner.confirm(decision, camera_id);
        by_image.insert(name, cameras[&camera_id].clone());
    }
    by_image
}

/// Compare COLMAP's camera of each image with ours: model, size, focal
/// length within 0.1 %, principal point, prior flag, and the grouping.
fn assert_same_cameras(colmap: &HashMap<String, Camera>, ours: &HashMap<String, Camera>, tool: &str) {
    assert_eq!(colmap.len(), ours.len(), "{tool} extracted a different number of images");
    for (name, theirs) in colmap {
        let mine = &ours[name];
        assert_eq!((mine.model, mine.width, mine.height), (theirs.model, theirs.width, theirs.height), "{name}");
        let (f_mine, f_theirs) = (mine.mean_focal_length().unwrap(), theirs.mean_focal_length().unwrap());
        assert!((f_mine - f_theirs).abs() <= 1e-3 * f_theirs, "{name}: focal {f_mine} vs {tool}'s {f_theirs}");
        assert_eq!(mine.principal_point(), theirs.principal_point(), "{name}");
        assert_eq!(mine.has_prior_focal_length, theirs.has_prior_focal_length, "{name}: prior flag");
    }
    for (a, cam_a) in colmap {
        for (b, cam_b) in colmap {
            let theirs = cam_a.camera_id == cam_b.camera_id;
            let mine = ours[a].camera_id == ours[b].camera_id;
            assert_eq!(mine, theirs, "{a} and {b}: {tool} shares a camera: {theirs}, we: {mine}");
        }
    }
}

fn cameras_by_image(db: &Database) -> HashMap<String, Camera> {
    let cameras: HashMap<CameraId, Camera> = db.cameras().unwrap().into_iter().map(|c| (c.camera_id, c)).collect();
    db.images().unwrap().into_iter().map(|im| (im.name, cameras[&im.camera_id].clone())).collect()
}

#[test]
fn colmap_3_8_feature_extractor_makes_our_cameras() {
    if !requirements::met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    let images = sceaux();
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("sift.db");
    let status = Command::new("colmap")
        .arg("feature_extractor")
        .arg("--database_path")
        .arg(&db_path)
        .arg("--image_path")
        .arg(&images)
        .args(["--ImageReader.camera_model", "SIMPLE_RADIAL"])
        .args(["--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", "2"])
        .args(["--SiftExtraction.max_image_size", "640", "--SiftExtraction.max_num_features", "256"])
        .output()
        .unwrap_or_else(|e| panic!("cannot run colmap ({e}): {INSTALL_HINT}"));
    assert!(status.status.success(), "colmap feature_extractor failed: {}", String::from_utf8_lossy(&status.stderr));

    let db = Database::open(&db_path, SchemaGeneration::Legacy).unwrap();
    assert_eq!(db.schema(), SchemaGeneration::Legacy);
    assert!(db.has_sift_descriptors().unwrap(), "COLMAP's own SIFT rows are recognised");
    let colmap = cameras_by_image(&db);
    assert!(colmap.values().all(|c| c.has_prior_focal_length), "the sceaux photos carry EXIF focal lengths");
    assert_same_cameras(&colmap, &our_cameras(&images, ExifRule::Colmap3), "COLMAP 3.8");
}

/// pycolmap 4.2.1's extraction (CPU SIFT, 2 threads), then a dump of the
/// rig, frame and frame data rows it wrote.
const PYCOLMAP_EXTRACT: &str = r#"
import sys, json, pycolmap
options = pycolmap.FeatureExtractionOptions()
options.use_gpu = False
options.num_threads = 2
options.max_image_size = 640
options.sift.max_num_features = 256
reader = pycolmap.ImageReaderOptions()
reader.camera_model = "SIMPLE_RADIAL"
pycolmap.extract_features(sys.argv[1], sys.argv[2], reader_options=reader, extraction_options=options, device=pycolmap.Device.cpu)
"#;

/// `(image name, camera id, rig ref sensor, frame sensor type)` of every
/// image: the rig and frame rows that tie images to cameras.
fn rig_rows(path: &Path) -> Vec<(String, i64, i64, i64)> {
    let conn = rusqlite::Connection::open(path).unwrap();
    let mut stmt = conn
        .prepare(
            "SELECT images.name, images.camera_id, rigs.ref_sensor_id, frame_data.sensor_type FROM images
             JOIN frame_data ON frame_data.data_id = images.image_id AND frame_data.sensor_id = images.camera_id
             JOIN frames ON frames.frame_id = frame_data.frame_id
             JOIN rigs ON rigs.rig_id = frames.rig_id ORDER BY images.name",
        )
        .unwrap();
    let rows =
        stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))).unwrap().collect::<rusqlite::Result<Vec<_>>>().unwrap();
    rows
}

fn table_sizes(path: &Path) -> Vec<usize> {
    let conn = rusqlite::Connection::open(path).unwrap();
    ["cameras", "rigs", "rig_sensors", "frames", "frame_data", "images"]
        .iter()
        .map(|t| conn.query_row(&format!("SELECT COUNT(*) FROM {t}"), [], |r| r.get::<_, i64>(0)).unwrap() as usize)
        .collect()
}

#[test]
fn pycolmap_4_2_1_extract_features_makes_our_cameras_rigs_and_frames() {
    if !requirements::met(&[Need::Shared, Need::Pycolmap]) {
        return;
    }
    let images = sceaux();
    let dir = tempfile::tempdir().unwrap();
    let theirs_path = dir.path().join("pycolmap.db");
    run_python(PYCOLMAP_EXTRACT, &[theirs_path.to_str().unwrap(), images.to_str().unwrap()]);
    let theirs = Database::open(&theirs_path, SchemaGeneration::Modern).unwrap();
    assert_eq!(theirs.schema(), SchemaGeneration::Modern);
    assert!(theirs.has_sift_descriptors().unwrap());
    let colmap = cameras_by_image(&theirs);
    drop(theirs);
    let ours = our_cameras(&images, ExifRule::Colmap4);
    assert_same_cameras(&colmap, &ours, "pycolmap 4.2.1");

    // The same images written by our layer get the same rig and frame rows.
    let ours_path = dir.path().join("ours.db");
    let db = Database::open(&ours_path, SchemaGeneration::Modern).unwrap();
    let descriptors = Descriptors::new(64, vec![0.125; 64]).unwrap();
    let mut written: HashMap<CameraId, CameraId> = HashMap::new();
    for name in image_names(&images) {
        let camera = &ours[&name];
        let camera_ref = match written.get(&camera.camera_id) {
            Some(id) => CameraRef::Existing(*id),
            None => CameraRef::New(camera),
        };
        let (camera_id, _) = db.add_image_with_features(&name, camera_ref, &[[0.5, 0.5]], &descriptors, "test").unwrap();
        written.insert(camera.camera_id, camera_id);
    }
    drop(db);
    assert_eq!(table_sizes(&ours_path), table_sizes(&theirs_path), "rows of cameras, rigs, rig_sensors, frames, frame_data, images");
    assert_eq!(rig_rows(&ours_path), rig_rows(&theirs_path));
}

/// Projects and unprojects sample points with pycolmap for the cameras in
/// argv[1] (JSON: model name, width, height, params, points).
const PYCOLMAP_PROJECT: &str = r#"
import sys, json, numpy as np, pycolmap
out = []
for c in json.loads(sys.argv[1]):
    cam = pycolmap.Camera(model=c["model"], width=c["width"], height=c["height"], params=c["params"])
    proj = [None if p is None else np.asarray(p).ravel().tolist() for p in (cam.img_from_cam(np.array(x, dtype=float)) for x in c["cam_points"])]
    unproj = [None if p is None else np.asarray(p).ravel().tolist() for p in (cam.cam_from_img(np.array(x, dtype=float)) for x in c["img_points"])]
    out.append({"img_from_cam": proj, "cam_from_img": unproj})
print(json.dumps(out))
"#;

fn distorted(model: CameraModel) -> Camera {
    let mut camera = Camera::with_focal_length(model, 520.0, 640, 480);
    let extra = model.extra_params_idxs();
    let values = [0.04, -0.01, 0.001, -0.0015, 0.002, 0.004, 0.0012, -0.0008, 0.0004, 0.0002, 0.0001, -0.0001];
    for (slot, v) in camera.params[extra].iter_mut().zip(values) {
        *slot += v;
    }
    match model {
        CameraModel::Eucm => camera.params[4..6].copy_from_slice(&[0.55, 1.05]),
        CameraModel::Fov => camera.params[4] = 0.9,
        _ => {}
    }
    camera
}

#[test]
fn projection_matches_pycolmap_for_every_model() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let cam_points = [[0.0, 0.0, 1.0], [0.3, -0.2, 1.5], [-0.5, 0.4, 2.0], [1.0, 0.5, 3.0], [0.2, 0.1, -1.0]];
    let img_points = [[320.0, 240.0], [10.5, 20.5], [600.0, 400.0], [100.0, 450.0]];
    let cameras: Vec<Camera> = CameraModel::ALL.into_iter().map(distorted).collect();
    let request: Vec<Value> = cameras
        .iter()
        .map(|c| serde_json::json!({"model": c.model.name(), "width": c.width, "height": c.height, "params": c.params, "cam_points": cam_points, "img_points": img_points}))
        .collect();
    let out: Value = serde_json::from_slice(&run_python(PYCOLMAP_PROJECT, &[&serde_json::to_string(&request).unwrap()])).unwrap();
    let close = |ours: Option<[f64; 2]>, theirs: &Value, scale: f64, what: String| match (ours, theirs.as_array()) {
        (None, None) => {}
        (Some(p), Some(q)) => {
            let (x, y) = (q[0].as_f64().unwrap(), q[1].as_f64().unwrap());
            assert!((p[0] - x).abs() < 1e-6 * scale && (p[1] - y).abs() < 1e-6 * scale, "{what}: ours {p:?}, pycolmap [{x}, {y}]");
        }
        _ => panic!("{what}: ours {ours:?}, pycolmap {theirs}"),
    };
    for (camera, got) in cameras.iter().zip(out.as_array().unwrap()) {
        for (point, theirs) in cam_points.iter().zip(got["img_from_cam"].as_array().unwrap()) {
            close(camera.img_from_cam(*point), theirs, 1000.0, format!("{} img_from_cam {point:?}", camera.model));
        }
        for (point, theirs) in img_points.iter().zip(got["cam_from_img"].as_array().unwrap()) {
            close(camera.cam_from_img(*point), theirs, 1.0, format!("{} cam_from_img {point:?}", camera.model));
        }
    }
}
