//! Helpers shared by the `extract_*` tests: the binary, test weights, test
//! images and database inspection.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use image::{ImageBuffer, Rgb};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rdd_colmap::colmap::{Database, SchemaGeneration};

pub const INSTALL_HINT: &str = "run `bash .ci/install-colmap.sh` (installs Debian's colmap 3.8 and pycolmap 4.2.1 in .venv-colmap)";

/// The `rdd-colmap` binary.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rdd-colmap"))
}

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A folder of `../shared`; fails when it is missing (tests check
/// `requirements::Need::Shared` first).
pub fn shared(relative: &str) -> PathBuf {
    let path = manifest().join("../shared").join(relative);
    assert!(path.exists(), "{} is missing: these tests need the shared data beside the repository", path.display());
    path
}

/// Random weights of the small v2_mini_shared architecture (its yaml, a
/// copy of `../shared/parity`'s, in `fixtures/extract`), made once per
/// test binary with `rdd-colmap init-weights` (the features are
/// meaningless but real network outputs: fine for database tests).
pub fn weights() -> &'static Path {
    static WEIGHTS: OnceLock<PathBuf> = OnceLock::new();
    WEIGHTS.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
        let path = dir.join("extract_tests_v2_mini_shared.safetensors");
        if !path.exists() {
            let partial = dir.join(format!("extract_tests_weights.{}.partial", std::process::id()));
            let out = bin()
                .args(["init-weights", "--model-config"])
                .arg(manifest().join("fixtures/extract/v2_mini_shared.yaml"))
                .arg("-o")
                .arg(&partial)
                .output()
                .expect("run rdd-colmap init-weights");
            assert!(out.status.success(), "init-weights failed: {}", String::from_utf8_lossy(&out.stderr));
            std::fs::rename(&partial, &path).unwrap();
        }
        path
    })
}

/// `rdd-colmap extract --weights W --database DB --image-path IMAGES ARGS`.
pub fn extract_cmd(db: &Path, images: &Path, args: &[&str]) -> Command {
    let mut cmd = bin();
    cmd.arg("extract").arg("--weights").arg(weights()).arg("--database").arg(db).arg("--image-path").arg(images).args(args);
    cmd
}

/// Run `extract` and return its output (whatever the exit status).
pub fn extract(db: &Path, images: &Path, args: &[&str]) -> Output {
    extract_cmd(db, images, args).output().expect("run rdd-colmap extract")
}

/// Run `extract`, asserting it succeeds; returns its stderr.
pub fn extract_ok(db: &Path, images: &Path, args: &[&str]) -> String {
    let out = extract(db, images, args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "extract failed ({}):\n{stderr}", out.status);
    stderr
}

/// A textured RGB image (seeded noise, so the network finds keypoints).
pub fn noise_image(width: u32, height: u32, seed: u64) -> ImageBuffer<Rgb<u8>, Vec<u8>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    ImageBuffer::from_fn(width, height, |_, _| Rgb([rng.random(), rng.random(), rng.random()]))
}

/// Save a noise image at `path` (format from the extension).
pub fn write_noise_image(path: &Path, width: u32, height: u32, seed: u64) {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).unwrap();
    }
    noise_image(width, height, seed).save(path).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
}

/// Open a database with our layer (to inspect it).
pub fn open(db: &Path) -> Database {
    Database::open(db, SchemaGeneration::Legacy).unwrap_or_else(|e| panic!("open {}: {e}", db.display()))
}

/// Names of the images in the database, sorted.
pub fn image_names(db: &Database) -> Vec<String> {
    let mut names: Vec<String> = db.images().unwrap().into_iter().map(|i| i.name).collect();
    names.sort();
    names
}

/// Row count of a table, with plain SQLite.
pub fn count(db: &Path, table: &str) -> i64 {
    let conn = rusqlite::Connection::open(db).unwrap();
    conn.query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get(0)).unwrap()
}

/// Every image is complete: a camera, keypoints and descriptors of the
/// same count; in a modern database one frame with the image as its data.
pub fn assert_every_image_complete(db: &Database) {
    for image in db.images().unwrap() {
        let id = image.image_id;
        assert!(db.camera(image.camera_id).unwrap().is_some(), "image {} lacks its camera", image.name);
        let keypoints = db.keypoints(id).unwrap().unwrap_or_else(|| panic!("image {} lacks keypoints", image.name));
        let descriptors = db.descriptors(id).unwrap().unwrap_or_else(|| panic!("image {} lacks descriptors", image.name));
        assert_eq!(keypoints.len(), descriptors.len(), "image {}", image.name);
        assert!(!keypoints.is_empty(), "image {} has no keypoints", image.name);
    }
    if db.schema() == SchemaGeneration::Modern {
        let conn = rusqlite::Connection::open(db.path()).unwrap();
        let orphans: i64 = conn
            .query_row(
                "SELECT COUNT(*) FROM images WHERE image_id NOT IN (SELECT data_id FROM frame_data WHERE sensor_type = 0)",
                [],
                |r| r.get(0),
            )
            .unwrap();
        assert_eq!(orphans, 0, "images without a frame");
    }
}

/// The lines of `stderr` that mention `needle`.
pub fn lines_with<'a>(stderr: &'a str, needle: &str) -> Vec<&'a str> {
    stderr.lines().filter(|l| l.contains(needle)).collect()
}

/// `(extracted, skipped, failed)` from the summary line of `extract`.
pub fn summary_counts(stderr: &str) -> (usize, usize, usize) {
    let line = stderr.lines().find(|l| l.contains(": extracted ")).unwrap_or_else(|| panic!("no summary line in:\n{stderr}"));
    let numbers: Vec<usize> = line.split(|c: char| !c.is_ascii_digit()).filter(|s| !s.is_empty()).map(|s| s.parse().unwrap()).collect();
    let n = numbers.len();
    assert!(n >= 3, "summary line without three counts: {line}");
    (numbers[n - 3], numbers[n - 2], numbers[n - 1])
}

/// A folder of `n` textured PNG photos `img_0.png`..., `width` x `height`.
pub fn noise_folder(dir: &Path, n: usize, width: u32, height: u32) -> PathBuf {
    let images = dir.join("images");
    for i in 0..n {
        write_noise_image(&images.join(format!("img_{i}.png")), width, height, i as u64);
    }
    images
}

/// `(image_id, rows, data)` of every keypoints row, by image id.
pub fn keypoint_rows(db: &Path) -> Vec<(i64, i64, Vec<u8>)> {
    let conn = rusqlite::Connection::open(db).unwrap();
    let mut stmt = conn.prepare("SELECT image_id, rows, data FROM keypoints ORDER BY image_id").unwrap();
    let rows = stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?))).unwrap().collect::<rusqlite::Result<Vec<_>>>().unwrap();
    rows
}
