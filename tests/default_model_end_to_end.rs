//! The built-in model on real photos, end to end: `rdd-colmap extract`
//! (no `--weights`) and `rdd-colmap match` on Strecha's Herz-Jesus-P8 at
//! reduced resolution (to keep CI short), then COLMAP 3.8's `colmap mapper`
//! must register at least 90% of the images in one model. The set is one of
//! the evaluation sets: the model was never trained on it.
use crate::support::requirements;

use std::path::{Path, PathBuf};
use std::process::Command;

use rdd_colmap::demo::mapper::models;
use requirements::Need;

fn run(cmd: &mut Command, what: &str) {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(out.status.success(), "{what} failed:\n{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

fn images() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/images/strecha/Herz-Jesus-P8/images");
    assert!(dir.is_dir(), "{} is missing", dir.display());
    dir
}

#[test]
fn colmap_mapper_registers_the_set_from_the_built_in_models_features() {
    if !requirements::met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    let images = images();
    let count = std::fs::read_dir(&images).unwrap().count();
    let dir = tempfile::tempdir().unwrap();
    let (db, sparse) = (dir.path().join("db.db"), dir.path().join("sparse"));
    let bin = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_rdd-colmap"));
        c.args(["--threads", "2"]);
        c
    };
    run(
        bin().arg("extract").arg("--database").arg(&db).arg("--image-path").arg(&images).args([
            "--max-image-size",
            "640",
            "--single-camera",
            "--quiet",
        ]),
        "extract",
    );
    run(bin().arg("match").arg("--database").arg(&db).args(["--pairs", "exhaustive", "--quiet"]), "match");
    std::fs::create_dir(&sparse).unwrap();
    run(
        Command::new("colmap")
            .arg("mapper")
            .arg("--database_path")
            .arg(&db)
            .arg("--image_path")
            .arg(&images)
            .arg("--output_path")
            .arg(&sparse),
        "colmap mapper",
    );
    let largest = models(&sparse).unwrap().iter().map(|m| m.registered).max().unwrap_or(0);
    eprintln!("colmap mapper registered {largest} of {count} images");
    assert!(largest as f64 >= 0.9 * count as f64, "registered {largest} of {count}");
}
