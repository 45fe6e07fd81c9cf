//! The decode stage: read each file, decode it, downscale it to
//! `--max-image-size` and read its EXIF, several images at once (rayon),
//! handing them on in name order.
//!
//! Memory stays bounded whatever the collection's size: the stage decodes
//! one window of images at a time and blocks until the network takes them
//! (see [`super::pipeline`]).
use std::path::Path;
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use candle_core::Device;
use rayon::prelude::*;

use super::outcome::Unusable;
use super::plan::Job;
use crate::colmap::{ColmapError, ExifCamera};
use crate::error::Error;
use crate::images::{load_image, NetworkImage};

/// The smallest side the network takes (after `--max-image-size`): its
/// coarsest feature map is 1/32 of the input.
pub const MIN_NETWORK_SIZE: usize = 32;

/// A job made ready for the network stage.
pub enum Prepared {
    /// Decoded and resized, with its EXIF and the time that took.
    Decoded { job: Job, image: NetworkImage, exif: ExifCamera, elapsed: Duration },
    /// Complete already: only its EXIF, for camera sharing.
    Kept { job: Job, exif: ExifCamera },
    Failed(Unusable),
}

/// Prepare `jobs` in windows of `window` images decoded in parallel and send
/// them on in order. Stops early when the receiver is gone.
pub fn decode_stage(jobs: &[Job], max_image_size: usize, window: usize, out: &SyncSender<Prepared>) {
    for chunk in jobs.chunks(window.max(1)) {
        let prepared: Vec<Prepared> = chunk.par_iter().map(|job| prepare(job.clone(), max_image_size)).collect();
        for item in prepared {
            if out.send(item).is_err() {
                return;
            }
        }
    }
}

/// Decode one job's image (or, for a complete image, read only its EXIF).
pub fn prepare(job: Job, max_image_size: usize) -> Prepared {
    let start = Instant::now();
    let path = job.file.path.clone();
    let failed = |reason: String| Prepared::Failed(Unusable::new(path.clone(), reason));
    let image = if job.extract {
        match decode(&path, max_image_size) {
            Ok(image) => Some(image),
            Err(reason) => return failed(reason),
        }
    } else {
        None
    };
    let exif = match read_exif(&path) {
        Ok(exif) => exif,
        Err(reason) => return failed(reason),
    };
    match image {
        Some(image) => Prepared::Decoded { job, image, exif, elapsed: start.elapsed() },
        None => Prepared::Kept { job, exif },
    }
}

/// The image ready for the network, or why it cannot be.
fn decode(path: &Path, max_image_size: usize) -> Result<NetworkImage, String> {
    let bytes = std::fs::metadata(path).map_err(|e| format!("cannot read: {e}"))?.len();
    if bytes == 0 {
        return Err("empty file (0 bytes)".to_string());
    }
    let image = load_image(path, max_image_size, &Device::Cpu).map_err(|e| match e {
        Error::Image { reason, .. } => format!("cannot decode: {reason}"),
        other => format!("cannot decode: {other}"),
    })?;
    let (w, h) = image.size;
    if w.min(h) < MIN_NETWORK_SIZE {
        let (ow, oh) = image.original_size;
        let resized = if (w, h) != (ow, oh) { format!(" ({w}x{h} after --max-image-size)") } else { String::new() };
        return Err(format!("too small: {ow}x{oh} px{resized}; RDD needs at least {MIN_NETWORK_SIZE} px on each side"));
    }
    Ok(image)
}

/// The EXIF fields COLMAP uses. EXIF cut short by the end of the file (a
/// truncated photo) counts as none, as COLMAP's image reader ignores it.
fn read_exif(path: &Path) -> Result<ExifCamera, String> {
    match ExifCamera::read(path) {
        Ok(exif) => Ok(exif),
        Err(ColmapError::Io { source, .. }) if source.kind() == std::io::ErrorKind::UnexpectedEof => Ok(ExifCamera::default()),
        Err(ColmapError::Io { source, .. }) => Err(format!("cannot read: {source}")),
        Err(other) => Err(format!("cannot read EXIF: {other}")),
    }
}
