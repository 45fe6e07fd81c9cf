//! Bad input: every kind of file that is not a usable image is either
//! handled or skipped with exactly one line naming it and the reason, the
//! batch goes on and the summary counts it; bad databases and folders give
//! one clear error, never a panic.
use crate::support::requirements;

use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

use crate::support::extract::*;
use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbaImage};
use requirements::Need;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/extract").join(name)
}

fn stderr_of(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).to_string()
}

/// Files the batch must extract although they are unusual.
const HANDLED: [&str; 8] = ["gray.png", "rgba.png", "rgb16.png", "gray16.png", "cmyk.jpg", "palette.png", "small_50x40.png", "wide.jpg"];

/// Files it must skip, each with a word of the reason it must give.
const SKIPPED: [(&str, &str); 5] = [
    ("corrupt.jpg", "cannot decode"),
    ("truncated.jpg", "cannot decode"),
    ("empty.png", "empty file"),
    ("notes.jpg", "cannot decode"),
    ("tiny_20x20.png", "too small"),
];

/// The non-UTF-8 file name (valid JPEG content): COLMAP names are UTF-8 text.
const NON_UTF8_NAME: &[u8] = b"bad_\xff\xfe_name.jpg";

fn bad_folder(dir: &Path) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let noise = noise_image(96, 80, 1);
    GrayImage::from_fn(96, 80, |x, y| Luma([noise.get_pixel(x, y)[0]])).save(images.join("gray.png")).unwrap();
    RgbaImage::from_fn(96, 80, |x, y| {
        let p = noise.get_pixel(x, y);
        image::Rgba([p[0], p[1], p[2], (x * 2) as u8])
    })
    .save(images.join("rgba.png"))
    .unwrap();
    let rgb16: ImageBuffer<Rgb<u16>, Vec<u16>> = ImageBuffer::from_fn(96, 80, |x, y| {
        let p = noise.get_pixel(x, y);
        Rgb([p[0] as u16 * 257, p[1] as u16 * 257, p[2] as u16 * 3])
    });
    rgb16.save(images.join("rgb16.png")).unwrap();
    for name in ["gray16.png", "cmyk.jpg", "palette.png"] {
        std::fs::copy(fixture(name), images.join(name)).unwrap();
    }
    write_noise_image(&images.join("small_50x40.png"), 50, 40, 2);
    write_noise_image(&images.join("wide.jpg"), 2000, 100, 3); // 1024x51 for the network: still large enough
    write_noise_image(&images.join("tiny_20x20.png"), 20, 20, 4);

    let photo = std::fs::read(shared("images/sacre_coeur").join("02928139_3448003521.jpg")).unwrap();
    std::fs::write(images.join("truncated.jpg"), &photo[..photo.len() / 3]).unwrap();
    let garbage: Vec<u8> = (0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    std::fs::write(images.join("corrupt.jpg"), garbage).unwrap();
    std::fs::write(images.join("empty.png"), b"").unwrap();
    std::fs::write(images.join("notes.jpg"), "these are not pixels\n").unwrap();
    std::fs::copy(images.join("wide.jpg"), images.join(std::ffi::OsStr::from_bytes(NON_UTF8_NAME))).unwrap();
    images
}

#[test]
fn each_bad_file_gets_one_line_and_the_batch_goes_on() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = bad_folder(dir.path());
    let db_path = dir.path().join("db.db");
    let out = extract(&db_path, &images, &["--max-image-size", "1024", "--max-keypoints", "128"]);
    let stderr = stderr_of(&out);
    assert!(out.status.success(), "exit 0 when some images were extracted ({}):\n{stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
    for (name, reason) in SKIPPED {
        let lines = lines_with(&stderr, name);
        assert_eq!(lines.len(), 1, "one line for {name}:\n{stderr}");
        assert!(lines[0].contains(reason), "{name}: expected `{reason}` in `{}`", lines[0]);
    }
    let lossy = String::from_utf8_lossy(NON_UTF8_NAME).to_string();
    let lines = lines_with(&stderr, &lossy);
    assert_eq!(lines.len(), 1, "one line for the non-UTF-8 name:\n{stderr}");
    assert!(lines[0].contains("UTF-8"), "{}", lines[0]);
    for name in HANDLED {
        assert!(lines_with(&stderr, name).is_empty(), "{name} should be extracted silently:\n{stderr}");
    }
    assert_eq!(summary_counts(&stderr), (HANDLED.len(), 0, SKIPPED.len() + 1));

    let db = open(&db_path);
    let mut handled: Vec<&str> = HANDLED.to_vec();
    handled.sort();
    assert_eq!(image_names(&db), handled);
    assert_every_image_complete(&db);
    let cmyk = db.image_by_name("cmyk.jpg").unwrap().unwrap();
    let camera = db.camera(cmyk.camera_id).unwrap().unwrap();
    assert_eq!((camera.width, camera.height), (96, 72), "stored size of the CMYK JPEG");
}

