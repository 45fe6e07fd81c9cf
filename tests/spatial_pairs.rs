//! GPS position priors and `match --pairs spatial` against the real COLMAPs:
//! photos carrying GPS EXIF that we write (crops of the real photos in
//! `fixtures/training-photos`, seeded positions a few metres to a few tens
//! of metres apart), extracted by us and by COLMAP 3.8's
//! `feature_extractor` / pycolmap 4.2.1's `extract_features`; the priors
//! must be COLMAP's to the bit (3.8) or to the rounding of one 32-bit float
//! (4.x), and our spatial pairs COLMAP 3.8's `spatial_matcher`'s and
//! pycolmap's `SpatialPairGenerator`'s.
use crate::support::requirements;

use std::collections::{BTreeSet, HashMap};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::extract::{bin, open};
use exif::experimental::Writer;
use exif::{Field, In, Rational, Tag, Value};
use image::ImageFormat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rdd_colmap::colmap::{Database, SchemaGeneration};
use requirements::Need;

/// Where the synthetic walk starts (degrees).
const ORIGIN: (f64, f64) = (48.8530, 2.3499);
const IMAGES: usize = 18;
/// This image carries no GPS.
const WITHOUT_GPS: usize = 7;

/// A GPS tag set as written: latitude and longitude in degrees (negative =
/// south / west), altitude in metres (negative = below sea level).
#[derive(Clone, Copy)]
struct Gps {
    latitude: f64,
    longitude: f64,
    altitude: f64,
}

/// Degrees, minutes and seconds as EXIF rationals, seconds to 1e-4.
fn dms(angle: f64) -> Vec<Rational> {
    let angle = angle.abs();
    let degrees = angle.trunc();
    let minutes = ((angle - degrees) * 60.0).trunc();
    let seconds = ((angle - degrees) * 60.0 - minutes) * 60.0;
    vec![
        Rational { num: degrees as u32, denom: 1 },
        Rational { num: minutes as u32, denom: 1 },
        Rational { num: (seconds * 1e4).round() as u32, denom: 10000 },
    ]
}

/// The EXIF block (TIFF bytes) with the GPS tags of `gps`.
fn gps_exif(gps: Gps) -> Vec<u8> {
    let ascii = |s: &str| Value::Ascii(vec![s.as_bytes().to_vec()]);
    let field = |tag, value| Field { tag, ifd_num: In::PRIMARY, value };
    let fields = [
        field(Tag::GPSLatitudeRef, ascii(if gps.latitude < 0.0 { "S" } else { "N" })),
        field(Tag::GPSLatitude, Value::Rational(dms(gps.latitude))),
        field(Tag::GPSLongitudeRef, ascii(if gps.longitude < 0.0 { "W" } else { "E" })),
        field(Tag::GPSLongitude, Value::Rational(dms(gps.longitude))),
        field(Tag::GPSAltitudeRef, Value::Byte(vec![u8::from(gps.altitude < 0.0)])),
        field(Tag::GPSAltitude, Value::Rational(vec![Rational { num: (gps.altitude.abs() * 100.0).round() as u32, denom: 100 }])),
    ];
    let mut writer = Writer::new();
    for f in &fields {
        writer.push_field(f);
    }
    let mut tiff = Cursor::new(Vec::new());
    writer.write(&mut tiff, false).unwrap();
    tiff.into_inner()
}

/// A JPEG with `exif` in an APP1 segment right after its start marker.
fn with_exif(jpeg: &[u8], exif: &[u8]) -> Vec<u8> {
    let length = u16::try_from(2 + 6 + exif.len()).unwrap();
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&length.to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(exif);
    out.extend_from_slice(&jpeg[2..]);
    out
}

