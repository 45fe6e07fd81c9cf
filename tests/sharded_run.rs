//! Sharded `extract` and `match` merged into one database must be what one
//! unsharded run writes: the same images, cameras, byte-identical features,
//! matches and two-view geometries (N = 1, 3 and more shards than images,
//! three camera sharing modes, float16 descriptors), and COLMAP 3.8's mapper must register every
//! photo of a real set from it. On a real Slurm cluster,
//! `examples/slurm/submit.sh` (job arrays and dependencies) writes the same
//! database. A killed shard, a missing one and two inputs that disagree are
//! clear errors of `merge`.
use crate::support;
use crate::support::requirements;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::support::extract::{bin, shared, write_noise_image};
use rdd_colmap::colmap::{Camera, CameraModel, CameraRef, Database, DescriptorFormat, DescriptorStorage, Descriptors, SchemaGeneration};
use rdd_colmap::demo::mapper::models;
use requirements::Need;

/// `rdd-colmap --threads 2 SUBCOMMAND ARGS` (the built-in model), asserting success.
fn run_ok(args: &[&str], paths: &[&Path]) -> String {
    let out = command(args, paths).output().expect("run rdd-colmap");
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "rdd-colmap {args:?} {paths:?} failed ({}):\n{stderr}", out.status);
    stderr
}

fn command(args: &[&str], paths: &[&Path]) -> Command {
    let mut cmd = bin();
    cmd.args(["--threads", "2"]).args(args).args(paths);
    cmd
}

fn extract(db: &Path, images: &Path, extra: &[&str]) {
    let mut args = vec!["extract", "--quiet", "--database", path_str(db), "--image-path", path_str(images)];
    args.extend_from_slice(extra);
    run_ok(&args, &[]);
}

fn match_pairs(db: &Path, extra: &[&str]) {
    let mut args = vec!["match", "--quiet", "--pairs", "exhaustive", "--database", path_str(db)];
    args.extend_from_slice(extra);
    run_ok(&args, &[]);
}

fn merge(output: &Path, inputs: &[PathBuf]) -> Output {
    let mut cmd = command(&["merge", "--quiet", "--output", path_str(output)], &[]);
    cmd.args(inputs);
    cmd.output().expect("run rdd-colmap merge")
}

fn merge_ok(output: &Path, inputs: &[PathBuf]) {
    let out = merge(output, inputs);
    assert!(out.status.success(), "merge failed:\n{}", String::from_utf8_lossy(&out.stderr));
}

fn path_str(path: &Path) -> &str {
    path.to_str().expect("test paths are UTF-8")
}

/// Every COLMAP table a run writes (a modern database's rigs and frames
/// too), row by row, with plain SQLite.
fn tables(db: &Path) -> Vec<(&'static str, Vec<Vec<rusqlite::types::Value>>)> {
    let conn = rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap();
    let queries = [
        ("cameras", "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras ORDER BY camera_id"),
        ("images", "SELECT image_id, name, camera_id FROM images ORDER BY image_id"),
        ("keypoints", "SELECT image_id, rows, cols, data FROM keypoints ORDER BY image_id"),
        ("descriptors", "SELECT image_id, rows, cols, data FROM descriptors ORDER BY image_id"),
        ("matches", "SELECT pair_id, rows, cols, data FROM matches ORDER BY pair_id"),
        ("two_view_geometries", "SELECT pair_id, rows, cols, data, config, F, E, H, qvec, tvec FROM two_view_geometries ORDER BY pair_id"),
    ];
    let has_rigs = conn.query_row("SELECT COUNT(*) FROM sqlite_master WHERE name = 'frames'", [], |r| r.get::<_, i64>(0)).unwrap() > 0;
    let modern = [
        ("rigs", "SELECT rig_id, ref_sensor_id, ref_sensor_type FROM rigs ORDER BY rig_id"),
        ("frames", "SELECT frame_id, rig_id FROM frames ORDER BY frame_id"),
        ("frame_data", "SELECT frame_id, data_id, sensor_id, sensor_type FROM frame_data ORDER BY frame_id, data_id"),
    ];
    queries
        .into_iter()
        .chain(modern.into_iter().filter(|_| has_rigs))
        .map(|(table, sql)| {
            let mut stmt = conn.prepare(sql).unwrap();
            let width = stmt.column_count();
            let rows = stmt.query_map([], |r| (0..width).map(|i| r.get(i)).collect()).unwrap().collect::<rusqlite::Result<_>>().unwrap();
            (table, rows)
        })
        .collect()
}

