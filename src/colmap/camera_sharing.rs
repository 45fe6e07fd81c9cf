//! Which images share a camera, as COLMAP's `ImageReader::Next` decides
//! (`src/colmap/controllers/image_reader.cc`; the same in COLMAP 3.8).
//!
//! By default ([`CameraSharing::ByExif`]) images with the same EXIF make,
//! model, focal length and size ([`ExifCamera::camera_key`]) share one
//! camera, and an image without those EXIF fields gets its own. `Single`
//! puts every image on one camera, `PerFolder` one camera per folder,
//! `PerImage` one per image. The camera of a new image is initialised from
//! its EXIF focal length, or `1.2 * max(w, h)` without prior, or from
//! user-given parameters.
use std::collections::{HashMap, HashSet};

use super::camera::{Camera, CameraId};
use super::camera_model::CameraModel;
use super::error::{ColmapError, Result};
use super::exif::{ExifCamera, ExifRule, DEFAULT_FOCAL_LENGTH_FACTOR};

/// COLMAP's camera sharing modes (`--ImageReader.single_camera`,
/// `single_camera_per_folder`, `single_camera_per_image`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CameraSharing {
    /// COLMAP's default: share by EXIF camera key.
    #[default]
    ByExif,
    Single,
    PerFolder,
    PerImage,
}

impl CameraSharing {
    const NAMES: [(CameraSharing, &'static str); 4] = [
        (CameraSharing::ByExif, "by-exif"),
        (CameraSharing::Single, "single"),
        (CameraSharing::PerFolder, "per-folder"),
        (CameraSharing::PerImage, "per-image"),
    ];

    /// The mode's name as the database records it.
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(mode, _)| *mode == self).map_or("by-exif", |(_, name)| name)
    }

    /// The mode of a recorded name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::NAMES.iter().find(|(_, n)| *n == name).map(|(mode, _)| *mode)
    }
}

/// How new cameras are made.
#[derive(Clone, Debug)]
pub struct CameraOptions {
    pub model: CameraModel,
    /// Forced parameters (`--camera-params`); the focal then counts as known.
    pub params: Option<Vec<f64>>,
    pub sharing: CameraSharing,
    pub focal_rule: ExifRule,
}

/// The camera for one image: one already written, or a new one to write.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraChoice {
    Existing(CameraId),
    New(Camera),
}

/// A decision of [`CameraAssigner::assign`], to hand back to
/// [`CameraAssigner::confirm`] once the image (and a new camera) is written.
#[derive(Clone, Debug)]
pub struct CameraDecision {
    pub choice: CameraChoice,
    key: Option<String>,
    folder: String,
}

impl CameraDecision {
    /// The image's EXIF camera key, which the decision was made on.
    pub fn exif_key(&self) -> Option<&str> {
        self.key.as_deref()
    }
}

/// Assigns cameras to the images of one extraction run, in name order.
#[derive(Debug)]
pub struct CameraAssigner {
    options: CameraOptions,
    cameras: HashMap<CameraId, Camera>,
    /// The camera of the previous image (COLMAP's `prev_camera_`).
    previous: Option<CameraId>,
    previous_folder: Option<String>,
    by_key: HashMap<String, CameraId>,
    folders: HashSet<String>,
}

impl CameraAssigner {
    /// An assigner with no cameras yet; checks forced parameters.
    pub fn new(options: CameraOptions) -> Result<Self> {
        if let Some(params) = &options.params {
            Camera::with_params(options.model, 1, 1, params.clone())?;
        }
        Ok(Self::with_options(options))
    }

    fn with_options(options: CameraOptions) -> Self {
        CameraAssigner {
            options,
            cameras: HashMap::new(),
            previous: None,
            previous_folder: None,
            by_key: HashMap::new(),
            folders: HashSet::new(),
        }
    }

    /// An assigner that only replays recorded decisions
    /// ([`CameraAssigner::assign_keyed`]): it never makes a camera of its own.
    pub fn replaying(sharing: CameraSharing) -> Self {
        let options = CameraOptions { model: CameraModel::SimpleRadial, params: None, sharing, focal_rule: ExifRule::Colmap3 };
        Self::with_options(options)
    }

