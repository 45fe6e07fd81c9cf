//! A picture to draw on: images pasted in, lines and dots on top, saved as
//! PNG. tiny-skia rasterises (anti-aliased); the image crate reads and
//! writes the files.
use std::path::Path;

use image::RgbaImage;
use tiny_skia::{FillRule, IntSize, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use super::ShowError;

/// An opaque RGBA colour.
pub type Colour = [u8; 3];

pub struct Canvas {
    pixmap: Pixmap,
}

impl Canvas {
    /// A `width` x `height` canvas of `background`.
    pub fn new(width: u32, height: u32, background: Colour) -> Result<Self, ShowError> {
        let mut pixmap = Pixmap::new(width.max(1), height.max(1))
            .ok_or_else(|| ShowError::Missing(format!("a {width}x{height} picture is too large")))?;
        let [r, g, b] = background;
        pixmap.fill(tiny_skia::Color::from_rgba8(r, g, b, 255));
        Ok(Canvas { pixmap })
    }

    pub fn width(&self) -> u32 {
        self.pixmap.width()
    }

    pub fn height(&self) -> u32 {
        self.pixmap.height()
    }

    /// Paste the opaque `image` with its top-left corner at (`x`, `y`).
    pub fn paste(&mut self, image: &RgbaImage, x: i32, y: i32) {
        let size = IntSize::from_wh(image.width(), image.height());
        if let Some(source) = size.and_then(|s| Pixmap::from_vec(image.as_raw().clone(), s)) {
            self.pixmap.draw_pixmap(x, y, source.as_ref(), &tiny_skia::PixmapPaint::default(), Transform::identity(), None);
        }
    }

    /// A line from `a` to `b`, `width` pixels wide, of `colour` at `alpha`.
    pub fn line(&mut self, a: [f32; 2], b: [f32; 2], width: f32, colour: Colour, alpha: u8) {
        let mut path = PathBuilder::new();
        path.move_to(a[0], a[1]);
        path.line_to(b[0], b[1]);
        if let Some(path) = path.finish() {
            let stroke = Stroke { width, ..Stroke::default() };
            self.pixmap.stroke_path(&path, &paint(colour, alpha), &stroke, Transform::identity(), None);
        }
    }

    /// A filled dot of `radius` at `centre`.
    pub fn dot(&mut self, centre: [f32; 2], radius: f32, colour: Colour) {
        if let Some(path) = PathBuilder::from_circle(centre[0], centre[1], radius) {
            self.pixmap.fill_path(&path, &paint(colour, 255), FillRule::Winding, Transform::identity(), None);
        }
    }

    /// A filled rectangle.
    pub fn rect(&mut self, x: f32, y: f32, width: f32, height: f32, colour: Colour) {
        if let Some(rect) = Rect::from_xywh(x, y, width, height) {
            self.pixmap.fill_rect(rect, &paint(colour, 255), Transform::identity(), None);
        }
    }

    /// The colour at pixel (`x`, `y`) (the canvas is opaque, so its
    /// premultiplied values are the colour).
    pub fn pixel(&self, x: u32, y: u32) -> Option<Colour> {
        self.pixmap.pixel(x, y).map(|p| [p.red(), p.green(), p.blue()])
    }

    /// Write the canvas as a PNG file.
    pub fn save(&self, path: &Path) -> Result<(), ShowError> {
        let image = RgbaImage::from_raw(self.width(), self.height(), self.pixmap.data().to_vec())
            .ok_or_else(|| ShowError::Missing("the canvas has no pixels".into()))?;
        image.save(path).map_err(|e| ShowError::Image { path: path.to_path_buf(), reason: e.to_string() })
    }
}

fn paint(colour: Colour, alpha: u8) -> Paint<'static> {
    let mut paint = Paint::default();
    let [r, g, b] = colour;
    paint.set_color_rgba8(r, g, b, alpha);
    paint.anti_alias = true;
    paint
}

/// `path` as an opaque RGBA image scaled by `scale` (triangle filter).
pub fn load_scaled(path: &Path, scale: f32) -> Result<RgbaImage, ShowError> {
    let image = image::open(path).map_err(|e| ShowError::Image { path: path.to_path_buf(), reason: e.to_string() })?;
    let (w, h) = (((image.width() as f32) * scale).round().max(1.0) as u32, ((image.height() as f32) * scale).round().max(1.0) as u32);
    Ok(image.resize_exact(w, h, image::imageops::FilterType::Triangle).to_rgba8())
}
