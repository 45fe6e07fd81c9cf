//! Every pair's verified inlier count as a heat map: row and column `i`
//! are the `i`-th image in name order; dark is no geometry, bright the
//! largest inlier count of the database; the diagonal is grey.
use super::canvas::Canvas;
use super::ShowError;
use crate::colmap::Database;

/// Side of the whole matrix, pixels (cells are at least 2 pixels).
const SIDE: u32 = 800;
const DIAGONAL: [u8; 3] = [128, 128, 128];

/// The heat map, and the image names in its order.
pub fn draw_matrix(db: &Database) -> Result<(Canvas, Vec<String>), ShowError> {
    let mut images = db.images()?;
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let index: std::collections::HashMap<u32, usize> = images.iter().enumerate().map(|(i, im)| (im.image_id, i)).collect();
    let n = images.len();
    let cell = (SIDE / n.max(1) as u32).clamp(2, 40);
    let mut counts = vec![0usize; n * n];
    for (a, b) in db.verified_pairs()? {
        let inliers = db.two_view_geometry(a, b)?.map_or(0, |g| g.inlier_matches.len());
        if let (Some(&i), Some(&j)) = (index.get(&a), index.get(&b)) {
            counts[i * n + j] = inliers;
            counts[j * n + i] = inliers;
        }
    }
    let most = counts.iter().copied().max().unwrap_or(0).max(1);
    let mut canvas = Canvas::new(cell * n as u32, cell * n as u32, [0, 0, 0])?;
    for i in 0..n {
        for j in 0..n {
            let colour = if i == j { DIAGONAL } else { heat(counts[i * n + j] as f32 / most as f32) };
            canvas.rect((j as u32 * cell) as f32, (i as u32 * cell) as f32, cell as f32, cell as f32, colour);
        }
    }
    Ok((canvas, images.into_iter().map(|im| im.name).collect()))
}

/// Black through red and orange to yellow-white, for `t` in [0, 1].
pub fn heat(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let channel = |start: f32| (((t - start) * 3.0).clamp(0.0, 1.0) * 255.0).round() as u8;
    [channel(0.0), channel(1.0 / 3.0), channel(2.0 / 3.0)]
}
