//! Relative poses and the cheirality test shared by the E and H decompositions.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Rigid transform from camera 1 to camera 2 (COLMAP's `Rigid3d cam2_from_cam1`).
pub type Rigid3 = Isometry3<f64>;

/// `cam2_from_cam1` from a rotation matrix and translation.
pub fn rigid_from_parts(rotation: &Matrix3<f64>, translation: &Vector3<f64>) -> Rigid3 {
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*rotation));
    Isometry3::from_parts(Translation3::from(*translation), rotation)
}

/// Whether the point seen along unit rays `ray1`, `ray2` lies in front of both
/// cameras: the signs of the two depths of the least-squares intersection.
/// `ray1_in_cam2` is `R * ray1`. (COLMAP's `CheckCheirality`, which drops the
/// common positive factor `1 / (1 - a^2)`.)
#[inline]
pub fn is_in_front(ray1_in_cam2: &Vector3<f64>, ray2: &Vector3<f64>, t: &Vector3<f64>) -> bool {
    let a = -ray1_in_cam2.dot(ray2);
    let b1 = -ray1_in_cam2.dot(t);
    let b2 = ray2.dot(t);
    b1 - a * b2 > 0.0 && b2 - a * b1 > 0.0
}

/// Indices of the ray pairs in front of both cameras of `cam2_from_cam1 = (R, t)`.
pub fn cheiral_indices(rotation: &Matrix3<f64>, t: &Vector3<f64>, rays1: &[Vector3<f64>], rays2: &[Vector3<f64>]) -> Vec<usize> {
    rays1.iter().zip(rays2).enumerate().filter(|(_, (r1, r2))| is_in_front(&(rotation * *r1), r2, t)).map(|(i, _)| i).collect()
}

/// Mid-point triangulation in camera 1 of the rays `ray1`, `ray2`, or `None`
/// when the rays are parallel or the point is behind a camera.
pub fn triangulate_mid_point(rotation: &Matrix3<f64>, t: &Vector3<f64>, ray1: &Vector3<f64>, ray2: &Vector3<f64>) -> Option<Vector3<f64>> {
    // Depths solve  d1 * R ray1 + t = d2 * ray2  in the least-squares sense.
    let a = rotation * ray1;
    let aa = a.dot(&a);
    let ab = a.dot(ray2);
    let bb = ray2.dot(ray2);
    let det = aa * bb - ab * ab;
    if det.abs() < 1e-15 {
        return None;
    }
    let at = a.dot(t);
    let bt = ray2.dot(t);
    let d1 = (-at * bb + ab * bt) / det;
    let d2 = (aa * bt - ab * at) / det;
    if d1 <= 0.0 || d2 <= 0.0 {
        return None;
    }
    let mid_in_cam2 = (a * d1 + t + ray2 * d2) * 0.5;
    Some(rotation.transpose() * (mid_in_cam2 - t))
}