#[test]
fn a_folder_of_only_bad_files_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    std::fs::write(images.join("empty.jpg"), b"").unwrap();
    std::fs::write(images.join("text.png"), "no").unwrap();
    let out = extract(&dir.path().join("db.db"), &images, &[]);
    let stderr = stderr_of(&out);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert_eq!(summary_counts(&stderr), (0, 0, 2));
    assert_eq!(lines_with(&stderr, "empty.jpg").len(), 1);
    assert_eq!(lines_with(&stderr, "text.png").len(), 1);

    let empty = dir.path().join("nothing");
    std::fs::create_dir(&empty).unwrap();
    let out = extract(&dir.path().join("db2.db"), &empty, &[]);
    assert_eq!(out.status.code(), Some(3), "no images at all: {}", stderr_of(&out));
}

/// Peak resident memory (VmHWM) of a child process, sampled until it exits.
fn run_with_peak_rss(mut cmd: std::process::Command) -> (Output, u64) {
    let child = cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let status_path = format!("/proc/{}/status", child.id());
    let peak = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let sampler = {
        let peak = peak.clone();
        std::thread::spawn(move || {
            while let Ok(status) = std::fs::read_to_string(&status_path) {
                let Some(line) = status.lines().find(|l| l.starts_with("VmHWM:")) else { break };
                let kb: u64 = line.split_whitespace().nth(1).and_then(|v| v.parse().ok()).unwrap_or(0);
                peak.fetch_max(kb * 1024, std::sync::atomic::Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    let out = child.wait_with_output().unwrap();
    sampler.join().unwrap();
    (out, peak.load(std::sync::atomic::Ordering::Relaxed))
}

/// Very large photos are downscaled to --max-image-size; the memory they
/// take is that of the few being decoded, not of the collection.
#[test]
fn very_large_images_are_resized_with_memory_bounded_by_the_window_not_the_collection() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (6000u32, 4500u32);
    let big = ImageBuffer::from_fn(w, h, |x, y| Rgb([(x ^ y) as u8, (x.wrapping_mul(y) >> 5) as u8, ((x + 3 * y) % 251) as u8]));
    let one = dir.path().join("one");
    let many = dir.path().join("many");
    std::fs::create_dir_all(&one).unwrap();
    std::fs::create_dir_all(&many).unwrap();
    big.save(one.join("big_0.png")).unwrap();
    for i in 0..6 {
        std::fs::copy(one.join("big_0.png"), many.join(format!("big_{i}.png"))).unwrap();
    }
    let args = ["--max-image-size", "256", "--max-keypoints", "64"];
    let (out_one, peak_one) = run_with_peak_rss(extract_cmd(&dir.path().join("one.db"), &one, &args));
    assert!(out_one.status.success(), "{}", stderr_of(&out_one));
    let (out_many, peak_many) = run_with_peak_rss(extract_cmd(&dir.path().join("many.db"), &many, &args));
    assert!(out_many.status.success(), "{}", stderr_of(&out_many));
    assert_eq!(summary_counts(&stderr_of(&out_many)), (6, 0, 0));
    let mb = |b: u64| b as f64 / 1e6;
    eprintln!("peak RSS: 1 image of {w}x{h}: {:.0} MB, 6 images: {:.0} MB", mb(peak_one), mb(peak_many));
    let decoded = (w * h * 3) as u64 * 4; // one image as float RGB
    let window = std::thread::available_parallelism().map_or(1, |n| n.get()).min(4) as u64;
    assert!(
        peak_many <= peak_one + (window - 1) * 3 * decoded,
        "memory grows with the collection: {:.0} MB for 6 images vs {:.0} MB for 1",
        mb(peak_many),
        mb(peak_one)
    );
    let db = open(&dir.path().join("many.db"));
    let camera = db.cameras().unwrap().remove(0);
    assert_eq!((camera.width, camera.height), (w, h), "the camera has the file's size");
    let keypoints = db.keypoints(1).unwrap().unwrap();
    assert!(keypoints.iter().all(|[x, y]| *x <= w as f32 && *y <= h as f32));
    assert!(keypoints.iter().any(|[x, _]| *x > 256.0), "keypoints are in the file's pixels, not the network's");
}

fn assert_one_clear_error(out: &Output, needles: &[&str]) {
    let stderr = stderr_of(out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(stderr.trim().lines().count(), 1, "one line:\n{stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "expected `{needle}` in: {stderr}");
    }
}

#[test]
fn missing_folder_is_one_clear_error_and_creates_no_database() {
    let dir = tempfile::tempdir().unwrap();
    let db_path = dir.path().join("db.db");
    let out = extract(&db_path, &dir.path().join("no_such_folder"), &[]);
    assert_one_clear_error(&out, &["no_such_folder", "does not exist"]);
    assert!(!db_path.exists());
}

#[test]
fn files_that_are_not_colmap_databases_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 1, 96, 80);
    let text = dir.path().join("notes.db");
    std::fs::write(&text, "a text file, long enough to look like something ".repeat(20)).unwrap();
    assert_one_clear_error(&extract(&text, &images, &[]), &["notes.db", "not an SQLite database"]);

    let foreign = dir.path().join("foreign.db");
    rusqlite::Connection::open(&foreign).unwrap().execute_batch("CREATE TABLE photos(id INTEGER);").unwrap();
    assert_one_clear_error(&extract(&foreign, &images, &[]), &["foreign.db", "not a COLMAP database"]);

    assert_one_clear_error(&extract(dir.path(), &images, &[]), &[&dir.path().display().to_string()]);
    let unwritable = Path::new("/proc/rdd-colmap-extract-test.db");
    assert_one_clear_error(&extract(unwritable, &images, &[]), &["rdd-colmap-extract-test.db"]);
}

#[test]
fn a_locked_database_waits_then_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 1, 96, 80);
    let db_path = dir.path().join("db.db");
    extract_ok(&db_path, &images, &[]);
    let holder = rusqlite::Connection::open(&db_path).unwrap();
    holder
        .execute_batch("BEGIN IMMEDIATE; INSERT INTO cameras(model, width, height, params, prior_focal_length) VALUES(0, 1, 1, x'', 0);")
        .unwrap();
    let start = Instant::now();
    let out = extract(&db_path, &images, &["--overwrite"]);
    let waited = start.elapsed();
    assert_one_clear_error(&out, &["locked"]);
    assert!(waited >= Duration::from_secs(9), "fails after the busy timeout, not at once ({waited:?})");
    holder.execute_batch("ROLLBACK").unwrap();
}

#[test]
fn schema_option_applies_to_new_databases_only() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 1, 96, 80);
    let db_path = dir.path().join("db.db");
    extract_ok(&db_path, &images, &[]);
    assert_one_clear_error(&extract(&db_path, &images, &["--schema", "modern"]), &["legacy", "--schema", "new databases only"]);
    extract_ok(&db_path, &images, &["--schema", "legacy"]);
}

#[test]
fn a_missing_weights_file_is_one_clear_error() {
    // Without --weights the built-in model is used (tests/cli_model.rs); a
    // --weights that names no file must say which file.
    let dir = tempfile::tempdir().unwrap();
    let images = noise_folder(dir.path(), 1, 96, 80);
    let missing = dir.path().join("no-such-model.safetensors");
    let out = bin()
        .arg("extract")
        .arg("--database")
        .arg(dir.path().join("db.db"))
        .arg("--image-path")
        .arg(&images)
        .arg("--weights")
        .arg(&missing)
        .output()
        .unwrap();
    assert_one_clear_error(&out, &["no-such-model.safetensors"]);
}
