//! The decode stage: read each file, decode it, downscale it to
//! `--max-image-size` and read its EXIF, several images at once (rayon),
//! handing them on in name order.
//!
//! Memory stays bounded whatever the collection's size: the stage decodes
//! one window of images at a time and blocks until the network takes them
//! (see [`super::pipeline`]).
use std::io::Cursor;
use std::path::Path;
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use candle_core::Device;
use rayon::prelude::*;

use super::mask::{image_mask, Mask};
use super::outcome::Unusable;
use super::plan::Job;
use crate::colmap::{ColmapError, ImageExif};
use image::ImageFormat;

use crate::images::{prepare, NetworkImage};

/// The smallest side the network takes (after `--max-image-size`): its
/// coarsest feature map is 1/32 of the input.
pub const MIN_NETWORK_SIZE: usize = 32;

/// A job made ready for the network stage.
pub enum Prepared {
    /// Decoded and resized, with its EXIF and the time that took.
    Decoded {
        job: Job,
        image: NetworkImage,
        exif: ImageExif,
        /// The image's own mask (`--mask-path`), if it has one.
        mask: Option<Mask>,
        elapsed: Duration,
    },
    /// Complete already: only its EXIF, for camera sharing.
    Kept {
        job: Job,
        exif: ImageExif,
    },
    Failed(Unusable),
}

/// Prepare `jobs` in windows of `window` images decoded in parallel and send
/// them on in order. Stops early when the receiver is gone.
pub fn decode_stage(jobs: &[Job], options: &DecodeOptions, out: &SyncSender<Prepared>) {
    for chunk in jobs.chunks(options.window.max(1)) {
        let prepared: Vec<Prepared> = chunk.par_iter().map(|job| prepare_job(job.clone(), options)).collect();
        for item in prepared {
            if out.send(item).is_err() {
                return;
            }
        }
    }
}

/// How the decode stage reads images.
pub struct DecodeOptions<'a> {
    /// Longer side given to the network (0: full size).
    pub max_image_size: usize,
    /// Images decoded at once.
    pub window: usize,
    /// The folder of the images' masks (`--mask-path`).
    pub mask_dir: Option<&'a Path>,
}

/// Decode one job's image and read its mask (or, for a complete image,
/// read only its EXIF).
pub fn prepare_job(job: Job, options: &DecodeOptions) -> Prepared {
    let start = Instant::now();
    let path = job.file.path.clone();
    let failed = |reason: String| Prepared::Failed(Unusable::new(path.clone(), reason));
    let image = if job.extract {
        let mask = options.mask_dir.map(|dir| image_mask(dir, &job.file.name)).transpose().map(Option::flatten);
        match (decode(&path, options.max_image_size), mask) {
            (Ok(image), Ok(mask)) => Some((image, mask)),
            (Err(reason), _) | (_, Err(reason)) => return failed(reason),
        }
    } else {
        None
    };
    let exif = match read_exif(&path) {
        Ok(exif) => exif,
        Err(reason) => return failed(reason),
    };
    match image {
        Some((image, mask)) => Prepared::Decoded { job, image, exif, mask, elapsed: start.elapsed() },
        None => Prepared::Kept { job, exif },
    }
}

/// The image ready for the network, or why it cannot be.
fn decode(path: &Path, max_image_size: usize) -> Result<NetworkImage, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    if bytes.is_empty() {
        return Err("empty file (0 bytes)".to_string());
    }
    let reader = image::ImageReader::new(Cursor::new(&bytes[..])).with_guessed_format().map_err(|e| format!("cannot read: {e}"))?;
    if reader.format() == Some(ImageFormat::Jpeg) && is_truncated_jpeg(&bytes) {
        // The JPEG decoder fills the missing rows with grey: features there would be made up.
        return Err("cannot decode: truncated JPEG (no end-of-image marker after the image data)".to_string());
    }
    let decoded = reader.decode().map_err(|e| format!("cannot decode: {e}"))?;
    let image = prepare(&decoded, max_image_size, &Device::Cpu).map_err(|e| format!("cannot prepare: {e}"))?;
    let (w, h) = image.size;
    if w.min(h) < MIN_NETWORK_SIZE {
        let (ow, oh) = image.original_size;
        let resized = if (w, h) != (ow, oh) { format!(" ({w}x{h} after resizing to the maximum image size)") } else { String::new() };
        return Err(format!("too small: {ow}x{oh} px{resized}; RDD needs at least {MIN_NETWORK_SIZE} px on each side"));
    }
    Ok(image)
}

/// Whether the JPEG in `bytes` lacks the end-of-image marker (FF D9) after
/// its last start-of-scan marker (FF DA). Neither pair can occur inside the
/// entropy-coded data (0xFF is stuffed there), and an EXIF thumbnail's
/// markers all come before the main image's scan.
fn is_truncated_jpeg(bytes: &[u8]) -> bool {
    let last = |marker: u8| bytes.windows(2).rposition(|w| w == [0xFF, marker]);
    match (last(0xDA), last(0xD9)) {
        (Some(scan), Some(end)) => end < scan,
        (Some(_), None) => true,
        (None, _) => false, // no scan at all: the decoder says what is wrong
    }
}

/// The EXIF fields COLMAP uses. EXIF cut short by the end of the file (a
/// truncated photo) counts as none, as COLMAP's image reader ignores it.
fn read_exif(path: &Path) -> Result<ImageExif, String> {
    match ImageExif::read(path) {
        Ok(exif) => Ok(exif),
        Err(ColmapError::Io { source, .. }) if source.kind() == std::io::ErrorKind::UnexpectedEof => Ok(ImageExif::default()),
        Err(ColmapError::Io { source, .. }) => Err(format!("cannot read: {source}")),
        Err(other) => Err(format!("cannot read EXIF: {other}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncated_jpegs_are_recognised() {
        let whole = [0xFF, 0xD8, 0xFF, 0xDA, 1, 2, 0xFF, 0x00, 3, 0xFF, 0xD9];
        assert!(!is_truncated_jpeg(&whole));
        assert!(is_truncated_jpeg(&whole[..8]));
        let thumbnail_then_cut = [0xFF, 0xD8, 0xFF, 0xDA, 1, 0xFF, 0xD9, 0xFF, 0xDA, 5, 6];
        assert!(is_truncated_jpeg(&thumbnail_then_cut));
    }
}
