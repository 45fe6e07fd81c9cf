//! Ray casting: every pixel's ray meets the nearest plane exactly, and its
//! colour is the photo there (bilinear), shaded. Each pixel averages a 2x2
//! grid of rays, so that photos seen at a slant do not alias.
use image::RgbImage;
use nalgebra::Point3;
use rayon::prelude::*;

use super::camera::PinholeCamera;
use super::scene::Scene;
use super::texture::Textures;

/// Sub-pixel offsets of the rays of one pixel (a 2x2 grid).
const SUBPIXELS: [(f64, f64); 4] = [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)];
/// Colour where a ray meets nothing (above the walls).
const BACKGROUND: [f32; 3] = [0.55, 0.6, 0.65];

/// The view of `scene` from `camera`.
pub fn render(scene: &Scene, textures: &Textures, camera: &PinholeCamera) -> RgbImage {
    let (width, height) = (camera.width, camera.height);
    let centre = camera.centre();
    let mut pixels = vec![0u8; width * height * 3];
    pixels.par_chunks_mut(width * 3).enumerate().for_each(|(y, row)| {
        for (x, out) in row.chunks_exact_mut(3).enumerate() {
            let colour = pixel(scene, textures, camera, &centre, x, y);
            for (o, c) in out.iter_mut().zip(colour) {
                *o = (c * 255.0).round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    RgbImage::from_raw(width as u32, height as u32, pixels).expect("the buffer has width x height RGB pixels")
}

/// The mean colour of the rays of pixel `(x, y)`.
fn pixel(scene: &Scene, textures: &Textures, camera: &PinholeCamera, centre: &Point3<f64>, x: usize, y: usize) -> [f32; 3] {
    let mut sum = [0.0f32; 3];
    for (dx, dy) in SUBPIXELS {
        let colour = trace(scene, textures, centre, camera.ray(x as f64 + dx, y as f64 + dy));
        for c in 0..3 {
            sum[c] += colour[c];
        }
    }
    sum.map(|c| c / SUBPIXELS.len() as f32)
}

/// The colour seen along one ray: the nearest plane's shaded photo.
fn trace(scene: &Scene, textures: &Textures, from: &Point3<f64>, direction: nalgebra::Vector3<f64>) -> [f32; 3] {
    let nearest = scene
        .planes
        .iter()
        .filter_map(|plane| plane.intersect(from, &direction).map(|hit| (plane, hit)))
        .min_by(|a, b| a.1.distance.total_cmp(&b.1.distance));
    match nearest {
        Some((plane, hit)) => {
            let shade = scene.shading(plane);
            textures.get(plane.photo).sample(hit.s, hit.t).map(|c| c * shade)
        }
        None => BACKGROUND,
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::demo::texture::Photo;

    /// Points on the box's top (seen unoccluded from every camera) appear,
    /// in every rendered view, where the camera projects them, with their
    /// photo's colour: the rendering and the ground-truth cameras agree.
    #[test]
    fn rendered_views_agree_with_their_cameras() {
        let scene = Scene::room_corner();
        let textures = Textures::decode_all().unwrap();
        let top = scene.planes.iter().find(|p| p.photo == Photo::Chelsea).unwrap();
        let shade = scene.shading(top);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let points: Vec<(f64, f64)> = (0..200).map(|_| (rng.random_range(0.1..0.9), rng.random_range(0.1..0.9))).collect();
        for camera in scene.camera_ring(3, 640, 5) {
            let image = render(&scene, &textures, &camera);
            // Mean colour difference at the projections of the points, and the
            // same with the photo read 5% to the side (a wrong pose).
            let error = |shift: f64| {
                let total: f32 = points
                    .iter()
                    .map(|&(s, t)| {
                        let [x, y] = camera.project(&top.point(s, t)).unwrap();
                        let seen = image.get_pixel(x as u32, y as u32).0.map(|c| c as f32 / 255.0);
                        let truth = textures.get(Photo::Chelsea).sample(s + shift, t).map(|c| c * shade);
                        (0..3).map(|c| (seen[c] - truth[c]).abs()).sum::<f32>() / 3.0
                    })
                    .sum();
                total / points.len() as f32
            };
            let (right, wrong) = (error(0.0), error(0.05));
            assert!(right < 0.03 && wrong > 2.0 * right, "mean difference {right} at the projections, {wrong} off them");
        }
    }
}
