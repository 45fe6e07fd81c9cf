//! The round trip a COLMAP user makes, over the real clients: a new legacy
//! or modern database taken through `extract`, `extract` again (a resume:
//! nothing redone), adding images, `match`, `match` again (nothing redone)
//! and `match --overwrite`, with pycolmap 4.2.1 opening the database between
//! every two steps (as COLMAP 4's GUI and tools do, which migrates a legacy
//! database to the modern schema) or never. It ends in COLMAP 3.8's `colmap
//! mapper` (on the legacy database nothing migrated) and pycolmap's
//! `incremental_mapping` (on all four), each registering every image of
//! `../shared/images/strecha/fountain-P11` (the built-in model registers
//! sacre_coeur's ten photos of ten cameras only in some of COLMAP 3.8's
//! mapper runs, which would make this test a coin toss).
use crate::support::requirements;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::matching::{colmap_3_8_largest_model, pycolmap_json};
use rdd_colmap::colmap::{Database, SchemaGeneration};
use requirements::Need;

/// Images extracted first; the rest are added later.
const FIRST: usize = 7;

fn fountain() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/images/strecha/fountain-P11/images");
    let mut images: Vec<PathBuf> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    images.sort();
    assert_eq!(images.len(), 11, "the eleven fountain-P11 images");
    images
}

fn rdd_colmap(args: &[&str], db: &Path) {
    let out = Command::new(env!("CARGO_BIN_EXE_rdd-colmap")).args(args).arg("--database").arg(db).output().unwrap();
    assert!(out.status.success(), "rdd-colmap {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
}

/// `extract` at its defaults; `schema` for a new database.
fn extract(db: &Path, images: &Path, schema: Option<SchemaGeneration>) {
    let mut args = vec!["extract", "--quiet", "--image-path", images.to_str().unwrap()];
    match schema {
        Some(SchemaGeneration::Legacy) => args.extend(["--schema", "legacy"]),
        Some(SchemaGeneration::Modern) => args.extend(["--schema", "modern"]),
        None => {}
    }
    rdd_colmap(&args, db);
}

/// What pycolmap does to a database it opens (the migration, for a legacy one).
fn pycolmap_opens(db: &Path) {
    pycolmap_json("import sys, pycolmap\npycolmap.Database.open(sys.argv[1]).close()\nprint('null')", &[db]);
}

/// Image name to (id, keypoints, first keypoint) of every image with features.
fn features(db: &Path) -> BTreeMap<String, (u32, usize, [f32; 2])> {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    db.images()
        .unwrap()
        .into_iter()
        .filter_map(|image| {
            let keypoints = db.keypoints(image.image_id).unwrap()?;
            Some((image.name, (image.image_id, keypoints.len(), keypoints[0])))
        })
        .collect()
}

/// Pair to (matches, inliers, configuration) of every verified pair.
fn pairs(db: &Path) -> BTreeMap<(u32, u32), (usize, usize, String)> {
    let db = Database::open(db, SchemaGeneration::Legacy).unwrap();
    db.verified_pairs()
        .unwrap()
        .into_iter()
        .map(|(a, b)| {
            let matches = db.matches(a, b).unwrap().map_or(0, |m| m.len());
            let g = db.two_view_geometry(a, b).unwrap().unwrap();
            ((a, b), (matches, g.inlier_matches.len(), format!("{:?}", g.config)))
        })
        .collect()
}

const PYCOLMAP_MAPPING: &str = r#"
import json, sys
import pycolmap
models = pycolmap.incremental_mapping(sys.argv[1], sys.argv[2], sys.argv[3])
print(json.dumps(max([r.num_reg_images() for r in models.values()], default=0)))
"#;

fn round_trip(schema: SchemaGeneration, migrate: bool) {
    if !requirements::met(&[Need::Shared, Need::Pycolmap, Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (images, db) = (dir.path().join("images"), dir.path().join("db.db"));
    std::fs::create_dir_all(&images).unwrap();
    let all = fountain();
    let add = |files: &[PathBuf]| {
        for f in files {
            std::fs::copy(f, images.join(f.file_name().unwrap())).unwrap();
        }
    };
    let between = || {
        if migrate {
            pycolmap_opens(&db);
        }
    };
    add(&all[..FIRST]);
    extract(&db, &images, Some(schema));
    let first = features(&db);
    assert_eq!(first.len(), FIRST);
    between();

    extract(&db, &images, None);
    assert_eq!(features(&db), first, "extract again redoes nothing");
    between();

    add(&all[FIRST..]);
    extract(&db, &images, None);
    let grown = features(&db);
    assert_eq!(grown.len(), all.len(), "the added images are extracted");
    assert!(first.iter().all(|(name, f)| grown[name] == *f), "the first images keep their ids and features");
    between();

    rdd_colmap(&["match", "--quiet"], &db);
    let matched = pairs(&db);
    assert_eq!(matched.len(), all.len() * (all.len() - 1) / 2, "every pair verified (or found degenerate)");
    between();

    rdd_colmap(&["match", "--quiet"], &db);
    assert_eq!(pairs(&db), matched, "match again redoes nothing");
    between();

    rdd_colmap(&["match", "--quiet", "--overwrite"], &db);
    let rematched = pairs(&db);
    assert_eq!(rematched.keys().collect::<Vec<_>>(), matched.keys().collect::<Vec<_>>(), "--overwrite redoes every pair");
    between();

    let expected_schema = if migrate { SchemaGeneration::Modern } else { schema };
    assert_eq!(Database::open(&db, SchemaGeneration::Legacy).unwrap().schema(), expected_schema);
    if expected_schema == SchemaGeneration::Legacy {
        assert_eq!(colmap_3_8_largest_model(&db, &images, dir.path()).0, all.len(), "COLMAP 3.8's mapper registers every image");
    }
    let sparse = dir.path().join("pycolmap");
    std::fs::create_dir_all(&sparse).unwrap();
    // pycolmap's mapper opens (and so migrates) the database: it runs last.
    let registered = pycolmap_json(PYCOLMAP_MAPPING, &[&db, &images, &sparse]);
    assert_eq!(registered.as_u64(), Some(all.len() as u64), "pycolmap's incremental_mapping registers every image");
}

#[test]
fn a_legacy_database_round_trips() {
    round_trip(SchemaGeneration::Legacy, false);
}

#[test]
fn a_legacy_database_round_trips_with_pycolmap_migrating_it_between_steps() {
    round_trip(SchemaGeneration::Legacy, true);
}

#[test]
fn a_modern_database_round_trips() {
    round_trip(SchemaGeneration::Modern, false);
}

#[test]
fn a_modern_database_round_trips_with_pycolmap_opening_it_between_steps() {
    round_trip(SchemaGeneration::Modern, true);
}