/// `IMAGES` JPEG crops of the fixture photos in `dir`, each with the GPS
/// of a seeded walk (steps of 3-30 m, one altitude below sea level), but
/// image [`WITHOUT_GPS`] if `one_without_gps`.
fn photos(dir: &Path, one_without_gps: bool) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/training-photos");
    let mut sources: Vec<PathBuf> = std::fs::read_dir(&fixtures)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "jpg"))
        .collect();
    sources.sort();
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    let (mut north, mut east) = (0.0f64, 0.0f64);
    for i in 0..IMAGES {
        let photo = image::open(&sources[i % sources.len()]).unwrap().to_rgb8();
        let (w, h) = (photo.width().min(320), photo.height().min(240));
        let (x, y) = (rng.random_range(0..=photo.width() - w), rng.random_range(0..=photo.height() - h));
        let crop = image::imageops::crop_imm(&photo, x, y, w, h).to_image();
        let mut jpeg = Cursor::new(Vec::new());
        crop.write_to(&mut jpeg, ImageFormat::Jpeg).unwrap();
        north += rng.random_range(-30.0..30.0);
        east += rng.random_range(3.0..20.0);
        let gps = Gps {
            latitude: ORIGIN.0 + north / 111_200.0,
            longitude: ORIGIN.1 + east / (111_200.0 * ORIGIN.0.to_radians().cos()),
            altitude: if i == 3 { -4.25 } else { rng.random_range(20.0..60.0) },
        };
        let bytes = if one_without_gps && i == WITHOUT_GPS { jpeg.into_inner() } else { with_exif(&jpeg.into_inner(), &gps_exif(gps)) };
        std::fs::write(images.join(format!("photo_{i:02}.jpg")), bytes).unwrap();
    }
    images
}

fn run(command: &mut Command) {
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "{command:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn extract(db: &Path, images: &Path, schema: &str) {
    run(bin().arg("extract").arg("--database").arg(db).arg("--image-path").arg(images).args(["--schema", schema, "--quiet"]));
}

/// Priors by image name, as [`Database::position_priors`] reads them.
fn priors(path: &Path) -> HashMap<String, [f64; 3]> {
    let db = open(path);
    let names: HashMap<_, _> = db.images().unwrap().into_iter().map(|i| (i.image_id, i.name)).collect();
    db.position_priors().unwrap().into_iter().map(|(id, p)| (names[&id].clone(), p.position)).collect()
}

/// The pairs of `path`'s matches table, by image names.
fn matched_pairs(path: &Path) -> BTreeSet<(String, String)> {
    let db = open(path);
    let names: HashMap<_, _> = db.images().unwrap().into_iter().map(|i| (i.image_id, i.name)).collect();
    db.matched_pairs().unwrap().into_iter().map(|(a, b)| ordered(&names[&a], &names[&b])).collect()
}

fn ordered(a: &str, b: &str) -> (String, String) {
    if a < b {
        (a.to_string(), b.to_string())
    } else {
        (b.to_string(), a.to_string())
    }
}

/// `rdd-colmap match --pairs spatial` with COLMAP's option spellings.
fn our_spatial_pairs(db: &Path, options: &[(&str, &str)]) -> BTreeSet<(String, String)> {
    clear_matches(db);
    let mut cmd = bin();
    cmd.arg("match").arg("--database").arg(db).args(["--pairs", "spatial", "--no-verify", "--quiet"]);
    for (name, value) in options {
        cmd.arg(format!("--SpatialMatching.{name}")).arg(value);
    }
    run(&mut cmd);
    matched_pairs(db)
}

fn assert_close(ours: &HashMap<String, [f64; 3]>, theirs: &HashMap<String, [f64; 3]>, tolerance: [f64; 3], who: &str) {
    assert_eq!(ours.keys().collect::<BTreeSet<_>>(), theirs.keys().collect::<BTreeSet<_>>(), "{who}: images with a prior");
    for (name, p) in ours {
        let q = theirs[name];
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() <= tolerance[k], "{who}, {name}: ours {p:?}, theirs {q:?}");
        }
    }
}

