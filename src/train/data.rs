//! Training pairs from folders of photos: each pair is a random crop A of a
//! photo and B, the same photo warped by a random homography (drawn from the
//! whole photo, so that B has content everywhere), each with its own
//! photometric change; with scenes ([`ScenePairs`]), a share of each batch
//! are crops of two real photos of a scene. Photos are decoded once and kept
//! downscaled.
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::correspondences::{cell_matches, matchability, CellMatch, Grid};
use super::error::TrainError;
use super::homography::{Homography, HomographySampler};
use super::photometric::Photometric;
use super::scene_pairs::ScenePairs;
use super::warp::{warp, PlanarImage};

/// Descriptor map stride of RDD (the encoder's finest level).
pub const DESCRIPTOR_STRIDE: usize = 4;
/// Photos are kept with their shorter side this many times the crop size,
/// which leaves room for crops and for the homography's zoom-out.
const KEPT_SCALE: f64 = 1.5;
/// A pair needs at least this fraction of A's cells visible in B.
const MIN_OVERLAP: f64 = 0.25;
const MAX_TRIES: usize = 50;

/// The photo files (`.jpg`, `.jpeg`, `.png`, any case) under `dirs`, recursively, sorted.
pub fn collect_images(dirs: &[PathBuf]) -> Result<Vec<PathBuf>, TrainError> {
    let mut files = Vec::new();
    for dir in dirs {
        if !dir.is_dir() {
            return Err(TrainError::Folder { path: dir.clone(), reason: "not a folder".into() });
        }
        for entry in walkdir::WalkDir::new(dir).follow_links(true) {
            let entry = entry.map_err(|e| TrainError::Folder { path: dir.clone(), reason: e.to_string() })?;
            let ext = entry.path().extension().and_then(|e| e.to_str()).map(str::to_lowercase);
            if entry.file_type().is_file() && matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) {
                files.push(entry.into_path());
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(TrainError::NoImages(dirs.to_vec()));
    }
    Ok(files)
}

/// The shorter side photos are kept at for crops of `resolution`.
pub(super) fn kept_short_side(resolution: usize) -> usize {
    (resolution as f64 * KEPT_SCALE).round() as usize
}

/// Decode a photo, downscaled so that its shorter side is `short_side` (never upscaled below it).
pub(super) fn load_photo(path: &Path, short_side: usize) -> Result<PlanarImage, TrainError> {
    let failed = |reason: String| TrainError::Image { path: path.to_owned(), reason };
    let img = image::open(path).map_err(|e| failed(e.to_string()))?.to_rgb8();
    let (w, h) = (img.width() as f64, img.height() as f64);
    let scale = short_side as f64 / w.min(h);
    let (nw, nh) = ((w * scale).round().max(1.0) as u32, (h * scale).round().max(1.0) as u32);
    let resized = image::imageops::resize(&img, nw, nh, image::imageops::FilterType::Triangle);
    Ok(PlanarImage::from_rgb8(&resized))
}

/// One training pair and what is known of how its images correspond.
#[derive(Debug, Clone)]
pub struct TrainingPair {
    pub image_a: PlanarImage,
    pub image_b: PlanarImage,
    pub truth: GroundTruth,
}

impl TrainingPair {
    /// The exact ground truth of a homography pair; `None` for a real pair.
    pub fn homography(&self) -> Option<&HomographyTruth> {
        match &self.truth {
            GroundTruth::Homography(h) => Some(h),
            GroundTruth::Reconstruction(_) => None,
        }
    }
}

/// A pair's ground truth.
#[derive(Debug, Clone)]
pub enum GroundTruth {
    /// B is A warped by a homography: exact and dense.
    Homography(HomographyTruth),
    /// A and B are photos of a real scene: sparse correspondences, nothing
    /// known elsewhere (no matchability, no keypoint reprojection).
    Reconstruction(PointMatches),
}

/// The exact ground truth of a homography pair.
#[derive(Debug, Clone, PartialEq)]
pub struct HomographyTruth {
    /// A's pixels to B's pixels.
    pub homography: Homography,
    /// Cells of A and where they land on B's descriptor map.
    pub matches: Vec<CellMatch>,
    /// Matchability ground truth of A's and B's descriptor maps (row-major, 0/1).
    pub matchable_a: Vec<f32>,
    pub matchable_b: Vec<f32>,
}

/// Corresponding points of A's and B's descriptor maps (map coordinates,
/// row `i` of `a` with row `i` of `b`).
#[derive(Debug, Clone, PartialEq)]
pub struct PointMatches {
    pub a: Vec<[f64; 2]>,
    pub b: Vec<[f64; 2]>,
}

/// Makes training pairs at a fixed square resolution.
pub struct PairGenerator {
    photos: Vec<PlanarImage>,
    resolution: usize,
    pub homographies: HomographySampler,
    pub photometric: Photometric,
    /// Real pairs, and their share of each batch.
    scenes: Option<(ScenePairs, f64)>,
}

impl PairGenerator {
    /// Decode every photo (in parallel). `resolution` must be a multiple of 32.
    pub fn from_files(files: &[PathBuf], resolution: usize) -> Result<Self, TrainError> {
        if resolution == 0 || !resolution.is_multiple_of(32) {
            return Err(TrainError::Resolution(resolution));
        }
        let short_side = kept_short_side(resolution);
        let photos = files.par_iter().map(|f| load_photo(f, short_side)).collect::<Result<Vec<_>, _>>()?;
        Ok(Self { photos, resolution, homographies: HomographySampler::default(), photometric: Photometric::default(), scenes: None })
    }

    /// Make `share` of each batch (rounded) real pairs of `scenes`.
    pub fn with_scenes(self, scenes: ScenePairs, share: f64) -> Self {
        Self { scenes: Some((scenes, share)), ..self }
    }

    pub fn photos(&self) -> usize {
        self.photos.len()
    }

    /// Image pairs of the real scenes (0 without scenes).
    pub fn scene_pairs(&self) -> usize {
        self.scenes.as_ref().map_or(0, |(s, _)| s.pairs())
    }

    /// The `index`-th batch of a run seeded with `seed`: a pure function of
    /// both, so that a resumed run sees the same data as an uninterrupted one.
    /// The real pairs come first.
    pub fn batch(&self, seed: u64, index: u64, size: usize) -> Result<Vec<TrainingPair>, TrainError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(index);
        let real = self.scenes.as_ref().map_or(0, |(_, share)| (size as f64 * share).round() as usize);
        (0..size)
            .map(|k| match &self.scenes {
                Some((scenes, _)) if k < real => scenes.pair(&mut rng, self.resolution, &self.photometric),
                _ => self.pair(&mut rng),
            })
            .collect()
    }

    /// A random pair: photo, crop, homography with enough overlap, photometric changes.
    pub fn pair(&self, rng: &mut ChaCha8Rng) -> Result<TrainingPair, TrainError> {
        let r = self.resolution;
        let grid = Grid::of_image((r, r), DESCRIPTOR_STRIDE);
        for _ in 0..MAX_TRIES {
            let photo = &self.photos[rng.random_range(0..self.photos.len())];
            let ox = rng.random_range(0..=photo.width - r) as f64;
            let oy = rng.random_range(0..=photo.height - r) as f64;
            let crop = Homography::translation(-ox, -oy);
            let h = self.homographies.sample(rng, (r, r));
            let Some(h_inv) = h.inverse() else { continue };
            let matches = cell_matches(&h, &grid, &grid);
            if (matches.len() as f64) < MIN_OVERLAP * grid.cells() as f64 {
                continue;
            }
            let mut image_a = warp(photo, &crop, (r, r)).image;
            let mut image_b = warp(photo, &h.after(&crop), (r, r)).image;
            self.photometric.apply(&mut image_a, rng);
            self.photometric.apply(&mut image_b, rng);
            let truth = HomographyTruth {
                homography: h,
                matches,
                matchable_a: matchability(&h, &grid, &grid),
                matchable_b: matchability(&h_inv, &grid, &grid),
            };
            return Ok(TrainingPair { image_a, image_b, truth: GroundTruth::Homography(truth) });
        }
        Err(TrainError::NoOverlap(MAX_TRIES))
    }
}