    /// Decide the camera of image `name` (COLMAP name, `/` separators), of
    /// size `width` x `height` with EXIF `exif`. Fails where COLMAP fails:
    /// images of one shared camera must have one size.
    pub fn assign(&self, name: &str, width: u32, height: u32, exif: &ExifCamera) -> Result<CameraDecision> {
        self.assign_keyed(name, width, height, exif.camera_key(width, height), || self.new_camera(width, height, exif))
    }

    /// [`CameraAssigner::assign`] from the image's EXIF camera key: `merge`
    /// replays a run's decisions from the recorded keys, taking for a new
    /// camera (`new_camera`) the one that the image's own run made.
    pub fn assign_keyed(
        &self,
        name: &str,
        width: u32,
        height: u32,
        key: Option<String>,
        new_camera: impl FnOnce() -> Camera,
    ) -> Result<CameraDecision> {
        let folder = folder_of(name);
        let sharing = self.options.sharing;
        let same_folder = self.previous_folder.as_deref() == Some(folder.as_str());
        let mut previous = self.previous.map(|id| &self.cameras[&id]);
        if let Some(prev) = previous {
            let must_share = sharing == CameraSharing::Single || (sharing == CameraSharing::PerFolder && same_folder);
            if must_share && (prev.width, prev.height) != (width, height) {
                return Err(size_error(name, width, height, prev));
            }
        }
        let known_key = key.as_ref().and_then(|k| self.by_key.get(k));
        if let Some(id) = known_key {
            // The key holds the size, so a camera found by key fits.
            previous = Some(&self.cameras[id]);
        }
        let needs_new = previous.is_none()
            || sharing == CameraSharing::PerImage
            || (sharing == CameraSharing::ByExif && known_key.is_none())
            || (sharing == CameraSharing::PerFolder && !self.folders.contains(&folder));
        let choice = match previous {
            Some(prev) if !needs_new => CameraChoice::Existing(prev.camera_id),
            _ => CameraChoice::New(new_camera()),
        };
        Ok(CameraDecision { choice, key, folder })
    }

    /// The sharing mode this assigner follows.
    pub fn sharing(&self) -> CameraSharing {
        self.options.sharing
    }

    fn new_camera(&self, width: u32, height: u32, exif: &ExifCamera) -> Camera {
        let model = self.options.model;
        if let Some(params) = &self.options.params {
            return Camera { camera_id: 0, model, width, height, params: params.clone(), has_prior_focal_length: true };
        }
        let focal = exif.focal_length_px(width, height, self.options.focal_rule);
        let guess = DEFAULT_FOCAL_LENGTH_FACTOR * f64::from(width.max(height));
        let mut camera = Camera::with_focal_length(model, focal.unwrap_or(guess), width, height);
        camera.has_prior_focal_length = focal.is_some();
        camera
    }

    /// Record that the image of `decision` was written, with camera
    /// `camera_id` (the new camera's id for [`CameraChoice::New`]).
    pub fn confirm(&mut self, decision: CameraDecision, camera_id: CameraId) {
        if let CameraChoice::New(mut camera) = decision.choice {
            camera.camera_id = camera_id;
            self.cameras.insert(camera_id, camera);
            if let Some(key) = decision.key {
                self.by_key.insert(key, camera_id);
            }
        }
        self.previous = Some(camera_id);
        self.folders.insert(decision.folder.clone());
        self.previous_folder = Some(decision.folder);
    }

    /// Record an image that is already in the database with camera
    /// `camera` (a resumed or repeated run), so that the images after it
    /// share cameras as they would have in one uninterrupted run.
    pub fn adopt(&mut self, name: &str, camera: &Camera, exif: &ExifCamera) {
        let id = camera.camera_id;
        if let Some(key) = exif.camera_key(camera.width, camera.height) {
            self.by_key.entry(key).or_insert(id);
        }
        self.cameras.entry(id).or_insert_with(|| camera.clone());
        self.previous = Some(id);
        let folder = folder_of(name);
        self.folders.insert(folder.clone());
        self.previous_folder = Some(folder);
    }
}

/// The folder part of an image name (`""` for an image at the top).
fn folder_of(name: &str) -> String {
    name.rsplit_once('/').map_or("", |(dir, _)| dir).to_string()
}

