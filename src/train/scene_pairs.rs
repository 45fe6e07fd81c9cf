//! Training pairs from real multi-view scenes: two photos of one scene and
//! the correspondences its structure-from-motion reconstruction implies
//! (observations of the same 3D point). This is the paper's MegaDepth
//! supervision with a sparse reconstruction in place of depth maps, so it
//! holds true viewpoint, lighting and occlusion changes that homographies
//! never show. A scene folder holds `images/` and COLMAP's text model
//! `sparse/images.txt` (`scripts/prepare_training_data.sh` makes both).
use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::correspondences::Grid;
use super::data::{kept_short_side, load_photo, GroundTruth, PointMatches, TrainingPair, DESCRIPTOR_STRIDE};
use super::error::TrainError;
use super::homography::Homography;
use super::photometric::Photometric;
use super::warp::{warp, PlanarImage};

/// Two images take part as a pair when they share this many 3D points.
const MIN_SHARED_POINTS: usize = 64;
/// A crop pair is kept with at least this many correspondences inside both crops.
const MIN_CROP_MATCHES: usize = 32;
const MAX_TRIES: usize = 50;

/// Where an image sees 3D points: `(position, 3D point id)`.
pub type Observations = Vec<([f64; 2], u64)>;

/// One registered image of a reconstruction: its file and its observations
/// (COLMAP pixel coordinates, the top-left corner at 0) of 3D points.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisteredImage {
    pub name: String,
    pub observations: Observations,
}

/// The registered images of COLMAP's `images.txt` (the observations of
/// points without a 3D point, id -1, are left out).
pub fn read_images_txt(path: &Path) -> Result<Vec<RegisteredImage>, TrainError> {
    let bad = |reason: String| TrainError::Scene { path: path.to_owned(), reason };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let mut images = Vec::new();
    while let Some(header) = lines.next() {
        if header.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = header.split_whitespace().collect();
        if fields.len() < 10 {
            return Err(bad(format!("an image line with {} fields: {header:?}", fields.len())));
        }
        let points = lines.next().unwrap_or("");
        images.push(RegisteredImage { name: fields[9..].join(" "), observations: observations(points).map_err(bad)? });
    }
    Ok(images)
}

/// `X Y POINT3D_ID` triples of a POINTS2D line, those with a 3D point.
fn observations(line: &str) -> Result<Observations, String> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    if !fields.len().is_multiple_of(3) {
        return Err(format!("a POINTS2D line of {} fields, not triples", fields.len()));
    }
    let number = |s: &str| s.parse::<f64>().map_err(|e| format!("{s:?}: {e}"));
    let mut out = Vec::new();
    for triple in fields.chunks(3) {
        let id: i64 = triple[2].parse().map_err(|e| format!("{:?}: {e}", triple[2]))?;
        if let Ok(id) = u64::try_from(id) {
            out.push(([number(triple[0])?, number(triple[1])?], id));
        }
    }
    Ok(out)
}

/// Two photos of a scene and their correspondences, in the kept photos' pixels.
#[derive(Debug, Clone)]
struct ImagePair {
    a: usize,
    b: usize,
    points: Vec<[[f64; 2]; 2]>,
}

/// The photos of every scene, downscaled as the homography pairs' photos
/// are, and the image pairs sharing enough 3D points.
pub struct ScenePairs {
    photos: Vec<PlanarImage>,
    pairs: Vec<ImagePair>,
}

impl ScenePairs {
    /// Read every scene's reconstruction and decode its registered images.
    pub fn from_scenes(scenes: &[PathBuf], resolution: usize) -> Result<Self, TrainError> {
        let short_side = kept_short_side(resolution);
        let mut all = ScenePairs { photos: Vec::new(), pairs: Vec::new() };
        for scene in scenes {
            let images = read_images_txt(&scene.join("sparse").join("images.txt"))?;
            let decoded = images
                .par_iter()
                .map(|image| kept_observations(&scene.join("images").join(&image.name), image, short_side))
                .collect::<Result<Vec<_>, _>>()?;
            let (photos, observations): (Vec<_>, Vec<_>) = decoded.into_iter().unzip();
            let first = all.photos.len();
            all.pairs.extend(image_pairs(&observations).into_iter().map(|p| ImagePair { a: p.a + first, b: p.b + first, ..p }));
            all.photos.extend(photos);
        }
        if all.pairs.is_empty() {
            return Err(TrainError::NoScenePairs(scenes.to_vec()));
        }
        Ok(all)
    }

    /// Image pairs that share enough 3D points.
    pub fn pairs(&self) -> usize {
        self.pairs.len()
    }