fn assert_same_database(whole: &Path, merged: &Path, what: &str) {
    let (expected, got) = (tables(whole), tables(merged));
    assert_eq!(expected.len(), got.len(), "{what}: both schemas alike");
    for ((table, expected), (_, got)) in expected.into_iter().zip(got) {
        assert_eq!(got.len(), expected.len(), "{what}: {table} row count");
        for (i, (e, g)) in expected.iter().zip(&got).enumerate() {
            assert!(e == g, "{what}: {table} row {i} differs from the unsharded run's");
        }
    }
}

/// Extract and match `images` in `n` shards and merge; returns the merged
/// database (in `dir`).
fn sharded_run(dir: &Path, images: &Path, n: u32, extract_args: &[&str]) -> PathBuf {
    let shards: Vec<PathBuf> = (0..n).map(|k| dir.join(format!("extract_{k}.db"))).collect();
    for (k, db) in shards.iter().enumerate() {
        let shard = format!("{k}/{n}");
        extract(db, images, &[extract_args, &["--shard", &shard]].concat());
    }
    let features = dir.join("features.db");
    merge_ok(&features, &shards);
    let mut inputs = vec![features.clone()];
    for k in 0..n {
        let output = dir.join(format!("matches_{k}.db"));
        match_pairs(&features, &["--shard", &format!("{k}/{n}"), "--output", path_str(&output)]);
        inputs.push(output);
    }
    let merged = dir.join("merged.db");
    merge_ok(&merged, &inputs);
    merged
}

fn unsharded_run(dir: &Path, images: &Path, extract_args: &[&str]) -> PathBuf {
    let db = dir.join("whole.db");
    extract(&db, images, extract_args);
    match_pairs(&db, &[]);
    db
}

/// Seven noise photos in two folders and at the top, of two sizes.
fn noise_collection(dir: &Path) -> PathBuf {
    let images = dir.join("images");
    for (i, name) in ["a/1.png", "a/2.png", "a/3.png", "b/4.png", "b/5.png", "c.png", "d.png"].iter().enumerate() {
        let (w, h) = if name.starts_with('b') { (200, 150) } else { (240, 180) };
        write_noise_image(&images.join(name), w, h, i as u64 + 40);
    }
    images
}

#[test]
fn shards_merge_into_what_one_run_writes() {
    let dir = tempfile::tempdir().unwrap();
    let images = noise_collection(dir.path());
    let base = ["--max-keypoints", "300"];
    let runs: [(u32, &[&str]); 6] =
        [(3, &[]), (1, &[]), (12, &[]), (3, &["--single-camera-per-folder"]), (2, &["--camera-per-image"]), (3, &["--schema", "modern"])];
    for (i, (n, options)) in runs.into_iter().enumerate() {
        let run_dir = dir.path().join(format!("run{i}"));
        std::fs::create_dir(&run_dir).unwrap();
        let args: Vec<&str> = base.iter().chain(options).copied().collect();
        let whole = unsharded_run(&run_dir, &images, &args);
        let merged = sharded_run(&run_dir, &images, n, &args);
        assert_same_database(&whole, &merged, &format!("{n} shards, {options:?}"));
    }
}

