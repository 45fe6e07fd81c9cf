//! Geodetic to Cartesian coordinates, as COLMAP's `GPSTransform` (whose
//! default ellipsoid, GRS80, its spatial matcher uses).

/// GRS80's semi-major axis in metres.
const SEMI_MAJOR_AXIS: f64 = 6378137.0;
/// GRS80's flattening (COLMAP writes the 1/f with more digits than a double holds).
const FLATTENING: f64 = 1.0 / 298.2572221008827;

/// Earth-centred, earth-fixed `[x, y, z]` in metres of a latitude and
/// longitude in degrees and an altitude in metres above the ellipsoid.
pub fn ellipsoid_to_ecef([latitude, longitude, altitude]: [f64; 3]) -> [f64; 3] {
    let e2 = FLATTENING * (2.0 - FLATTENING);
    let (sin_lat, cos_lat) = latitude.to_radians().sin_cos();
    let (sin_lon, cos_lon) = longitude.to_radians().sin_cos();
    let n = SEMI_MAJOR_AXIS / (1.0 - e2 * sin_lat * sin_lat).sqrt();
    [(n + altitude) * cos_lat * cos_lon, (n + altitude) * cos_lat * sin_lon, (n * (1.0 - e2) + altitude) * sin_lat]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equator_pole_and_a_metre_of_latitude() {
        assert_eq!(ellipsoid_to_ecef([0.0, 0.0, 0.0]), [SEMI_MAJOR_AXIS, 0.0, 0.0]);
        let pole = ellipsoid_to_ecef([90.0, 0.0, 10.0]);
        let b = SEMI_MAJOR_AXIS * (1.0 - FLATTENING);
        assert!(pole[0].abs() < 1e-9 && (pole[2] - (b + 10.0)).abs() < 1e-6, "{pole:?}");
        // One second of latitude at 48 degrees is about 30.9 m.
        let (a, b) = (ellipsoid_to_ecef([48.0, 2.0, 0.0]), ellipsoid_to_ecef([48.0 + 1.0 / 3600.0, 2.0, 0.0]));
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        assert!((d - 30.9).abs() < 0.1, "{d}");
    }
}
