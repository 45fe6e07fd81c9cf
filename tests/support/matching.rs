//! Shared by the `match_*` tests: a synthetic database, the binary, and the
//! real COLMAP clients (COLMAP 3.8's `colmap`, pycolmap 4.2.1 in
//! `.venv-colmap`, from `.ci/install-colmap.sh`); the tests that use them
//! check `tests/requirements` first.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::UnitQuaternion;
use rdd_colmap::colmap::{Database, SchemaGeneration};
use rdd_colmap::synthetic::{MultiViewScene, MultiViewSpec};

pub const INSTALL_HINT: &str = "run .ci/install-colmap.sh (Debian's colmap 3.8 and pycolmap 4.2.1 in .venv-colmap)";

/// A new database at `dir/name` holding the synthetic scene of `spec`.
pub fn synthetic_database(dir: &Path, name: &str, schema: SchemaGeneration, spec: &MultiViewSpec) -> (PathBuf, MultiViewScene) {
    let path = dir.join(name);
    let scene = MultiViewScene::generate(spec);
    let db = Database::open(&path, schema).expect("create database");
    scene.write(&db).expect("write the synthetic scene");
    (path, scene)
}

/// `rdd-colmap match --database DB ARGS...`.
pub fn match_command(db: &Path, args: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_rdd-colmap"));
    command.arg("match").arg("--database").arg(db).args(args);
    command
}

/// Runs `rdd-colmap match` and returns its output (whatever its status).
pub fn run_match(db: &Path, args: &[&str]) -> Output {
    match_command(db, args).output().expect("run rdd-colmap")
}

/// Runs `rdd-colmap match`, which must succeed; returns its stdout.
pub fn run_match_ok(db: &Path, args: &[&str]) -> String {
    let out = run_match(db, args);
    assert!(out.status.success(), "rdd-colmap match failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("UTF-8 summary")
}

/// The number after `label` on its summary line, e.g. `matched` in
/// "pairs: 45 selected (...), 0 already in the database, 45 matched".
pub fn summary_count(summary: &str, before: &str) -> usize {
    let at = summary.find(before).unwrap_or_else(|| panic!("`{before}` not in the summary:\n{summary}"));
    let head = summary[..at].trim_end();
    let digits: String = head.chars().rev().take_while(|c| c.is_ascii_digit()).collect::<Vec<_>>().into_iter().rev().collect();
    digits.parse().unwrap_or_else(|_| panic!("no count before `{before}` in:\n{summary}"))
}

/// COLMAP 3.8's `colmap`, which must be installed.
pub fn colmap() -> Command {
    let found = Command::new("colmap").arg("help").output().map(|o| o.status.success()).unwrap_or(false);
    assert!(found, "`colmap` is not installed: {INSTALL_HINT}");
    Command::new("colmap")
}

/// `(registered images, 3D points)` of the largest model COLMAP 3.8's
/// mapper makes of `db` (models written under `dir`).
pub fn colmap_3_8_largest_model(db: &Path, images: &Path, dir: &Path) -> (usize, usize) {
    let sparse = dir.join("sparse");
    std::fs::create_dir_all(&sparse).unwrap();
    let out = colmap()
        .arg("mapper")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .arg("--output_path")
        .arg(&sparse)
        .output()
        .unwrap();
    assert!(out.status.success(), "colmap mapper failed:\n{}", String::from_utf8_lossy(&out.stderr));
    std::fs::read_dir(&sparse)
        .unwrap()
        .map(|model| {
            let out = colmap().arg("model_analyzer").arg("--path").arg(model.unwrap().path()).output().unwrap();
            let log = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
            let value = |key: &str| -> usize {
                let line = log.lines().find(|l| l.contains(key)).unwrap_or_else(|| panic!("no {key} in model_analyzer's output:\n{log}"));
                line.rsplit(' ').next().unwrap().trim().parse().unwrap()
            };
            (value("Registered images:"), value("Points:"))
        })
        .max()
        .unwrap_or((0, 0))
}

/// Runs a python script with pycolmap and the given arguments; returns its
/// stdout parsed as JSON.
pub fn pycolmap_json(script: &str, args: &[&Path]) -> serde_json::Value {
    let out = Command::new(crate::support::requirements::pycolmap_python())
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .expect("run pycolmap python");
    assert!(out.status.success(), "pycolmap script failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the pycolmap script prints JSON")
}

/// The largest angle (degrees) between the relative rotations
/// `R_i R_j^T` of every two registered images and the ground truth's:
/// free of the similarity that relates a reconstruction to the truth.
pub fn max_relative_rotation_error(estimated: &[(String, UnitQuaternion<f64>)], scene: &MultiViewScene) -> f64 {
    let truth =
        |name: &str| scene.views.iter().find(|v| v.name == name).unwrap_or_else(|| panic!("unknown image {name}")).cam_from_world.rotation;
    let mut worst: f64 = 0.0;
    for (i, (name_i, r_i)) in estimated.iter().enumerate() {
        for (name_j, r_j) in &estimated[i + 1..] {
            let est = r_i * r_j.inverse();
            let gt = truth(name_i) * truth(name_j).inverse();
            worst = worst.max(est.angle_to(&gt).to_degrees());
        }
    }
    worst
}
