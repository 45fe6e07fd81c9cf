//! The focal length of a photo from its EXIF, as COLMAP's
//! `Bitmap::ExifFocalLength` computes it, and COLMAP's camera grouping key
//! (`Bitmap::ExifCameraModel`).
//!
//! COLMAP changed the 35 mm rule between 3.x and 4.x, so both are here
//! ([`ExifRule`]); use the one of the COLMAP that reads the database
//! ([`ExifRule::for_schema`]):
//!
//! - **COLMAP 3.8** (`src/util/bitmap.cc`): `FocalLengthIn35mmFilm` > 0 gives
//!   `f35 / 35 * max(w, h)`. Else `FocalLength` (mm) with the sensor width
//!   from the camera table gives `f_mm / sensor_width * max(w, h)`; else with
//!   the sensor width from EXIF (`PixelXDimension / FocalPlaneXResolution`,
//!   unit inches or cm) the same formula.
//! - **COLMAP 4** (`src/colmap/sensor/bitmap.cc`): `FocalLengthIn35mmFilm` > 0
//!   gives `f35 / 43.27 * sqrt(w^2 + h^2)` (CIPA's diagonal rule). Else
//!   `FocalLength` times the focal plane resolution in pixels per mm (units
//!   inch, cm, mm or um), else the camera table as above.
//!
//! Without any of these the focal length is unknown: COLMAP then uses
//! `1.2 * max(w, h)` with `prior_focal_length = 0` ([`DEFAULT_FOCAL_LENGTH_FACTOR`]).
//! The EXIF orientation is not applied: COLMAP works on the stored pixels.
use std::io::BufReader;
use std::path::Path;

use exif::{In, Tag, Value};

use super::error::{ColmapError, Result};
use super::exif_gps::ExifGps;
use super::schema::SchemaGeneration;
use super::sensor_widths::sensor_width_mm;

/// COLMAP's `ImageReaderOptions::default_focal_length_factor`.
pub const DEFAULT_FOCAL_LENGTH_FACTOR: f64 = 1.2;

/// Which COLMAP's EXIF rules to follow (focal length, GPS).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExifRule {
    /// COLMAP 3.8 (writes and reads the legacy schema).
    Colmap3,
    /// COLMAP 4 (the modern schema).
    Colmap4,
}

impl ExifRule {
    /// The rule of the COLMAP that writes databases of `schema`.
    pub fn for_schema(schema: SchemaGeneration) -> Self {
        match schema {
            SchemaGeneration::Legacy => ExifRule::Colmap3,
            SchemaGeneration::Modern => ExifRule::Colmap4,
        }
    }
}

/// The EXIF fields COLMAP uses for cameras. All `None` for a file without
/// (readable) EXIF.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifCamera {
    pub make: Option<String>,
    pub model: Option<String>,
    pub focal_length_35mm: Option<f64>,
    pub focal_length_mm: Option<f64>,
    /// Pixels per [`Self::focal_plane_resolution_unit`] on the sensor.
    pub focal_plane_x_resolution: Option<f64>,
    /// EXIF unit code: 2 inch, 3 cm, 4 mm, 5 um.
    pub focal_plane_resolution_unit: Option<u32>,
    /// Width of the image the camera wrote (before any resizing).
    pub pixel_x_dimension: Option<u32>,
}

/// What COLMAP's image reader takes from a photo's EXIF: the camera fields
/// and the GPS position.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageExif {
    pub camera: ExifCamera,
    pub gps: Option<ExifGps>,
}

impl ImageExif {
    /// Read the EXIF of the image file at `path` (JPEG, TIFF, PNG, WebP,
    /// HEIF). A file without EXIF, or with EXIF that cannot be parsed, gives
    /// the empty record, as COLMAP ignores such EXIF.
    pub fn read(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|source| ColmapError::Io { path: path.to_path_buf(), source })?;
        match exif::Reader::new().read_from_container(&mut BufReader::new(file)) {
            Ok(exif) => Ok(ImageExif { camera: ExifCamera::from_exif(&exif), gps: ExifGps::from_exif(&exif) }),
            Err(exif::Error::Io(source)) => Err(ColmapError::Io { path: path.to_path_buf(), source }),
            Err(_) => Ok(ImageExif::default()),
        }
    }
}

impl ExifCamera {
    fn from_exif(exif: &exif::Exif) -> Self {
        let field = |tag| exif.get_field(tag, In::PRIMARY).map(|f| &f.value);
        ExifCamera {
            make: field(Tag::Make).and_then(ascii),
            model: field(Tag::Model).and_then(ascii),
            focal_length_35mm: field(Tag::FocalLengthIn35mmFilm).and_then(number),
            focal_length_mm: field(Tag::FocalLength).and_then(number),
            focal_plane_x_resolution: field(Tag::FocalPlaneXResolution).and_then(number),
            focal_plane_resolution_unit: field(Tag::FocalPlaneResolutionUnit).and_then(|v| v.get_uint(0)),
            pixel_x_dimension: field(Tag::PixelXDimension).and_then(|v| v.get_uint(0)),
        }
    }

