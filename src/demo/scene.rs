//! The synthetic scene: a room corner (two walls and a floor) with a box
//! in it, each face a photo on a rectangle, and the ring of cameras that
//! looks at it. Units are metres, +z is up, the corner is at the origin
//! and the room lies in the +x, +y quadrant.
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::camera::PinholeCamera;
use super::texture::Photo;

/// A photo on a rectangle: `origin` is the photo's top-left corner, `right`
/// runs along its rows to the top-right corner, `down` along its columns to
/// the bottom-left corner.
#[derive(Clone, Debug)]
pub struct Plane {
    pub origin: Point3<f64>,
    pub right: Vector3<f64>,
    pub down: Vector3<f64>,
    pub photo: Photo,
}

/// Where a ray meets a plane.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Distance along the (unit) ray.
    pub distance: f64,
    /// Photo coordinates in [0, 1]: along the rows, down the columns.
    pub s: f64,
    pub t: f64,
}

impl Plane {
    /// The unit normal, on the side the photo is seen from (`right x down`
    /// points away from the viewer, as a camera's z axis does).
    pub fn normal(&self) -> Vector3<f64> {
        -self.right.cross(&self.down).normalize()
    }

    /// The point at photo coordinates `(s, t)`.
    pub fn point(&self, s: f64, t: f64) -> Point3<f64> {
        self.origin + self.right * s + self.down * t
    }

    /// Exact ray-rectangle intersection, `None` on a miss or behind the ray.
    pub fn intersect(&self, from: &Point3<f64>, direction: &Vector3<f64>) -> Option<Hit> {
        let normal = self.normal();
        let facing = normal.dot(direction);
        if facing.abs() < 1e-12 {
            return None;
        }
        let distance = normal.dot(&(self.origin - from)) / facing;
        if distance <= 1e-9 {
            return None;
        }
        let offset = from + direction * distance - self.origin;
        let s = offset.dot(&self.right) / self.right.norm_squared();
        let t = offset.dot(&self.down) / self.down.norm_squared();
        ((0.0..=1.0).contains(&s) && (0.0..=1.0).contains(&t)).then_some(Hit { distance, s, t })
    }
}

/// The planes, the point the cameras look at, and the light.
#[derive(Clone, Debug)]
pub struct Scene {
    pub planes: Vec<Plane>,
    /// Where every camera of the ring looks.
    pub target: Point3<f64>,
    /// Unit direction towards a distant light (Lambertian shading, the same
    /// in every view, so that the faces differ in brightness as in a photo).
    pub light: Vector3<f64>,
}

/// Side of the room's walls and floor, and height of the walls.
const ROOM_SIDE: f64 = 4.5;
const WALL_HEIGHT: f64 = 3.0;
/// The box: opposite corners (min, max).
const BOX_MIN: [f64; 3] = [1.6, 1.0, 0.0];
const BOX_MAX: [f64; 3] = [2.6, 2.0, 1.0];
/// The camera ring around the target: horizontal distance, height, and the
/// widest angle between neighbours (strong overlap) and over all views
/// (the ring stays inside the room's quadrant, in front of the walls).
const RING_RADIUS: f64 = 3.2;
const RING_HEIGHT: f64 = 1.7;
const MAX_STEP_DEGREES: f64 = 10.0;
const MAX_SPAN_DEGREES: f64 = 80.0;
/// Seeded jitter of each camera, so that the ring is not perfectly regular.
const JITTER_DEGREES: f64 = 1.5;
const JITTER_METRES: f64 = 0.15;
/// Focal length as a multiple of the image width (a normal lens, about 45 degrees across).
pub const FOCAL_PER_WIDTH: f64 = 1.2;

impl Scene {
    /// The room corner with the box. Only the box faces towards the
    /// cameras exist: the ring never sees the others.
    pub fn room_corner() -> Self {
        let (side, height) = (ROOM_SIDE, WALL_HEIGHT);
        let (lo, hi) = (Vector3::from(BOX_MIN), Vector3::from(BOX_MAX));
        let size = hi - lo;
        let planes = vec![
            // The wall in the plane x = 0, seen from +x: its rows run along +y.
            plane([0.0, 0.0, height], [0.0, side, 0.0], [0.0, 0.0, -height], Photo::Coffee),
            // The wall in the plane y = 0, seen from +y: its rows run along -x.
            plane([side, 0.0, height], [-side, 0.0, 0.0], [0.0, 0.0, -height], Photo::Rocket),
            plane([0.0, side, 0.0], [side, 0.0, 0.0], [0.0, -side, 0.0], Photo::Gravel),
            // The box: its +x side, its +y side and its top.
            plane([hi.x, lo.y, hi.z], [0.0, size.y, 0.0], [0.0, 0.0, -size.z], Photo::Camera),
            plane([hi.x, hi.y, hi.z], [-size.x, 0.0, 0.0], [0.0, 0.0, -size.z], Photo::Astronaut),
            plane([lo.x, hi.y, hi.z], [size.x, 0.0, 0.0], [0.0, -size.y, 0.0], Photo::Chelsea),
        ];
        Scene { planes, target: Point3::new(1.5, 1.5, 0.9), light: Vector3::new(0.5, 0.3, 0.8).normalize() }
    }

