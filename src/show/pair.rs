//! Two images side by side and lines between their matches: verified
//! inliers in green, and with `rejected` the matches verification dropped
//! in red beneath them.
use std::collections::HashSet;
use std::path::Path;

use super::canvas::{load_scaled, Canvas};
use super::ShowError;
use crate::colmap::{Database, ImageId};

const GAP: u32 = 8;
const INLIER: [u8; 3] = [40, 220, 60];
const REJECTED: [u8; 3] = [230, 40, 40];

/// How the pair is drawn.
#[derive(Clone, Copy, Debug)]
pub struct PairOptions {
    /// Height of the picture at most (images are scaled down to fit).
    pub max_height: u32,
    /// Also draw the matches that verification rejected.
    pub rejected: bool,
}

/// What was drawn.
pub struct PairPicture {
    pub canvas: Canvas,
    pub inliers: usize,
    pub rejected: usize,
    /// The scale of both images in the picture.
    pub scale: f32,
    /// Where the second image starts.
    pub offset: f32,
}

/// The picture of images `names` of `db` (files under `image_path`).
pub fn draw_pair(db: &Database, image_path: &Path, names: [&str; 2], options: PairOptions) -> Result<PairPicture, ShowError> {
    let (id1, kp1) = image_features(db, names[0])?;
    let (id2, kp2) = image_features(db, names[1])?;
    let matches = db
        .matches(id1, id2)?
        .ok_or_else(|| ShowError::Missing(format!("{} and {} were not matched in {}", names[0], names[1], db.path().display())))?;
    let inliers: Vec<[u32; 2]> = db.two_view_geometry(id1, id2)?.map(|g| g.inlier_matches).unwrap_or_default();
    let paths = names.map(|name| image_path.join(name));
    let dimensions = |p: &Path| image::image_dimensions(p).map_err(|e| ShowError::Image { path: p.to_path_buf(), reason: e.to_string() });
    let ((w1, h1), (w2, h2)) = (dimensions(&paths[0])?, dimensions(&paths[1])?);
    let scale = (options.max_height as f32 / h1.max(h2) as f32).min(1.0);
    let width = ((w1 + w2) as f32 * scale).ceil() as u32 + GAP;
    let mut canvas = Canvas::new(width, (h1.max(h2) as f32 * scale).ceil() as u32, [255, 255, 255])?;
    let first = load_scaled(&paths[0], scale)?;
    let offset = (first.width() + GAP) as f32;
    canvas.paste(&first, 0, 0);
    canvas.paste(&load_scaled(&paths[1], scale)?, offset as i32, 0);
    let at = |kp: &[[f32; 2]], i: u32, dx: f32| kp.get(i as usize).map(|p| [p[0] * scale + dx, p[1] * scale]);
    let mut draw = |m: &[u32; 2], colour, alpha, width| {
        if let (Some(a), Some(b)) = (at(&kp1, m[0], 0.0), at(&kp2, m[1], offset)) {
            canvas.line(a, b, width, colour, alpha);
            canvas.dot(a, width + 0.5, colour);
            canvas.dot(b, width + 0.5, colour);
        }
    };
    let kept: HashSet<[u32; 2]> = inliers.iter().copied().collect();
    let dropped: Vec<&[u32; 2]> = matches.iter().filter(|m| !kept.contains(*m)).collect();
    if options.rejected {
        dropped.iter().for_each(|m| draw(m, REJECTED, 110, 1.0));
    }
    inliers.iter().for_each(|m| draw(m, INLIER, 170, 1.0));
    Ok(PairPicture { canvas, inliers: inliers.len(), rejected: dropped.len(), scale, offset })
}

/// The id and keypoints of image `name`, which must have keypoints.
fn image_features(db: &Database, name: &str) -> Result<(ImageId, Vec<[f32; 2]>), ShowError> {
    let missing = || ShowError::Missing(format!("{} has no image {name} with keypoints", db.path().display()));
    let row = db.image_by_name(name)?.ok_or_else(missing)?;
    Ok((row.image_id, db.keypoints(row.image_id)?.ok_or_else(missing)?))
}