#[test]
fn one_camera_for_all_shards_as_in_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    for i in 0..5 {
        write_noise_image(&images.join(format!("{i}.png")), 160, 120, i);
    }
    let args = ["--single-camera", "--max-keypoints", "200"];
    let whole = unsharded_run(dir.path(), &images, &args);
    let merged = sharded_run(dir.path(), &images, 3, &args);
    assert_same_database(&whole, &merged, "single camera, 3 shards");
    assert_eq!(support::extract::count(&merged, "cameras"), 1, "every shard's first image made a camera; one run makes one");
}

#[test]
fn sharded_real_set_reconstructs_every_image() {
    if !requirements::met(&[Need::Shared, Need::Colmap]) {
        return;
    }
    // Sceaux: eleven photos of one camera (by EXIF), which the shards must
    // share again; the mapper registers all of them at default options.
    let photos = shared("images/sceaux_castle");
    let count = std::fs::read_dir(&photos).unwrap().count() as u64;
    let dir = tempfile::tempdir().unwrap();
    let whole = unsharded_run(dir.path(), &photos, &[]);
    let merged = sharded_run(dir.path(), &photos, 3, &[]);
    assert_same_database(&whole, &merged, "sceaux_castle, 3 shards");
    let sparse = dir.path().join("sparse");
    std::fs::create_dir(&sparse).unwrap();
    let out = Command::new("colmap")
        .arg("mapper")
        .arg("--database_path")
        .arg(&merged)
        .arg("--image_path")
        .arg(&photos)
        .arg("--output_path")
        .arg(&sparse)
        .output()
        .expect("run colmap mapper");
    assert!(out.status.success(), "colmap mapper failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let registered = models(&sparse).unwrap().iter().map(|m| m.registered).max().unwrap_or(0);
    assert_eq!(registered, count, "colmap mapper registered {registered} of {count} images from the merged database");
}

#[test]
fn slurm_job_arrays_write_what_one_run_writes() {
    if !requirements::met(&[Need::Shared, Need::Slurm]) {
        return;
    }
    let photos = shared("images/sceaux_castle");
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let whole = unsharded_run(dir.path(), &photos, &[]);
    let unsharded_s = started.elapsed().as_secs_f64();
    let work = dir.path().join("slurm");
    let started = Instant::now();
    let out = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/slurm/submit.sh"))
        .arg(&photos)
        .arg(&work)
        .args(["3", "--wait"])
        .env("RDD_COLMAP", env!("CARGO_BIN_EXE_rdd-colmap"))
        .env("CPUS_PER_TASK", "1")
        .output()
        .expect("run examples/slurm/submit.sh");
    let sharded_s = started.elapsed().as_secs_f64();
    let logs: String = std::fs::read_dir(&work)
        .map(|entries| entries.flatten().filter(|e| e.path().extension().is_some_and(|x| x == "log")).map(|e| e.path()).collect::<Vec<_>>())
        .unwrap_or_default()
        .iter()
        .map(|p| format!("{}:\n{}\n", p.display(), std::fs::read_to_string(p).unwrap_or_default()))
        .collect();
    assert!(
        out.status.success(),
        "submit.sh failed:\n{}{}\n{logs}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_database(&whole, &work.join("database.db"), "Slurm, 3 shards");
    // Straight to stderr, past the harness's capture: CI's log shows it.
    let _ = writeln!(
        std::io::stderr().lock(),
        "sceaux_castle: 3 Slurm shards of one CPU each {sharded_s:.1} s wall, one unsharded run on 2 threads {unsharded_s:.1} s"
    );
}

/// Whether the extract shard record of `db` is there and unfinished.
fn shard_running(db: &Path) -> bool {
    let Ok(conn) = rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY) else { return false };
    conn.query_row("SELECT finished FROM rdd_shards WHERE role = 'extract'", [], |r| r.get::<_, bool>(0)).is_ok_and(|finished| !finished)
}

#[test]
fn killed_or_missing_shard_is_an_error_until_it_is_run() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    for i in 0..12 {
        write_noise_image(&images.join(format!("{i:02}.png")), 480, 360, i);
    }
    let shards: Vec<PathBuf> = (0..3).map(|k| dir.path().join(format!("extract_{k}.db"))).collect();
    let args = |k: usize| {
        ["extract", "--quiet", "--database", path_str(&shards[k]), "--image-path", path_str(&images), "--shard"]
            .map(String::from)
            .into_iter()
            .chain([format!("{k}/3")])
            .collect::<Vec<_>>()
    };
    for k in [0, 2] {
        run_ok(&args(k).iter().map(String::as_str).collect::<Vec<_>>(), &[]);
    }
    let merged = dir.path().join("merged.db");
    let out = merge(&merged, &shards[..1].iter().chain(&shards[2..]).cloned().collect::<Vec<_>>());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("extract shard(s) 1/3") && stderr.contains("missing"), "{stderr}");
    assert!(!merged.exists(), "a failed merge leaves no output");

    // Shard 1 killed once its run has started.
    let mut child =
        command(&args(1).iter().map(String::as_str).collect::<Vec<_>>(), &[]).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while !shard_running(&shards[1]) {
        assert!(child.try_wait().unwrap().is_none(), "the shard finished before it could be killed");
        assert!(Instant::now() < deadline, "the shard never started");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let out = merge(&merged, &shards);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains(path_str(&shards[1])) && stderr.contains("did not finish"), "{stderr}");

    // Its rerun alone completes it, and the merge is the unsharded run.
    run_ok(&args(1).iter().map(String::as_str).collect::<Vec<_>>(), &[]);
    merge_ok(&merged, &shards);
    let whole = dir.path().join("whole.db");
    extract(&whole, &images, &[]);
    assert_same_database(&whole, &merged, "after the rerun of the killed shard");
}

