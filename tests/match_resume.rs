//! Interruption and rewriting: a `kill -9` mid-run leaves a sound database
//! in which every pair present has both its matches and its geometry, and
//! the next run completes the rest; `--overwrite` redoes pairs;
//! `--no-verify` writes matches only.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::support::matching::*;
use rdd_colmap::colmap::{Database, SchemaGeneration};
use rdd_colmap::synthetic::MultiViewSpec;

/// Rows of `table`, read without taking the write lock.
fn count_rows(db: &Path, table: &str) -> usize {
    let conn = rusqlite::Connection::open_with_flags(db, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap();
    conn.busy_timeout(Duration::from_secs(10)).unwrap();
    conn.query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get::<_, i64>(0)).unwrap() as usize
}

fn small_scene(seed: u64) -> MultiViewSpec {
    MultiViewSpec { num_cameras: 8, num_points: 600, seed, ..Default::default() }
}

/// (pair, matches, config, inliers) of every pair, for comparing runs.
fn pair_table(db: &Path) -> Vec<((u32, u32), usize, i64, usize)> {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    db.matched_pairs()
        .unwrap()
        .into_iter()
        .map(|(a, b)| {
            let matches = db.matches(a, b).unwrap().unwrap().len();
            let g = db.two_view_geometry(a, b).unwrap();
            let (config, inliers) = g.map_or((-1, 0), |g| (i64::from(g.config.code()), g.inlier_matches.len()));
            ((a, b), matches, config, inliers)
        })
        .collect()
}

#[test]
fn a_killed_run_leaves_whole_pairs_and_the_next_run_completes_it() {
    let dir = tempfile::tempdir().unwrap();
    let spec = MultiViewSpec { num_cameras: 24, num_points: 2500, seed: 5, ..Default::default() };
    let (db, _) = synthetic_database(dir.path(), "kill.db", SchemaGeneration::Legacy, &spec);
    let total = 24 * 23 / 2;
    let mut child = match_command(&db, &["--pairs", "exhaustive", "--quiet", "--threads", "1"]).spawn().unwrap();
    let start = Instant::now();
    while count_rows(&db, "two_view_geometries") < 20 {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it could be interrupted");
        assert!(start.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();

    let interrupted = Database::open(&db, SchemaGeneration::Legacy).unwrap();
    interrupted.check_integrity().unwrap();
    let (matched, verified) = (interrupted.matched_pairs().unwrap(), interrupted.verified_pairs().unwrap());
    drop(interrupted);
    assert_eq!(matched, verified, "every pair present has both its matches and its geometry");
    let done = matched.len();
    assert!(done >= 20 && done < total, "{done} of {total} pairs written before the kill");

    let summary = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_eq!(summary_count(&summary, "already in the database"), done, "{summary}");
    assert_eq!(summary_count(&summary, "matched"), total - done, "{summary}");
    assert_eq!(count_rows(&db, "matches"), total);
    assert_eq!(count_rows(&db, "two_view_geometries"), total);
    eprintln!("killed after {done} of {total} pairs; the rerun matched {}", total - done);
}

#[test]
fn a_complete_database_is_left_alone_and_overwrite_redoes_every_pair() {
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = synthetic_database(dir.path(), "overwrite.db", SchemaGeneration::Modern, &small_scene(6));
    let first = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_eq!(summary_count(&first, "matched"), 28, "{first}");
    let before = pair_table(&db);

    let again = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_eq!(summary_count(&again, "already in the database"), 28, "{again}");
    assert_eq!(summary_count(&again, "matched"), 0, "{again}");

    let redone = run_match_ok(&db, &["--pairs", "exhaustive", "--overwrite"]);
    assert_eq!(summary_count(&redone, "already in the database"), 0, "{redone}");
    assert_eq!(summary_count(&redone, "matched"), 28, "{redone}");
    assert_eq!(pair_table(&db), before, "matching and seeded verification are deterministic");
    assert_eq!(summary_count(&redone, "(images loaded"), 8, "a cache that holds them all reads each image once: {redone}");

    // A cache of 1 MiB holds about two of these images: it reloads, with the same results.
    let tight = run_match_ok(&db, &["--pairs", "exhaustive", "--overwrite", "--cache-mb", "1"]);
    assert!(summary_count(&tight, "(images loaded") > 8, "{tight}");
    assert_eq!(pair_table(&db), before, "a small cache changes nothing but the reads");

    // A hotter softmax (lower inverse temperature), overwriting: flatter probabilities, so the 0.01
    // threshold keeps fewer matches in every pair.
    run_match_ok(&db, &["--pairs", "exhaustive", "--overwrite", "--inv-temperature", "4"]);
    let strict = pair_table(&db);
    assert_eq!(strict.len(), 28);
    for (old, new) in before.iter().zip(&strict) {
        assert_eq!(old.0, new.0);
        assert!(new.1 < old.1, "pair {:?}: {} matches at inverse temperature 4, {} at 20", new.0, new.1, old.1);
    }
}

#[test]
fn no_verify_writes_matches_only_and_verification_follows_later() {
    let dir = tempfile::tempdir().unwrap();
    let (db, _) = synthetic_database(dir.path(), "noverify.db", SchemaGeneration::Legacy, &small_scene(7));
    let summary = run_match_ok(&db, &["--pairs", "exhaustive", "--no-verify"]);
    assert!(summary.contains("not verified"), "{summary}");
    assert_eq!(count_rows(&db, "matches"), 28);
    assert_eq!(count_rows(&db, "two_view_geometries"), 0);
    let matches_only = pair_table(&db);
    assert!(matches_only.iter().all(|p| p.1 > 300 && p.2 == -1));

    // Pairs without a geometry are not done for a verifying run.
    let verified = run_match_ok(&db, &["--pairs", "exhaustive"]);
    assert_eq!(summary_count(&verified, "matched"), 28, "{verified}");
    assert_eq!(count_rows(&db, "two_view_geometries"), 28);
    let with_geometry = pair_table(&db);
    for (a, b) in matches_only.iter().zip(&with_geometry) {
        assert_eq!((a.0, a.1), (b.0, b.1), "the same matches");
        assert_eq!(b.2, 2, "CALIBRATED");
    }

    // Rewriting matches without verification drops the geometries they would contradict.
    run_match_ok(&db, &["--pairs", "exhaustive", "--no-verify", "--overwrite"]);
    assert_eq!(count_rows(&db, "matches"), 28);
    assert_eq!(count_rows(&db, "two_view_geometries"), 0);
}