#[test]
fn gps_priors_and_spatial_pairs_are_colmap_3_8s() {
    if !requirements::met(&[Need::Colmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = photos(dir.path(), false);
    let (sift, ours) = (dir.path().join("sift.db"), dir.path().join("ours.db"));
    run(Command::new("colmap").arg("feature_extractor").arg("--database_path").arg(&sift).arg("--image_path").arg(&images).args([
        "--SiftExtraction.use_gpu",
        "0",
        "--SiftExtraction.num_threads",
        "2",
        "--SiftExtraction.max_num_features",
        "256",
    ]));
    extract(&ours, &images, "legacy");
    // COLMAP 3.8 prints the seconds with two decimals and reads them back: the same arithmetic, to the bit.
    assert_close(&priors(&ours), &priors(&sift), [0.0; 3], "COLMAP 3.8");

    // The neighbour count binds, then the distance does.
    for options in [[("max_num_neighbors", "4"), ("max_distance", "1000")], [("max_num_neighbors", "50"), ("max_distance", "40")]] {
        let mut cmd = Command::new("colmap");
        cmd.arg("spatial_matcher").arg("--database_path").arg(&sift).args(["--SiftMatching.use_gpu", "0"]);
        for (name, value) in options {
            cmd.arg(format!("--SpatialMatching.{name}")).arg(value);
        }
        clear_matches(&sift);
        run(&mut cmd);
        let theirs = matched_pairs(&sift);
        let ours = our_spatial_pairs(&ours, &options);
        assert!(theirs.len() > IMAGES, "{options:?}: COLMAP paired {} pairs", theirs.len());
        assert_eq!(ours, theirs, "{options:?}");
    }
}

/// Empty the matches of a COLMAP database, so that its next matcher run pairs anew.
fn clear_matches(path: &Path) {
    let conn = rusqlite::Connection::open(path).unwrap();
    conn.execute_batch("DELETE FROM matches; DELETE FROM two_view_geometries;").unwrap();
}

const PYCOLMAP: &str = r#"
import sys, json, struct, pycolmap
command, path = sys.argv[1], sys.argv[2]
if command == "extract":
    options = pycolmap.FeatureExtractionOptions()
    options.use_gpu = False
    options.num_threads = 2
    options.sift.max_num_features = 256
    pycolmap.extract_features(path, sys.argv[3], extraction_options=options, device=pycolmap.Device.cpu)
elif command == "priors":
    db = pycolmap.Database.open(path)
    names = {image.image_id: image.name for image in db.read_all_images()}
    bits = lambda v: struct.unpack("<q", struct.pack("<d", v))[0]
    print(json.dumps({names[p.corr_data_id.id]: [[bits(v) for v in p.position], str(p.coordinate_system), p.corr_data_id.sensor_id.id]
                      for p in db.read_all_pose_priors()}))
else:
    db = pycolmap.Database.open(path)
    options = pycolmap.SpatialPairingOptions()
    for name, value in json.loads(sys.argv[3]).items():
        setattr(options, name, type(getattr(options, name))(value))
    names = {image.image_id: image.name for image in db.read_all_images()}
    print(json.dumps(sorted(sorted([names[a], names[b]]) for a, b in pycolmap.SpatialPairGenerator(options, db).all_pairs())))
"#;

fn pycolmap(args: &[&str]) -> serde_json::Value {
    let out = Command::new(requirements::pycolmap_python()).arg("-c").arg(PYCOLMAP).args(args).output().unwrap();
    assert!(out.status.success(), "pycolmap {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
}

/// Priors as pycolmap reads them (so our rows are readable by COLMAP 4), with their camera ids.
fn pycolmap_priors(path: &Path) -> (HashMap<String, [f64; 3]>, HashMap<String, i64>) {
    let value = pycolmap(&["priors", path.to_str().unwrap()]);
    let mut positions = HashMap::new();
    let mut cameras = HashMap::new();
    for (name, row) in value.as_object().unwrap() {
        assert_eq!(row[1].as_str().unwrap(), "PosePriorCoordinateSystem.WGS84", "{name}");
        // The doubles' bits: JSON's decimal text need not come back to the same double.
        let p: Vec<f64> = row[0].as_array().unwrap().iter().map(|v| f64::from_bits(v.as_i64().unwrap() as u64)).collect();
        positions.insert(name.clone(), [p[0], p[1], p[2]]);
        cameras.insert(name.clone(), row[2].as_i64().unwrap());
    }
    (positions, cameras)
}

#[test]
fn gps_priors_and_spatial_pairs_are_pycolmap_4_2_1s() {
    if !requirements::met(&[Need::Pycolmap]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = photos(dir.path(), true);
    let (sift, ours) = (dir.path().join("sift.db"), dir.path().join("ours.db"));
    pycolmap(&["extract", sift.to_str().unwrap(), images.to_str().unwrap()]);
    extract(&ours, &images, "modern");
    let without_gps = format!("photo_{WITHOUT_GPS:02}.jpg");
    let (their_priors, their_cameras) = pycolmap_priors(&sift);
    assert_eq!(their_priors.len(), IMAGES - 1, "every image with GPS has a prior, the one without none");
    let (our_priors, our_cameras) = pycolmap_priors(&ours);
    // Both read 32-bit parts; OpenImageIO may round a rational to float by
    // another path than ours, one float step of a seconds value below 60
    // (3.8e-6 s, 1.1e-9 degrees) or of an altitude below 64 m (3.8e-6 m).
    assert_close(&our_priors, &their_priors, [2e-9, 2e-9, 4e-6], "pycolmap 4.2.1");
    assert_eq!(our_priors, priors(&ours), "our reader reads what pycolmap reads");
    let db = open(&ours);
    for image in db.images().unwrap() {
        if let Some(camera) = our_cameras.get(&image.name) {
            assert_eq!(*camera, image.camera_id as i64, "{}: the prior's sensor is the image's camera", image.name);
        }
    }
    assert_eq!(our_cameras.len(), their_cameras.len());
    drop(db);

    for options in [
        vec![("max_num_neighbors", "4"), ("max_distance", "1000")],
        vec![("max_num_neighbors", "50"), ("max_distance", "40")],
        vec![("max_num_neighbors", "6"), ("max_distance", "5"), ("min_num_neighbors", "2")],
    ] {
        let json = serde_json::to_string(&options.iter().cloned().collect::<HashMap<_, _>>()).unwrap();
        let theirs: BTreeSet<(String, String)> =
            serde_json::from_value::<Vec<(String, String)>>(pycolmap(&["pairs", ours.to_str().unwrap(), &json]))
                .unwrap()
                .into_iter()
                .collect();
        let ours = our_spatial_pairs(&ours, &options);
        assert!(theirs.len() > IMAGES, "{options:?}: pycolmap paired {} pairs", theirs.len());
        assert_eq!(ours, theirs, "{options:?}");
        assert!(ours.iter().all(|(a, b)| ![a, b].contains(&&without_gps)), "the image without GPS takes no part");
        assert!(ours.iter().all(|(a, b)| ![a, b].contains(&&without_gps)), "the image without GPS takes no part");
    }
}

#[test]
fn priors_survive_a_merge_and_images_without_gps_have_none() {
    let dir = tempfile::tempdir().unwrap();
    let images = photos(dir.path(), true);
    let whole = dir.path().join("whole.db");
    extract(&whole, &images, "legacy");
    let expected = priors(&whole);
    assert_eq!(expected.len(), IMAGES - 1);
    assert!(!expected.contains_key(&format!("photo_{WITHOUT_GPS:02}.jpg")));
    assert!(expected["photo_03.jpg"][2] > 0.0, "COLMAP 3.8 ignores the below-sea-level reference");
    let shards: Vec<PathBuf> = (0..2).map(|k| dir.path().join(format!("shard{k}.db"))).collect();
    for (k, shard) in shards.iter().enumerate() {
        run(bin().arg("extract").arg("--database").arg(shard).arg("--image-path").arg(&images).args([
            "--quiet",
            "--shard",
            &format!("{k}/2"),
        ]));
    }
    let merged = dir.path().join("merged.db");
    run(bin().arg("merge").arg("--output").arg(&merged).args(&shards).arg("--quiet"));
    assert_eq!(priors(&merged), expected);
    let modern = dir.path().join("modern.db");
    extract(&modern, &images, "modern");
    assert!(priors(&modern)["photo_03.jpg"][2] < 0.0, "COLMAP 4 honours it");
    assert_eq!(Database::open(&modern, SchemaGeneration::Modern).unwrap().schema(), SchemaGeneration::Modern);
}
