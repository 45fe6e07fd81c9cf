//! What happened to each image, how a caller follows the batch, and the
//! final tally.
use std::path::PathBuf;
use std::time::Duration;

/// A file that could not become an image of the database, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Unusable {
    pub path: PathBuf,
    /// One line, naming no path (the caller prints the path).
    pub reason: String,
}

impl Unusable {
    /// `reason` is cut to its first line: some decoder and tensor errors
    /// carry a backtrace after it, and a report gives one line per file.
    pub fn new(path: PathBuf, reason: impl AsRef<str>) -> Self {
        let reason = reason.as_ref().lines().next().unwrap_or("").trim().to_string();
        Unusable { path, reason }
    }
}

/// What the batch did with one image.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// Features written (with the image row and camera if they were new).
    Extracted { name: String, keypoints: usize },
    /// The image already had keypoints and descriptors; left as it was.
    AlreadyDone { name: String },
    /// Not extracted: unreadable, unsupported, or not fitting its camera.
    Failed(Unusable),
}

/// Follows a batch as it runs (the CLI draws a progress bar). Called from
/// the writer thread, in image name order.
pub trait ExtractProgress: Send {
    /// The batch is about to process `total` files.
    fn start(&mut self, _total: usize) {}
    /// A message about the batch as a whole (e.g. features removed by `--overwrite`).
    fn notice(&mut self, _message: &str) {}
    /// One file is done.
    fn image(&mut self, _outcome: &Outcome) {}
}

/// A batch followed by no one.
impl ExtractProgress for () {}

/// Wall time spent in each stage, summed over the images. Decoding runs on
/// several threads at once, so the stages overlap and may add up to more
/// than [`Summary::elapsed`].
#[derive(Clone, Copy, Debug, Default)]
pub struct StageTimes {
    /// Reading, decoding and resizing the images, and reading their EXIF.
    pub decode: Duration,
    /// The RDD network and keypoint detection.
    pub network: Duration,
    /// Writing to the database (cameras, images, keypoints, descriptors).
    pub write: Duration,
    /// Time the network stage waited for a decoded image (the part of
    /// decoding the pipeline did not hide).
    pub network_idle: Duration,
}

/// The tally of a finished batch.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    pub extracted: usize,
    /// Already complete in the database.
    pub already_done: usize,
    pub failed: usize,
    /// Keypoints written, over all extracted images.
    pub keypoints: usize,
    pub elapsed: Duration,
    pub stages: StageTimes,
}

impl Summary {
    /// Mean keypoints per extracted image (0 when none).
    pub fn mean_keypoints(&self) -> f64 {
        if self.extracted == 0 {
            0.0
        } else {
            self.keypoints as f64 / self.extracted as f64
        }
    }

    /// Wall seconds per extracted image (0 when none).
    pub fn seconds_per_image(&self) -> f64 {
        if self.extracted == 0 {
            0.0
        } else {
            self.elapsed.as_secs_f64() / self.extracted as f64
        }
    }

    pub(crate) fn count(&mut self, outcome: &Outcome) {
        match outcome {
            Outcome::Extracted { keypoints, .. } => {
                self.extracted += 1;
                self.keypoints += keypoints;
            }
            Outcome::AlreadyDone { .. } => self.already_done += 1,
            Outcome::Failed(_) => self.failed += 1,
        }
    }
}