    /// A random pair: image pair, order, crops holding enough of its
    /// correspondences, photometric changes.
    pub fn pair(&self, rng: &mut ChaCha8Rng, resolution: usize, photometric: &Photometric) -> Result<TrainingPair, TrainError> {
        for _ in 0..MAX_TRIES {
            let pair = &self.pairs[rng.random_range(0..self.pairs.len())];
            let swap = rng.random_bool(0.5);
            let (a, b) = if swap { (pair.b, pair.a) } else { (pair.a, pair.b) };
            let points: Vec<[[f64; 2]; 2]> = pair.points.iter().map(|&[p, q]| if swap { [q, p] } else { [p, q] }).collect();
            let (photo_a, photo_b) = (&self.photos[a], &self.photos[b]);
            let Some((origin_a, origin_b, matches)) = crops(&points, photo_a, photo_b, resolution, rng) else { continue };
            let crop =
                |photo: &PlanarImage, [ox, oy]: [f64; 2]| warp(photo, &Homography::translation(-ox, -oy), (resolution, resolution)).image;
            let (mut image_a, mut image_b) = (crop(photo_a, origin_a), crop(photo_b, origin_b));
            photometric.apply(&mut image_a, rng);
            photometric.apply(&mut image_b, rng);
            return Ok(TrainingPair { image_a, image_b, truth: GroundTruth::Reconstruction(matches) });
        }
        Err(TrainError::NoOverlap(MAX_TRIES))
    }
}

/// The photo, kept with its shorter side `short_side`, and its observations
/// in that photo's pixels (centres at integers, as [`PlanarImage`] has them).
fn kept_observations(path: &Path, image: &RegisteredImage, short_side: usize) -> Result<(PlanarImage, Observations), TrainError> {
    let (width, height) = image::image_dimensions(path).map_err(|e| TrainError::Image { path: path.to_owned(), reason: e.to_string() })?;
    let photo = load_photo(path, short_side)?;
    let (sx, sy) = (photo.width as f64 / width as f64, photo.height as f64 / height as f64);
    let observations = image.observations.iter().map(|&([x, y], id)| ([x * sx - 0.5, y * sy - 0.5], id)).collect();
    Ok((photo, observations))
}

/// Every pair of images (indices into `observations`) with at least
/// [`MIN_SHARED_POINTS`] 3D points in common, and those points' positions.
fn image_pairs(observations: &[Observations]) -> Vec<ImagePair> {
    let by_point: Vec<HashMap<u64, [f64; 2]>> = observations.iter().map(|o| o.iter().map(|&(p, id)| (id, p)).collect()).collect();
    let mut pairs = Vec::new();
    for (a, seen_a) in observations.iter().enumerate() {
        for (b, seen_b) in by_point.iter().enumerate().skip(a + 1) {
            let mut points: Vec<[[f64; 2]; 2]> = seen_a.iter().filter_map(|&(p, id)| seen_b.get(&id).map(|&q| [p, q])).collect();
            // SIFT repeats a keypoint at one position for each of its
            // orientations, and COLMAP may triangulate each copy: one
            // correspondence, counted once.
            points.dedup();
            if points.len() >= MIN_SHARED_POINTS {
                pairs.push(ImagePair { a, b, points });
            }
        }
    }
    pairs
}

/// Crop origins of A and B (`resolution` squares) and the correspondences
/// inside both, in descriptor map coordinates: A's crop around a random
/// correspondence, B's centred on where A's correspondences land. One
/// correspondence a cell on each side, since two rows for one cell would be
/// each other's negatives in the dual-softmax.
fn crops(
    points: &[[[f64; 2]; 2]],
    photo_a: &PlanarImage,
    photo_b: &PlanarImage,
    resolution: usize,
    rng: &mut ChaCha8Rng,
) -> Option<([f64; 2], [f64; 2], PointMatches)> {
    let r = resolution as f64;
    let grid = Grid::of_image((resolution, resolution), DESCRIPTOR_STRIDE);
    let [seed, _] = points[rng.random_range(0..points.len())];
    let origin = |centre: f64, offset: f64, size: usize| (centre - offset).round().clamp(0.0, (size - resolution) as f64);
    let origin_a = [origin(seed[0], rng.random_range(0.0..r), photo_a.width), origin(seed[1], rng.random_range(0.0..r), photo_a.height)];
    let in_crop = |p: [f64; 2], o: [f64; 2]| {
        let m = grid.to_map([p[0] - o[0], p[1] - o[1]]);
        grid.contains(m).then_some(m)
    };
    let landing: Vec<[f64; 2]> = points.iter().filter(|[p, _]| in_crop(*p, origin_a).is_some()).map(|[_, q]| *q).collect();
    if landing.len() < MIN_CROP_MATCHES {
        return None;
    }
    let jitter = r / 8.0;
    let centre_b = [median(landing.iter().map(|q| q[0])), median(landing.iter().map(|q| q[1]))];
    let origin_b = [
        origin(centre_b[0], r / 2.0 + rng.random_range(-jitter..jitter), photo_b.width),
        origin(centre_b[1], r / 2.0 + rng.random_range(-jitter..jitter), photo_b.height),
    ];
    let (mut cells_a, mut cells_b) = (HashSet::new(), HashSet::new());
    let mut matches = PointMatches { a: Vec::new(), b: Vec::new() };
    for &[p, q] in points {
        let (Some(ma), Some(mb)) = (in_crop(p, origin_a), in_crop(q, origin_b)) else { continue };
        let cell = |m: [f64; 2]| (m[0].round() as i64, m[1].round() as i64);
        if cells_a.insert(cell(ma)) && cells_b.insert(cell(mb)) {
            matches.a.push(ma);
            matches.b.push(mb);
        }
    }
    (matches.a.len() >= MIN_CROP_MATCHES).then_some((origin_a, origin_b, matches))
}

fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn images_txt_gives_names_and_the_observations_of_3d_points() {
        let dir = std::env::temp_dir().join(format!("rdd-scene-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("images.txt");
        let text = "# Image list with two lines of data per image:\n# Number of images: 2\n\
                    1 1 0 0 0 0 0 0 1 a b.jpg\n10.5 20.25 7 3 4 -1\n\
                    2 1 0 0 0 1 0 0 1 c.png\n\n";
        std::fs::write(&path, text).unwrap();
        let images = read_images_txt(&path).unwrap();
        assert_eq!(images.len(), 2);
        assert_eq!(images[0], RegisteredImage { name: "a b.jpg".into(), observations: vec![([10.5, 20.25], 7)] });
        assert_eq!(images[1], RegisteredImage { name: "c.png".into(), observations: vec![] });
        std::fs::write(&path, "1 1 0 0 0 0 0 0 1 a.jpg\n1 2\n").unwrap();
        assert!(matches!(read_images_txt(&path), Err(TrainError::Scene { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A and B of one textured photo, B's points shifted by (dx, dy) pixels.
    fn shifted_scene(dx: f64, dy: f64) -> (Vec<[[f64; 2]; 2]>, PlanarImage) {
        let photo = PlanarImage::new(160, 120);
        let points =
            (0..400).map(|k| [(k % 20) as f64 * 6.0 + 10.0, (k / 20) as f64 * 5.0 + 8.0]).map(|p| [p, [p[0] + dx, p[1] + dy]]).collect();
        (points, photo)
    }

    #[test]
    fn crops_keep_correspondences_as_map_points_one_a_cell() {
        let (points, photo) = shifted_scene(7.0, -3.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut found = 0;
        for _ in 0..20 {
            let Some((oa, ob, m)) = crops(&points, &photo, &photo, 64, &mut rng) else { continue };
            found += 1;
            assert!(m.a.len() >= MIN_CROP_MATCHES);
            for (pa, pb) in m.a.iter().zip(&m.b) {
                // Back to photo pixels, the shift of the scene.
                let to_pixel = |m: [f64; 2], o: [f64; 2]| [m[0] * 4.0 + 1.5 + o[0], m[1] * 4.0 + 1.5 + o[1]];
                let (qa, qb) = (to_pixel(*pa, oa), to_pixel(*pb, ob));
                assert!((qb[0] - qa[0] - 7.0).abs() < 1e-9 && (qb[1] - qa[1] + 3.0).abs() < 1e-9);
                assert!(pa.iter().chain(pb).all(|&c| (0.0..=15.0).contains(&c)));
            }
            let cells: HashSet<_> = m.a.iter().map(|p| (p[0].round() as i64, p[1].round() as i64)).collect();
            assert_eq!(cells.len(), m.a.len());
        }
        assert!(found >= 10, "{found} of 20 crops kept");
    }

    #[test]
    fn image_pairs_need_enough_shared_points() {
        let image = |ids: std::ops::Range<u64>| ids.map(|id| ([id as f64, 0.0], id)).collect::<Vec<_>>();
        let pairs = image_pairs(&[image(0..100), image(20..150), image(120..200)]);
        assert_eq!(pairs.iter().map(|p| (p.a, p.b, p.points.len())).collect::<Vec<_>>(), vec![(0, 1, 80)]);
        assert!(pairs[0].points.iter().all(|[p, q]| p == q));
    }
}
