//! The next step's training pairs, prepared on a thread of their own while
//! the current step runs, so that decoding crops, warping and photometric
//! changes stay off the step's critical path. The pairs of step `k` are a
//! function of the seed and `k` alone, so preparing them early changes
//! when they are made, never what they are.
use std::sync::Arc;
use std::thread::JoinHandle;

use super::data::{PairGenerator, TrainingPair};
use super::error::TrainError;

type Batch = Result<Vec<TrainingPair>, TrainError>;

/// Batches of `size` pairs from `generator`, one step ahead.
pub struct Prefetcher {
    generator: Arc<PairGenerator>,
    seed: u64,
    size: usize,
    next: Option<(usize, JoinHandle<Batch>)>,
}

impl Prefetcher {
    pub fn new(generator: Arc<PairGenerator>, seed: u64, size: usize) -> Self {
        Self { generator, seed, size, next: None }
    }

    /// The batch of step `index` (the one prepared ahead when it is that
    /// step's, else made now); starts preparing step `index + 1`'s.
    pub fn take(&mut self, index: usize) -> Batch {
        let batch = match self.next.take() {
            Some((ahead, handle)) if ahead == index => handle.join().unwrap_or(Err(TrainError::DataThread)),
            _ => self.generator.batch(self.seed, index as u64, self.size),
        };
        let (generator, seed, size) = (Arc::clone(&self.generator), self.seed, self.size);
        self.next = Some((index + 1, std::thread::spawn(move || generator.batch(seed, index as u64 + 1, size))));
        batch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefetched_batches_are_the_batches_of_their_steps() {
        let generator = Arc::new(PairGenerator::of_a_synthetic_photo(64));
        let mut prefetcher = Prefetcher::new(Arc::clone(&generator), 7, 2);
        // In order (each one prepared ahead), then a jump back (made now).
        for index in [0, 1, 2, 1] {
            let (got, want) = (prefetcher.take(index).unwrap(), generator.batch(7, index as u64, 2).unwrap());
            assert_eq!(got.len(), 2);
            for (g, w) in got.iter().zip(&want) {
                assert_eq!((&g.image_a, &g.image_b, g.homography()), (&w.image_a, &w.image_b, w.homography()), "step {index}");
            }
        }
    }
}
