//! A photo's GPS position from its EXIF, as COLMAP's image reader turns it
//! into a position prior (latitude and longitude in degrees, altitude in
//! metres; all three or none).
//!
//! The two COLMAPs read the same tags with different arithmetic, and each is
//! followed for the schema it writes ([`ExifRule`]):
//!
//! - **COLMAP 3.8** (`Bitmap::ExifLatitude` on FreeImage's tag strings):
//!   FreeImage prints degrees, minutes and seconds as `d:m:s.ss`, so the
//!   seconds are rounded to two decimals; the altitude is the rational as
//!   written, its reference (below sea level) ignored.
//! - **COLMAP 4** (OpenImageIO's values): each of degrees, minutes and
//!   seconds, and the altitude, is a 32-bit float; an altitude reference of
//!   1 makes the altitude negative.
//!
//! In both, a south latitude or a west longitude is negative.
use exif::{In, Tag, Value};

use super::exif::ExifRule;

/// The GPS tags of a photo, as written.
#[derive(Clone, Debug, PartialEq)]
pub struct ExifGps {
    /// Degrees, minutes, seconds.
    pub latitude: [f64; 3],
    pub south: bool,
    pub longitude: [f64; 3],
    pub west: bool,
    /// Metres, with the rational's numerator and denominator.
    pub altitude: (f64, f64),
    pub below_sea_level: bool,
}

impl ExifGps {
    /// The GPS tags of `exif`; `None` unless latitude, longitude and altitude are all there.
    pub fn from_exif(exif: &exif::Exif) -> Option<Self> {
        let field = |tag| exif.get_field(tag, In::PRIMARY).map(|f| &f.value);
        let reference = |tag, letter: u8| {
            field(tag).is_some_and(|v| matches!(v, Value::Ascii(parts) if parts.first().and_then(|p| p.first()).is_some_and(|c| c.eq_ignore_ascii_case(&letter))))
        };
        let altitude = match field(Tag::GPSAltitude)? {
            Value::Rational(v) => v.first().map(|r| (f64::from(r.num), f64::from(r.denom)))?,
            _ => return None,
        };
        Some(ExifGps {
            latitude: degrees_minutes_seconds(field(Tag::GPSLatitude)?)?,
            south: reference(Tag::GPSLatitudeRef, b'S'),
            longitude: degrees_minutes_seconds(field(Tag::GPSLongitude)?)?,
            west: reference(Tag::GPSLongitudeRef, b'W'),
            altitude,
            below_sea_level: field(Tag::GPSAltitudeRef).and_then(|v| v.get_uint(0)) == Some(1),
        })
    }

    /// `[latitude, longitude, altitude]` as the COLMAP of `rule` computes it.
    pub fn position(&self, rule: ExifRule) -> [f64; 3] {
        let signed = |value: f64, negative: bool| if negative && value > 0.0 { -value } else { value };
        let (angle, altitude): (fn(&[f64; 3]) -> f64, f64) = match rule {
            ExifRule::Colmap3 => (freeimage_angle, self.altitude.0 / self.altitude.1),
            ExifRule::Colmap4 => (float_angle, signed(f64::from((self.altitude.0 / self.altitude.1) as f32), self.below_sea_level)),
        };
        [signed(angle(&self.latitude), self.south), signed(angle(&self.longitude), self.west), altitude]
    }
}

/// Degrees, minutes and seconds of a GPS angle tag (three rationals).
fn degrees_minutes_seconds(value: &Value) -> Option<[f64; 3]> {
    let Value::Rational(parts) = value else { return None };
    let part = |i: usize| parts.get(i).map(|r| if r.denom == 0 { 0.0 } else { r.to_f64() });
    Some([part(0)?, part(1)?, part(2)?])
}

/// FreeImage's `d:m:s.ss` of the angle, read back as COLMAP 3.8 reads it.
fn freeimage_angle(dms: &[f64; 3]) -> f64 {
    let total = dms[0] * 3600.0 + dms[1] * 60.0 + dms[2];
    let degrees = (total / 3600.0).trunc();
    let minutes = (total / 60.0).trunc() - degrees * 60.0;
    let seconds = total - degrees * 3600.0 - minutes * 60.0;
    let seconds: f64 = format!("{seconds:.2}").parse().expect("a formatted number parses");
    degrees + minutes / 60.0 + seconds / 3600.0
}

/// The angle from 32-bit degrees, minutes and seconds, as COLMAP 4.
fn float_angle(dms: &[f64; 3]) -> f64 {
    let [d, m, s] = dms.map(|v| f64::from(v as f32));
    d + m / 60.0 + s / 3600.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gps(latitude: [f64; 3], longitude: [f64; 3], altitude: (f64, f64), refs: (bool, bool, bool)) -> ExifGps {
        ExifGps { latitude, south: refs.0, longitude, west: refs.1, altitude, below_sea_level: refs.2 }
    }

    #[test]
    fn colmap_3_rounds_the_seconds_to_hundredths_and_ignores_the_altitude_reference() {
        let g = gps([48.0, 51.0, 29.6789], [2.0, 17.0, 40.123], (3561.0, 10.0), (true, true, true));
        let [lat, lon, alt] = g.position(ExifRule::Colmap3);
        assert!((lat - -(48.0 + 51.0 / 60.0 + 29.68 / 3600.0)).abs() < 1e-12, "{lat}");
        assert!((lon - -(2.0 + 17.0 / 60.0 + 40.12 / 3600.0)).abs() < 1e-12, "{lon}");
        assert_eq!(alt, 356.1);
    }

    #[test]
    fn colmap_3_carries_minutes_and_seconds_over() {
        // 10.5 degrees and 90 minutes: FreeImage prints 12:0:0.00.
        let g = gps([10.5, 90.0, 0.0], [0.0, 0.0, 0.0], (0.0, 1.0), (false, false, false));
        assert!((g.position(ExifRule::Colmap3)[0] - 12.0).abs() < 1e-12);
    }

    #[test]
    fn colmap_4_reads_32_bit_parts_and_the_altitude_reference() {
        let g = gps([48.0, 51.0, 29.6789], [2.0, 17.0, 40.123], (3561.0, 10.0), (false, true, true));
        let [lat, lon, alt] = g.position(ExifRule::Colmap4);
        assert_eq!(lat, 48.0 + 51.0 / 60.0 + f64::from(29.6789f32) / 3600.0);
        assert_eq!(lon, -(2.0 + 17.0 / 60.0 + f64::from(40.123f32) / 3600.0));
        assert_eq!(alt, -f64::from(356.1f32));
    }
}
