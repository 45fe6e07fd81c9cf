//! The photos on the scene's planes: embedded in the binary (so the demo
//! needs no files), decoded once, looked up bilinearly.
use super::error::{DemoError, Result};

/// A photo of `fixtures/training-photos/` (CC0 or public domain; see the
/// README there), embedded with `include_bytes!`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Photo {
    Astronaut,
    Camera,
    Chelsea,
    Coffee,
    Gravel,
    Rocket,
}

impl Photo {
    /// Every embedded photo, in [`Photo::index`] order.
    pub const ALL: [Photo; 6] = [Photo::Astronaut, Photo::Camera, Photo::Chelsea, Photo::Coffee, Photo::Gravel, Photo::Rocket];

    /// The file name in `fixtures/training-photos/`.
    pub fn name(self) -> &'static str {
        match self {
            Photo::Astronaut => "astronaut.png",
            Photo::Camera => "camera.png",
            Photo::Chelsea => "chelsea.png",
            Photo::Coffee => "coffee.png",
            Photo::Gravel => "gravel.png",
            Photo::Rocket => "rocket.jpg",
        }
    }

    /// The file's bytes, as embedded at build time.
    fn bytes(self) -> &'static [u8] {
        match self {
            Photo::Astronaut => include_bytes!("../../fixtures/training-photos/astronaut.png"),
            Photo::Camera => include_bytes!("../../fixtures/training-photos/camera.png"),
            Photo::Chelsea => include_bytes!("../../fixtures/training-photos/chelsea.png"),
            Photo::Coffee => include_bytes!("../../fixtures/training-photos/coffee.png"),
            Photo::Gravel => include_bytes!("../../fixtures/training-photos/gravel.png"),
            Photo::Rocket => include_bytes!("../../fixtures/training-photos/rocket.jpg"),
        }
    }

    /// Position in [`Photo::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A decoded photo: RGB in [0, 1], row-major.
pub struct Texture {
    width: usize,
    height: usize,
    pixels: Vec<[f32; 3]>,
}

impl Texture {
    /// Decode an embedded photo.
    pub fn decode(photo: Photo) -> Result<Self> {
        let image = image::load_from_memory(photo.bytes())
            .map_err(|e| DemoError::Texture { name: photo.name(), reason: e.to_string() })?
            .to_rgb32f();
        let (width, height) = (image.width() as usize, image.height() as usize);
        let pixels = image.pixels().map(|p| p.0).collect();
        Ok(Texture { width, height, pixels })
    }

    /// The colour at photo coordinates `(s, t)` in [0, 1]^2 (`s` along the
    /// rows, `t` down the columns), bilinear between the pixel centres and
    /// clamped at the border.
    pub fn sample(&self, s: f64, t: f64) -> [f32; 3] {
        let x = (s * self.width as f64 - 0.5).clamp(0.0, (self.width - 1) as f64);
        let y = (t * self.height as f64 - 0.5).clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let at = |x: usize, y: usize| self.pixels[y * self.width + x];
        let lerp = |a: [f32; 3], b: [f32; 3], f: f32| [0, 1, 2].map(|c| a[c] + (b[c] - a[c]) * f);
        lerp(lerp(at(x0, y0), at(x1, y0), fx), lerp(at(x0, y1), at(x1, y1), fx), fy)
    }
}

/// All embedded photos, decoded, indexed by [`Photo::index`].
pub struct Textures(Vec<Texture>);

impl Textures {
    /// Decode every embedded photo.
    pub fn decode_all() -> Result<Self> {
        Photo::ALL.into_iter().map(Texture::decode).collect::<Result<Vec<_>>>().map(Textures)
    }

    /// The texture of `photo`.
    pub fn get(&self, photo: Photo) -> &Texture {
        &self.0[photo.index()]
    }
}