#[test]
fn one_name_with_two_sets_of_features_is_a_conflict() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    write_noise_image(&images.join("x.png"), 160, 120, 1);
    let (small, large) = (dir.path().join("small.db"), dir.path().join("large.db"));
    extract(&small, &images, &["--max-keypoints", "50"]);
    extract(&large, &images, &["--max-keypoints", "100"]);
    let out = merge(&dir.path().join("out.db"), &[small.clone(), large.clone()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    for needle in ["image x.png has different features", path_str(&small), path_str(&large)] {
        assert!(stderr.contains(needle), "`{needle}` not in: {stderr}");
    }
    // The same features twice are one image.
    merge_ok(&dir.path().join("out.db"), &[small.clone(), small]);
    assert_eq!(support::extract::count(&dir.path().join("out.db"), "images"), 1);
}

/// A database of two images whose 128-d descriptors (stored as `storage`)
/// match one to one, in reverse order.
fn mirrored_pair(path: &Path, names: [&str; 2], storage: DescriptorStorage) {
    let db = Database::open(path, SchemaGeneration::Legacy).unwrap();
    let (n, dim) = (64, 128);
    let rows: Vec<Vec<f32>> =
        (0..n).map(|i| (0..dim).map(|j| if j == i { 0.9 } else { ((i * 7 + j * 3) % 11) as f32 / 100.0 }).collect()).collect();
    let camera = Camera::with_focal_length(CameraModel::SimpleRadial, 300.0, 320, 240);
    let points: Vec<[f32; 2]> = (0..n).map(|i| [5.0 + 4.0 * i as f32, 7.0 + 3.0 * i as f32]).collect();
    for (k, name) in names.iter().enumerate() {
        let ordered: Vec<f32> = if k == 0 { rows.concat() } else { rows.iter().rev().flatten().copied().collect() };
        let descriptors = Descriptors::new(dim, ordered).unwrap().stored_as(storage).unwrap();
        db.add_image_with_features(name, CameraRef::New(&camera), &points, &descriptors, "synthetic").unwrap();
    }
}

#[test]
fn half_precision_merges_as_stored_matches_and_never_mixes() {
    let dir = tempfile::tempdir().unwrap();
    let (half_a, half_b, full) = (dir.path().join("half_a.db"), dir.path().join("half_b.db"), dir.path().join("full.db"));
    mirrored_pair(&half_a, ["a1.png", "a2.png"], DescriptorStorage::Float16);
    mirrored_pair(&half_b, ["b1.png", "b2.png"], DescriptorStorage::Float16);
    mirrored_pair(&full, ["c1.png", "c2.png"], DescriptorStorage::Float32);
    let merged = dir.path().join("merged.db");
    merge_ok(&merged, &[half_a.clone(), half_b]);
    let db = Database::open_read_only(&merged).unwrap();
    assert_eq!(db.descriptor_formats().unwrap(), [DescriptorFormat::Float16 { dim: 128 }]);
    let (source, merged_rows) = (tables(&half_a), tables(&merged));
    assert_eq!(source[3].1[..], merged_rows[3].1[..2], "descriptor rows copied as stored");
    match_pairs(&merged, &["--no-verify"]);
    let a = db.image_by_name("a1.png").unwrap().unwrap().image_id;
    let matches = db.matches(a, db.image_by_name("a2.png").unwrap().unwrap().image_id).unwrap().unwrap();
    assert_eq!(matches, (0..64).map(|i| [i, 63 - i]).collect::<Vec<_>>(), "float16 descriptors match one to one");

    let out = merge(&dir.path().join("mixed.db"), &[half_a, full]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("one database holds one kind"), "{stderr}");
    // The built-in model's 64-d descriptors cannot be float16: COLMAP would take the rows for SIFT.
    let images = dir.path().join("images");
    write_noise_image(&images.join("x.png"), 96, 64, 3);
    let out =
        command(&["extract", "--descriptor-dtype", "f16", "--database"], &[&dir.path().join("x.db"), Path::new("--image-path"), &images])
            .output()
            .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(1) && stderr.contains("--descriptor-dtype") && stderr.contains("128 bytes a row"), "{stderr}");
}