    /// Brightness of a plane under the light: ambient plus Lambertian.
    pub fn shading(&self, plane: &Plane) -> f32 {
        (0.45 + 0.55 * plane.normal().dot(&self.light).max(0.0)) as f32
    }

    /// `views` cameras on an arc around the target, all looking at it,
    /// neighbours at most 10 degrees apart, each slightly jittered by `seed`.
    /// Images are `width` x 3/4 `width` with a focal length of 1.2 `width`.
    pub fn camera_ring(&self, views: usize, width: usize, seed: u64) -> Vec<PinholeCamera> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let height = (width * 3).div_ceil(4);
        let step = MAX_STEP_DEGREES.min(MAX_SPAN_DEGREES / views.saturating_sub(1).max(1) as f64);
        let first = 45.0 - step * views.saturating_sub(1) as f64 / 2.0;
        (0..views)
            .map(|i| {
                let azimuth = (first + step * i as f64 + rng.random_range(-JITTER_DEGREES..=JITTER_DEGREES)).to_radians();
                let radius = RING_RADIUS + rng.random_range(-JITTER_METRES..=JITTER_METRES);
                let z = RING_HEIGHT + rng.random_range(-JITTER_METRES..=JITTER_METRES);
                let centre = Point3::new(self.target.x + radius * azimuth.cos(), self.target.y + radius * azimuth.sin(), z);
                PinholeCamera::look_at(centre, self.target, width, height, FOCAL_PER_WIDTH * width as f64)
            })
            .collect()
    }
}

fn plane(origin: [f64; 3], right: [f64; 3], down: [f64; 3], photo: Photo) -> Plane {
    Plane { origin: Point3::from(origin), right: Vector3::from(right), down: Vector3::from(down), photo }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every camera sees the front of the walls, the floor and the box's
    /// top, and none can look at the box's faces that the scene leaves out
    /// (its -x and -y sides). (A camera may be behind the plane of the box's
    /// +x or +y side; the box's other side then hides it.)
    #[test]
    fn the_ring_sees_only_the_faces_that_exist() {
        let scene = Scene::room_corner();
        let always_in_front = [Photo::Coffee, Photo::Rocket, Photo::Gravel, Photo::Chelsea];
        for views in [2, 8, 30] {
            for camera in scene.camera_ring(views, 640, 7) {
                let centre = camera.centre();
                assert!(centre.x > BOX_MIN[0] && centre.y > BOX_MIN[1], "{centre}");
                for plane in scene.planes.iter().filter(|p| always_in_front.contains(&p.photo)) {
                    assert!(plane.normal().dot(&(centre - plane.origin)) > 0.0, "{:?} from {centre}", plane.photo);
                }
            }
        }
    }

    #[test]
    fn neighbours_are_at_most_ten_degrees_apart() {
        let scene = Scene::room_corner();
        let ring = scene.camera_ring(8, 640, 1);
        for pair in ring.windows(2) {
            let [a, b] = [&pair[0], &pair[1]].map(|c| c.centre() - scene.target);
            let degrees = a.angle(&b).to_degrees();
            assert!((5.0..=14.0).contains(&degrees), "{degrees}");
        }
    }

    #[test]
    fn a_ray_meets_a_plane_at_its_photo_coordinates() {
        let scene = Scene::room_corner();
        let wall = &scene.planes[0];
        let from = Point3::new(3.0, 2.0, 1.0);
        let aim = wall.point(0.25, 0.5);
        let hit = wall.intersect(&from, &(aim - from).normalize()).unwrap();
        assert!((hit.s - 0.25).abs() < 1e-12 && (hit.t - 0.5).abs() < 1e-12);
        assert!((hit.distance - (aim - from).norm()).abs() < 1e-12);
        assert!(wall.intersect(&from, &-(aim - from).normalize()).is_none());
    }
}
