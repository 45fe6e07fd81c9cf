//! `rdd-colmap show` on a real pair (a photo-like noise texture and a
//! shifted crop of it, through extract and match with the built-in model):
//! the pair picture has both images at the expected size, and green match
//! lines where the verified matches are; the keypoint picture and the
//! match matrix are written.

use std::path::Path;

use crate::support::extract::{bin, noise_image};
use rdd_colmap::colmap::Database;
use rdd_colmap::show::pair::{draw_pair, PairOptions};

fn run(args: &[&str], paths: &[&Path]) -> String {
    let out: std::process::Output = bin().args(args).args(paths).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "rdd-colmap {args:?} failed:\n{stderr}");
    stderr
}

/// A blurred noise texture (so that it has corners at several scales), and
/// the same texture shifted by (40, 24) pixels.
fn write_pair(images: &Path) {
    std::fs::create_dir_all(images).unwrap();
    let texture = image::imageops::blur(&noise_image(400, 300, 7), 1.5);
    image::imageops::crop_imm(&texture, 0, 0, 320, 240).to_image().save(images.join("a.png")).unwrap();
    image::imageops::crop_imm(&texture, 40, 24, 320, 240).to_image().save(images.join("b.png")).unwrap();
}

fn green(c: [u8; 3]) -> bool {
    c[1] > c[0].saturating_add(60) && c[1] > c[2].saturating_add(60)
}

#[test]
fn pictures_show_the_pair_its_matches_keypoints_and_matrix() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    write_pair(&images);
    let db = dir.path().join("db.db");
    run(&["extract", "--quiet", "--database"], &[&db, Path::new("--image-path"), &images]);
    run(&["match", "--quiet", "--database"], &[&db]);

    let database = Database::open_read_only(&db).unwrap();
    let picture = draw_pair(&database, &images, ["a.png", "b.png"], PairOptions { max_height: 800, rejected: false }).unwrap();
    assert!(picture.inliers >= 50, "the shifted copy verifies: {} inliers", picture.inliers);
    assert_eq!((picture.canvas.width(), picture.canvas.height()), (648, 240), "both images at full size and the gap");
    let (a, b) = (database.image_by_name("a.png").unwrap().unwrap(), database.image_by_name("b.png").unwrap().unwrap());
    let (ka, kb) = (database.keypoints(a.image_id).unwrap().unwrap(), database.keypoints(b.image_id).unwrap().unwrap());
    let inliers = database.two_view_geometry(a.image_id, b.image_id).unwrap().unwrap().inlier_matches;
    let on_line = inliers
        .iter()
        .filter(|[i, j]| {
            let (p, q) = (ka[*i as usize], kb[*j as usize]);
            let middle = [(p[0] + q[0] + picture.offset) / 2.0, (p[1] + q[1]) / 2.0];
            picture.canvas.pixel(middle[0] as u32, middle[1] as u32).is_some_and(green)
        })
        .count();
    assert!(on_line * 10 >= inliers.len() * 9, "green under {on_line} of {} match lines' midpoints", inliers.len());

    for (args, name) in [(vec!["pair", "--rejected", "--image-path"], "pair.png"), (vec!["keypoints", "--image-path"], "keypoints.png")] {
        let png = dir.path().join(name);
        let mut cmd = bin();
        cmd.arg("show").arg("--database").arg(&db).arg("-o").arg(&png).args(&args).arg(&images);
        cmd.args(if name == "pair.png" { vec!["a.png", "b.png"] } else { vec!["a.png"] });
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let expected = if name == "pair.png" { (648, 240) } else { (320, 240) };
        assert_eq!(image::image_dimensions(&png).unwrap(), expected, "{name}");
    }
    let matrix = dir.path().join("matrix.png");
    run(&["show", "--database"], &[&db, Path::new("-o"), &matrix, Path::new("matrix")]);
    assert_eq!(image::image_dimensions(&matrix).unwrap(), (80, 80), "two images, 40-pixel cells");
}
