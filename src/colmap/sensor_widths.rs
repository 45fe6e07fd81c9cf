//! Sensor widths by camera make and model, looked up as COLMAP's
//! `CameraDatabase::QuerySensorWidth` does (`src/colmap/sensor/database.cc`).
//! The table (`sensor_widths.csv`) holds a selection of common cameras.

const TABLE: &str = include_str!("sensor_widths.csv");

/// One camera of the table.
struct SensorSpec {
    make: &'static str,
    model: &'static str,
    width_mm: f64,
}

fn specs() -> impl Iterator<Item = SensorSpec> {
    TABLE.lines().filter(|l| !l.trim().is_empty() && !l.starts_with('#')).filter_map(|line| {
        let mut fields = line.split(',');
        let (make, model, width) = (fields.next()?, fields.next()?, fields.next()?);
        Some(SensorSpec { make, model, width_mm: width.trim().parse().ok()? })
    })
}

/// COLMAP's cleaning: lower case, without spaces and dashes.
fn clean(s: &str) -> String {
    s.chars().filter(|c| *c != ' ' && *c != '-').flat_map(char::to_lowercase).collect()
}

/// The sensor width in mm of camera `make`/`model` (EXIF strings). As
/// COLMAP: the make and model match when either contains the other (after
/// cleaning, the model without the make); an exact model match wins, and
/// otherwise the answer must be unique.
pub fn sensor_width_mm(make: &str, model: &str) -> Option<f64> {
    let make = clean(make);
    let model = clean(model).replace(&make, "");
    let related = |a: &str, b: &str| a.contains(b) || b.contains(a);
    let mut found = None;
    let mut matches = 0;
    for spec in specs().filter(|s| related(&make, s.make)) {
        if related(&model, spec.model) {
            if model == spec.model {
                return Some(spec.width_mm);
            }
            found = Some(spec.width_mm);
            matches += 1;
        }
    }
    (matches == 1).then_some(found).flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_cameras_by_their_exif_strings() {
        // The Kodak of the Sceaux castle images.
        assert_eq!(sensor_width_mm("EASTMAN KODAK COMPANY", "KODAK Z612 ZOOM DIGITAL CAMERA"), Some(5.75));
        assert_eq!(sensor_width_mm("NIKON CORPORATION", "NIKON D800"), Some(35.9));
        assert_eq!(sensor_width_mm("Canon", "Canon EOS 5D Mark II"), Some(36.0));
        assert_eq!(sensor_width_mm("Unknown Maker", "X1"), None);
        // "eos5dmark" matches two entries, neither exactly: ambiguous.
        assert_eq!(sensor_width_mm("Canon", "EOS 5D Mark"), None);
    }
}
