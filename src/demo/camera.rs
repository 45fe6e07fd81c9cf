//! A pinhole camera in COLMAP's conventions: world-to-camera pose
//! `x_cam = R x_world + t`, the camera looking along +z with x right and
//! y down, and the centre of the first pixel at (0.5, 0.5).
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

/// Intrinsics and pose of one view (COLMAP's PINHOLE model with fx = fy).
#[derive(Clone, Debug)]
pub struct PinholeCamera {
    pub width: usize,
    pub height: usize,
    /// Focal length in pixels (fx = fy).
    pub focal: f64,
    /// Principal point.
    pub cx: f64,
    pub cy: f64,
    /// World-to-camera rotation `R`.
    pub rotation: Rotation3<f64>,
    /// World-to-camera translation `t`.
    pub translation: Vector3<f64>,
}

impl PinholeCamera {
    /// A camera at `centre` looking at `target`, upright for a world with
    /// +z up, principal point at the image centre.
    pub fn look_at(centre: Point3<f64>, target: Point3<f64>, width: usize, height: usize, focal: f64) -> Self {
        let forward = (target - centre).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        // The rows of R are the camera's axes in world coordinates.
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]));
        let translation = -(rotation * centre.coords);
        PinholeCamera { width, height, focal, cx: width as f64 / 2.0, cy: height as f64 / 2.0, rotation, translation }
    }

    /// The projection centre in world coordinates, `-R^T t`.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(-(self.rotation.inverse() * self.translation))
    }

    /// The world direction (unit) of the ray through image point `(x, y)`.
    pub fn ray(&self, x: f64, y: f64) -> Vector3<f64> {
        let in_camera = Vector3::new((x - self.cx) / self.focal, (y - self.cy) / self.focal, 1.0);
        (self.rotation.inverse() * in_camera).normalize()
    }

    /// The image point of a world point, `None` behind the camera.
    pub fn project(&self, point: &Point3<f64>) -> Option<[f64; 2]> {
        let p = self.rotation * point.coords + self.translation;
        (p.z > 0.0).then(|| [self.focal * p.x / p.z + self.cx, self.focal * p.y / p.z + self.cy])
    }

    /// The rotation as COLMAP's quaternion `[qw, qx, qy, qz]`.
    pub fn quaternion(&self) -> [f64; 4] {
        let q = UnitQuaternion::from_rotation_matrix(&self.rotation);
        [q.w, q.i, q.j, q.k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_puts_the_target_at_the_principal_point_upright() {
        let camera = PinholeCamera::look_at(Point3::new(4.0, 3.0, 1.7), Point3::new(1.0, 1.0, 0.8), 640, 480, 768.0);
        let [x, y] = camera.project(&Point3::new(1.0, 1.0, 0.8)).unwrap();
        assert!((x - 320.0).abs() < 1e-9 && (y - 240.0).abs() < 1e-9, "{x} {y}");
        // A point above the target appears higher in the image (smaller y).
        assert!(camera.project(&Point3::new(1.0, 1.0, 1.8)).unwrap()[1] < 240.0);
        assert!((camera.centre() - Point3::new(4.0, 3.0, 1.7)).norm() < 1e-9);
        let through = camera.centre() + camera.ray(100.0, 50.0) * 3.0;
        let [u, v] = camera.project(&through).unwrap();
        assert!((u - 100.0).abs() < 1e-9 && (v - 50.0).abs() < 1e-9);
    }
}