/// `--shard auto` outside a scheduler's job, and a Slurm array that
/// disagrees with `auto/N`: one line under the flag's spelling, nothing
/// written.
#[test]
fn shard_auto_outside_a_scheduler_names_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.db");
    let scheduler =
        ["SLURM_ARRAY_TASK_ID", "SLURM_ARRAY_TASK_MIN", "SLURM_ARRAY_TASK_STEP", "SLURM_ARRAY_TASK_COUNT", "JOB_COMPLETION_INDEX"];
    type SchedulerVars = &'static [(&'static str, &'static str)];
    let cases: [(&str, SchedulerVars, &str); 2] = [
        ("auto", &[], "--shard auto: neither SLURM_ARRAY_TASK_ID"),
        (
            "auto/4",
            &[("SLURM_ARRAY_TASK_ID", "1"), ("SLURM_ARRAY_TASK_COUNT", "3")],
            "--shard auto/4: auto/4 but the Slurm array has 3 tasks",
        ),
    ];
    let output = dir.path().join("shard.db");
    for (subcommand, extra) in [("extract", vec!["--image-path", path_str(dir.path())]), ("match", vec!["--output", path_str(&output)])] {
        for (spec, vars, expected) in cases {
            let mut cmd = command(&[subcommand, "--database", path_str(&db), "--shard", spec], &[]);
            cmd.args(&extra);
            scheduler.iter().for_each(|name| {
                cmd.env_remove(name);
            });
            let out = cmd.envs(vars.iter().copied()).output().expect("run rdd-colmap");
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{subcommand} --shard {spec}: {stderr}");
            assert!(stderr.contains(expected), "{subcommand} --shard {spec}: `{expected}` not in:\n{stderr}");
        }
    }
    assert!(!db.exists() && !output.exists(), "a shard that cannot be resolved writes nothing");
}
