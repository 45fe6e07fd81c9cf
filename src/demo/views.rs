//! The demo's input: rendered views of the scene in `DIR/images/` and
//! their ground-truth cameras in `DIR/cameras.txt`.
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use super::camera::PinholeCamera;
use super::error::{DemoError, Result};
use super::render::render;
use super::scene::Scene;
use super::texture::Textures;

/// Smallest image width the demo renders (the network sees the image at
/// 1/8 resolution and needs some cells).
pub const MIN_WIDTH: usize = 64;

/// What to render.
#[derive(Clone, Copy, Debug)]
pub struct ViewOptions {
    /// Number of views (at least 2).
    pub views: usize,
    /// Image width in pixels (height 3/4 of it).
    pub width: usize,
    /// Seed of the cameras' jitter.
    pub seed: u64,
}

impl Default for ViewOptions {
    /// 8 views of 640 x 480.
    fn default() -> Self {
        ViewOptions { views: 8, width: 640, seed: 1 }
    }
}

/// One rendered view: its file name (relative to `DIR/images`, as COLMAP
/// names it) and its ground-truth camera.
#[derive(Clone, Debug)]
pub struct View {
    pub name: String,
    pub camera: PinholeCamera,
}

/// The folder of the rendered images in the output folder.
pub fn image_folder(output: &Path) -> PathBuf {
    output.join("images")
}

/// Render the views into `output` (which must not exist or be empty):
/// `images/view_NN.png` and `cameras.txt`.
pub fn write_views(output: &Path, options: &ViewOptions) -> Result<Vec<View>> {
    check(options)?;
    prepare_output(output)?;
    let scene = Scene::room_corner();
    let textures = Textures::decode_all()?;
    let images = image_folder(output);
    fs::create_dir_all(&images).map_err(|e| DemoError::io(&images, e))?;
    let views: Vec<View> = scene
        .camera_ring(options.views, options.width, options.seed)
        .into_iter()
        .enumerate()
        .map(|(i, camera)| View { name: format!("view_{i:02}.png"), camera })
        .collect();
    for view in &views {
        let path = images.join(&view.name);
        render(&scene, &textures, &view.camera)
            .save(&path)
            .map_err(|e| DemoError::ImageWrite { path: path.clone(), reason: e.to_string() })?;
    }
    let cameras = output.join("cameras.txt");
    fs::write(&cameras, cameras_text(&views)).map_err(|e| DemoError::io(&cameras, e))?;
    Ok(views)
}

fn check(options: &ViewOptions) -> Result<()> {
    if options.views < 2 {
        return Err(DemoError::InvalidOption { option: "views", reason: format!("{} views cannot be matched: at least 2", options.views) });
    }
    if options.width < MIN_WIDTH {
        return Err(DemoError::InvalidOption {
            option: "width",
            reason: format!("{} px is too small: at least {MIN_WIDTH}", options.width),
        });
    }
    Ok(())
}

/// The demo writes into a new or empty folder only, so that it never
/// mixes with (or deletes) anything that was there.
fn prepare_output(output: &Path) -> Result<()> {
    match fs::read_dir(output) {
        Ok(mut entries) => match entries.next() {
            Some(_) => Err(DemoError::OutputNotEmpty(output.to_path_buf())),
            None => Ok(()),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => fs::create_dir_all(output).map_err(|e| DemoError::io(output, e)),
        Err(e) => Err(DemoError::io(output, e)),
    }
}

/// The ground truth, one line per image: name, fx, cx, cy, then the
/// world-to-camera pose as COLMAP's `images.txt` writes it (qw qx qy qz tx ty tz).
fn cameras_text(views: &[View]) -> String {
    let mut text = String::from("# NAME FX CX CY QW QX QY QZ TX TY TZ (PINHOLE, fx = fy; world-to-camera, COLMAP conventions)\n");
    for View { name, camera } in views {
        let [qw, qx, qy, qz] = camera.quaternion();
        let t = camera.translation;
        let _ = writeln!(text, "{name} {} {} {} {qw} {qx} {qy} {qz} {} {} {}", camera.focal, camera.cx, camera.cy, t.x, t.y, t.z);
    }
    text
}