    /// The focal length in pixels of a `width` x `height` image, or `None`
    /// when EXIF does not tell (see the module docs for the rules).
    pub fn focal_length_px(&self, width: u32, height: u32, rule: ExifRule) -> Option<f64> {
        let (w, h) = (f64::from(width), f64::from(height));
        let max_size = w.max(h);
        if let Some(f35) = self.focal_length_35mm.filter(|f| *f > 0.0) {
            return Some(match rule {
                ExifRule::Colmap3 => f35 / 35.0 * max_size,
                ExifRule::Colmap4 => f35 / 43.27 * (w * w + h * h).sqrt(),
            });
        }
        let focal_mm = self.focal_length_mm?;
        let from_table = || {
            let width_mm = sensor_width_mm(self.make.as_deref()?, self.model.as_deref()?)?;
            Some(focal_mm / width_mm * max_size)
        };
        match rule {
            ExifRule::Colmap3 => from_table().or_else(|| self.colmap3_from_focal_plane(focal_mm, max_size)),
            ExifRule::Colmap4 => self.colmap4_from_focal_plane(focal_mm).or_else(from_table),
        }
    }

    /// COLMAP 3.8: sensor width = PixelXDimension / FocalPlaneXResolution,
    /// units inch or cm only.
    fn colmap3_from_focal_plane(&self, focal_mm: f64, max_size: f64) -> Option<f64> {
        let pixels = f64::from(self.pixel_x_dimension?);
        let sensor_width = pixels / self.focal_plane_x_resolution?;
        let mm_per_unit = match self.focal_plane_resolution_unit? {
            2 => 25.4,
            3 => 10.0,
            _ => return None,
        };
        (sensor_width > 0.0 && focal_mm > 0.0).then(|| focal_mm / (sensor_width * mm_per_unit) * max_size)
    }

    /// COLMAP 4: focal in mm times the focal plane's pixels per mm.
    fn colmap4_from_focal_plane(&self, focal_mm: f64) -> Option<f64> {
        let resolution = self.focal_plane_x_resolution?;
        let mm_per_unit = match self.focal_plane_resolution_unit? {
            2 => 25.4,
            3 => 10.0,
            4 => 1.0,
            5 => 1e-3,
            _ => return None,
        };
        (focal_mm > 0.0).then(|| focal_mm * resolution / mm_per_unit)
    }

    /// COLMAP's camera grouping key (`ExifCameraModel`): make, model, the
    /// focal length tag (35 mm first) and the image size. Images with the
    /// same key share a camera by default; `None` (no make, model or focal
    /// length) means the image gets a camera of its own.
    pub fn camera_key(&self, width: u32, height: u32) -> Option<String> {
        let focal = self.focal_length_35mm.or(self.focal_length_mm)?;
        Some(format!("{}-{}-{focal:.6}-{width}x{height}", self.make.as_deref()?, self.model.as_deref()?))
    }
}

/// An EXIF ASCII value, trimmed of padding.
fn ascii(value: &Value) -> Option<String> {
    let Value::Ascii(parts) = value else { return None };
    let text = String::from_utf8_lossy(parts.first()?).trim_matches(|c: char| c == '\0' || c.is_whitespace()).to_string();
    (!text.is_empty()).then_some(text)
}

/// The first value of a numeric EXIF field.
fn number(value: &Value) -> Option<f64> {
    match value {
        Value::Rational(v) => v.first().filter(|r| r.denom != 0).map(|r| r.to_f64()),
        Value::SRational(v) => v.first().filter(|r| r.denom != 0).map(|r| r.to_f64()),
        Value::Float(v) => v.first().map(|f| f64::from(*f)),
        Value::Double(v) => v.first().copied(),
        other => other.get_uint(0).map(f64::from),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kodak() -> ExifCamera {
        ExifCamera {
            make: Some("EASTMAN KODAK COMPANY".into()),
            model: Some("KODAK Z612 ZOOM DIGITAL CAMERA".into()),
            focal_length_35mm: Some(35.0),
            focal_length_mm: Some(5.85),
            ..Default::default()
        }
    }

    #[test]
    fn thirty_five_mm_rules_of_colmap_3_and_4() {
        let exif = kodak();
        assert_eq!(exif.focal_length_px(1416, 1064, ExifRule::Colmap3), Some(1416.0));
        let colmap4 = exif.focal_length_px(1416, 1064, ExifRule::Colmap4).unwrap();
        assert!((colmap4 - 35.0 / 43.27 * (1416.0f64.powi(2) + 1064.0f64.powi(2)).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn focal_length_in_mm_needs_a_sensor_width() {
        let mut exif = kodak();
        exif.focal_length_35mm = None;
        // Table: 5.85 mm on a 5.75 mm wide sensor.
        let f = exif.focal_length_px(1416, 1064, ExifRule::Colmap3).unwrap();
        assert!((f - 5.85 / 5.75 * 1416.0).abs() < 1e-9);
        // EXIF focal plane: 1000 px per cm.
        let plane = ExifCamera {
            focal_length_mm: Some(10.0),
            focal_plane_x_resolution: Some(1000.0),
            focal_plane_resolution_unit: Some(3),
            pixel_x_dimension: Some(2000),
            ..Default::default()
        };
        assert_eq!(plane.focal_length_px(1000, 500, ExifRule::Colmap3), Some(10.0 / 20.0 * 1000.0));
        assert_eq!(plane.focal_length_px(1000, 500, ExifRule::Colmap4), Some(1000.0));
        let unknown = ExifCamera { focal_length_mm: Some(10.0), ..Default::default() };
        assert_eq!(unknown.focal_length_px(1000, 500, ExifRule::Colmap3), None);
        assert_eq!(ExifCamera::default().camera_key(10, 10), None);
        assert_eq!(kodak().camera_key(1416, 1064).unwrap(), "EASTMAN KODAK COMPANY-KODAK Z612 ZOOM DIGITAL CAMERA-35.000000-1416x1064");
    }
}