fn size_error(name: &str, width: u32, height: u32, camera: &Camera) -> ColmapError {
    ColmapError::Invalid {
        what: format!("image {name}"),
        reason: format!(
            "is {width}x{height} but shares camera {} of size {}x{} (single camera mode needs one image size)",
            camera.camera_id, camera.width, camera.height
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(sharing: CameraSharing) -> CameraOptions {
        CameraOptions { model: CameraModel::SimpleRadial, params: None, sharing, focal_rule: ExifRule::Colmap3 }
    }

    fn exif(model: &str) -> ExifCamera {
        ExifCamera { make: Some("Maker".into()), model: Some(model.into()), focal_length_35mm: Some(28.0), ..Default::default() }
    }

    /// Run the assigner over `(name, w, h, exif)`; returns each image's camera id.
    fn run(sharing: CameraSharing, images: &[(&str, u32, u32, ExifCamera)]) -> Vec<CameraId> {
        let mut assigner = CameraAssigner::new(options(sharing)).unwrap();
        let mut next_id = 1;
        images
            .iter()
            .map(|(name, w, h, e)| {
                let decision = assigner.assign(name, *w, *h, e).unwrap();
                let id = match &decision.choice {
                    CameraChoice::Existing(id) => *id,
                    CameraChoice::New(_) => {
                        next_id += 1;
                        next_id - 1
                    }
                };
                assigner.confirm(decision, id);
                id
            })
            .collect()
    }

    #[test]
    fn groups_like_colmap() {
        let images = [
            ("a/1.jpg", 100, 80, exif("A")),
            ("a/2.jpg", 100, 80, exif("A")),
            ("a/3.jpg", 100, 80, ExifCamera::default()),
            ("b/4.jpg", 100, 80, exif("B")),
            ("b/5.jpg", 100, 80, exif("A")),
            ("b/6.jpg", 80, 100, exif("A")),
        ];
        assert_eq!(run(CameraSharing::ByExif, &images), vec![1, 1, 2, 3, 1, 4]);
        assert_eq!(run(CameraSharing::PerImage, &images), vec![1, 2, 3, 4, 5, 6]);
        assert_eq!(run(CameraSharing::PerFolder, &images[..5]), vec![1, 1, 1, 2, 1]);
        assert_eq!(run(CameraSharing::Single, &images[..5]), vec![1, 1, 1, 1, 1]);
        let mut assigner = CameraAssigner::new(options(CameraSharing::Single)).unwrap();
        let first = assigner.assign("1.jpg", 100, 80, &exif("A")).unwrap();
        assigner.confirm(first, 1);
        assert!(assigner.assign("2.jpg", 80, 100, &exif("A")).is_err(), "one camera, two sizes");
    }

    #[test]
    fn adopted_images_share_their_camera_with_later_ones() {
        let mut assigner = CameraAssigner::new(options(CameraSharing::ByExif)).unwrap();
        let kept = Camera { camera_id: 7, ..Camera::with_focal_length(CameraModel::SimpleRadial, 100.0, 100, 80) };
        assigner.adopt("a/1.jpg", &kept, &exif("A"));
        assert_eq!(assigner.assign("a/2.jpg", 100, 80, &exif("A")).unwrap().choice, CameraChoice::Existing(7));
        assert!(matches!(assigner.assign("a/3.jpg", 100, 80, &exif("B")).unwrap().choice, CameraChoice::New(_)));
    }

    #[test]
    fn new_cameras_take_exif_focal_or_colmaps_guess() {
        let assigner = CameraAssigner::new(options(CameraSharing::ByExif)).unwrap();
        let CameraChoice::New(known) = assigner.assign("x.jpg", 1000, 500, &exif("A")).unwrap().choice else { panic!() };
        assert_eq!((known.params[0], known.has_prior_focal_length), (800.0, true));
        let CameraChoice::New(guessed) = assigner.assign("y.jpg", 1000, 500, &ExifCamera::default()).unwrap().choice else { panic!() };
        assert_eq!((guessed.params.clone(), guessed.has_prior_focal_length), (vec![1200.0, 500.0, 250.0, 0.0], false));
        let forced = CameraOptions { params: Some(vec![1.0, 2.0, 3.0, 4.0]), ..options(CameraSharing::ByExif) };
        let CameraChoice::New(cam) = CameraAssigner::new(forced).unwrap().assign("z.jpg", 9, 9, &exif("A")).unwrap().choice else {
            panic!()
        };
        assert_eq!((cam.params, cam.has_prior_focal_length), (vec![1.0, 2.0, 3.0, 4.0], true));
        let bad = CameraOptions { params: Some(vec![1.0]), ..options(CameraSharing::ByExif) };
        assert!(CameraAssigner::new(bad).is_err());
    }
}
