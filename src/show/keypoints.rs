//! One image with a dot on each of its keypoints.
use std::path::Path;

use super::canvas::{load_scaled, Canvas};
use super::ShowError;
use crate::colmap::Database;

const KEYPOINT: [u8; 3] = [255, 200, 0];

/// The picture of image `name` of `db` (its file under `image_path`),
/// scaled to `max_size` pixels on its longer side at most; also the
/// keypoints' count.
pub fn draw_keypoints(db: &Database, image_path: &Path, name: &str, max_size: u32) -> Result<(Canvas, usize), ShowError> {
    let row = db.image_by_name(name)?.ok_or_else(|| ShowError::Missing(format!("{} has no image {name}", db.path().display())))?;
    let keypoints = db.keypoints(row.image_id)?.unwrap_or_default();
    let path = image_path.join(name);
    let (w, h) = image::image_dimensions(&path).map_err(|e| ShowError::Image { path: path.clone(), reason: e.to_string() })?;
    let scale = (max_size as f32 / w.max(h) as f32).min(1.0);
    let image = load_scaled(&path, scale)?;
    let mut canvas = Canvas::new(image.width(), image.height(), [0, 0, 0])?;
    canvas.paste(&image, 0, 0);
    for p in &keypoints {
        canvas.dot([p[0] * scale, p[1] * scale], 1.8, KEYPOINT);
    }
    Ok((canvas, keypoints.len()))
}
