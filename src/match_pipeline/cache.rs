//! A bounded cache of image features, so that thousands of images can be
//! matched without holding all their descriptors at once.
//!
//! Entries are evicted least recently used first once their bytes exceed the
//! budget. Loading goes through one reader connection under a lock, which
//! also makes two workers that miss the same image load it only once.
use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use nalgebra::Vector2;

use crate::colmap::{Database, ImageRow};

use super::error::MatchPipelineError;

/// One image's keypoints (as the verifier wants them) and descriptors.
pub struct ImageFeatures {
    pub points: Vec<Vector2<f64>>,
    /// Row-major, `points.len()` rows of the collection's dimension.
    pub descriptors: Vec<f32>,
}

impl ImageFeatures {
    /// Bytes the features occupy.
    pub fn bytes(&self) -> usize {
        self.points.len() * std::mem::size_of::<Vector2<f64>>() + self.descriptors.len() * std::mem::size_of::<f32>()
    }

    /// Reads image `image`'s features from `db`.
    pub fn read(db: &Database, image: &ImageRow) -> Result<Self, MatchPipelineError> {
        let keypoints = db.keypoints(image.image_id)?.unwrap_or_default();
        let descriptors = db.descriptors(image.image_id)?;
        let descriptors = descriptors.map(|d| d.as_slice().to_vec()).unwrap_or_default();
        let features = ImageFeatures { points: keypoints.iter().map(|&[x, y]| Vector2::new(x as f64, y as f64)).collect(), descriptors };
        Ok(features)
    }
}

struct Entry {
    features: Arc<ImageFeatures>,
    last_used: u64,
}

#[derive(Default)]
struct Entries {
    map: HashMap<usize, Entry>,
    bytes: usize,
    clock: u64,
    loads: usize,
}

/// Features of the collection's images by index, within a byte budget.
pub struct FeatureCache<'a> {
    reader: Mutex<Database>,
    images: &'a [ImageRow],
    dim: usize,
    budget_bytes: usize,
    entries: Mutex<Entries>,
}

impl<'a> FeatureCache<'a> {
    /// A cache reading `images` through `reader`.
    pub fn new(reader: Database, images: &'a [ImageRow], dim: usize, budget_bytes: usize) -> Self {
        FeatureCache { reader: Mutex::new(reader), images, dim, budget_bytes, entries: Mutex::default() }
    }

    /// The features of image `index`, loaded if not cached.
    pub fn get(&self, index: usize) -> Result<Arc<ImageFeatures>, MatchPipelineError> {
        if let Some(hit) = self.lookup(index) {
            return Ok(hit);
        }
        let reader = lock(&self.reader);
        // Another worker may have loaded it while we waited for the reader.
        if let Some(hit) = self.lookup(index) {
            return Ok(hit);
        }
        let features = Arc::new(self.load(&reader, index)?);
        drop(reader);
        self.insert(index, features.clone());
        Ok(features)
    }

    /// Images read from the database so far (misses).
    pub fn loads(&self) -> usize {
        lock(&self.entries).loads
    }

    fn load(&self, reader: &Database, index: usize) -> Result<ImageFeatures, MatchPipelineError> {
        let image = &self.images[index];
        let features = ImageFeatures::read(reader, image)?;
        if features.descriptors.len() != features.points.len() * self.dim {
            return Err(MatchPipelineError::FeatureCount {
                image: image.name.clone(),
                keypoints: features.points.len(),
                descriptors: features.descriptors.len() / self.dim.max(1),
            });
        }
        Ok(features)
    }

    fn lookup(&self, index: usize) -> Option<Arc<ImageFeatures>> {
        let mut entries = lock(&self.entries);
        entries.clock += 1;
        let now = entries.clock;
        let entry = entries.map.get_mut(&index)?;
        entry.last_used = now;
        Some(entry.features.clone())
    }

    fn insert(&self, index: usize, features: Arc<ImageFeatures>) {
        let mut entries = lock(&self.entries);
        entries.clock += 1;
        entries.loads += 1;
        entries.bytes += features.bytes();
        let last_used = entries.clock;
        entries.map.insert(index, Entry { features, last_used });
        while entries.bytes > self.budget_bytes && entries.map.len() > 1 {
            let Some(oldest) = entries.map.iter().min_by_key(|(_, e)| e.last_used).map(|(&k, _)| k) else { break };
            if let Some(evicted) = entries.map.remove(&oldest) {
                entries.bytes -= evicted.features.bytes();
            }
        }
    }
}

/// A poisoned lock only means another worker panicked; its data is intact.
fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