#[cfg(test)]
impl PairGenerator {
    /// Pairs of one 100x120 synthetic photo, for tests.
    pub(crate) fn of_a_synthetic_photo(resolution: usize) -> Self {
        let mut photo = PlanarImage::new(100, 120);
        photo.data.iter_mut().enumerate().for_each(|(i, v)| *v = ((i * 31) % 97) as f32 / 97.0);
        PairGenerator {
            photos: vec![photo],
            resolution,
            homographies: HomographySampler::default(),
            photometric: Photometric::default(),
            scenes: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn generator(resolution: usize) -> PairGenerator {
        PairGenerator::of_a_synthetic_photo(resolution)
    }

    #[test]
    fn batches_are_a_function_of_seed_and_index() {
        let g = generator(64);
        let a = g.batch(1, 3, 2).unwrap();
        let b = g.batch(1, 3, 2).unwrap();
        let c = g.batch(1, 4, 2).unwrap();
        assert_eq!(a[0].image_b, b[0].image_b);
        let h = |p: &TrainingPair| p.homography().unwrap().homography;
        assert_eq!(h(&a[1]), h(&b[1]));
        assert_ne!(h(&a[0]), h(&c[0]));
    }

    #[test]
    fn pairs_have_the_resolution_and_consistent_ground_truth() {
        let g = generator(64);
        for pair in g.batch(9, 0, 4).unwrap() {
            assert_eq!((pair.image_a.width, pair.image_a.height, pair.image_b.width), (64, 64, 64));
            let truth = pair.homography().unwrap();
            assert_eq!(truth.matchable_a.len(), 16 * 16);
            assert!(truth.matches.len() >= 64);
            let ones = truth.matchable_a.iter().filter(|&&m| m == 1.0).count();
            assert_eq!(ones, truth.matches.len());
        }
    }

    #[test]
    fn resolution_must_be_a_multiple_of_32() {
        assert!(matches!(PairGenerator::from_files(&[], 100), Err(TrainError::Resolution(100))));
    }
}
