//! Projection and unprojection of COLMAP's camera models
//! (`ImgFromCam` / `CamFromImg` in `src/colmap/sensor/models.h`).
//!
//! Conventions, as COLMAP: image coordinates have their origin at the
//! top-left image corner (the top-left pixel centre is (0.5, 0.5));
//! camera coordinates (u, v, w) look down +w; `cam_from_img` returns the
//! point (u, v) on the normalised plane w = 1.
//!
//! Most models distort additively on the normalised (or, for fisheyes, the
//! equidistant-angle) plane: x_d = x + d(x). Unprojecting them inverts d by
//! COLMAP's trust-region Newton iteration ([`iterative_undistortion`]).
//! FOV, the division models, EUCM and the equirectangular model have closed
//! forms, used here as COLMAP uses them.
use super::camera_model::CameraModel;

/// Focal lengths and principal point of a perspective model's parameters.
struct Intrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
}

fn intrinsics(model: CameraModel, params: &[f64]) -> Intrinsics {
    let f = model.focal_length_idxs();
    let c = model.principal_point_idxs();
    Intrinsics {
        fx: params[f[0]],
        // One shared focal length serves both axes.
        fy: params[f[f.len() - 1]],
        cx: params[c[0]],
        cy: params[c[1]],
    }
}

impl Intrinsics {
    fn to_image(&self, u: f64, v: f64) -> [f64; 2] {
        [self.fx * u + self.cx, self.fy * v + self.cy]
    }
    fn normalised(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.cx) / self.fx, (y - self.cy) / self.fy)
    }
}

/// COLMAP's `HasProjectableDepth`.
fn projectable(w: f64, check_cheirality: bool) -> bool {
    if check_cheirality {
        w >= f64::EPSILON
    } else {
        w.abs() >= f64::EPSILON
    }
}

/// The additive distortion d(u, v) of the models that have one, on the
/// normalised plane (pinhole models) or the equidistant plane (fisheyes).
/// `None` for models without additive distortion.
fn additive_distortion(model: CameraModel, k: &[f64], u: f64, v: f64) -> Option<(f64, f64)> {
    use CameraModel::*;
    let (u2, v2, uv) = (u * u, v * v, u * v);
    let r2 = u2 + v2;
    let tangential = |p1: f64, p2: f64| (2.0 * p1 * uv + p2 * (r2 + 2.0 * u2), 2.0 * p2 * uv + p1 * (r2 + 2.0 * v2));
    let d = match model {
        SimpleRadial | SimpleRadialFisheye => (u * k[0] * r2, v * k[0] * r2),
        Radial | RadialFisheye => {
            let radial = k[0] * r2 + k[1] * r2 * r2;
            (u * radial, v * radial)
        }
        OpenCv => {
            let radial = k[0] * r2 + k[1] * r2 * r2;
            let (tu, tv) = tangential(k[2], k[3]);
            (u * radial + tu, v * radial + tv)
        }
        OpenCvFisheye => {
            let r4 = r2 * r2;
            let radial = k[0] * r2 + k[1] * r4 + k[2] * r4 * r2 + k[3] * r4 * r4;
            (u * radial, v * radial)
        }
        FullOpenCv => {
            let (r4, r6) = (r2 * r2, r2 * r2 * r2);
            let radial = (1.0 + k[0] * r2 + k[1] * r4 + k[4] * r6) / (1.0 + k[5] * r2 + k[6] * r4 + k[7] * r6);
            let (tu, tv) = tangential(k[2], k[3]);
            (u * radial + tu - u, v * radial + tv - v)
        }
        ThinPrismFisheye => {
            let (r4, r6, r8) = (r2 * r2, r2 * r2 * r2, r2 * r2 * r2 * r2);
            let radial = k[0] * r2 + k[1] * r4 + k[4] * r6 + k[5] * r8;
            let (tu, tv) = tangential(k[2], k[3]);
            (u * radial + tu + k[6] * r2, v * radial + tv + k[7] * r2)
        }
        RadTanThinPrismFisheye => rad_tan_thin_prism(k, u, v),
        _ => return None,
    };
    Some(d)
}

/// Project Aria's Fisheye624 distortion: 6 radial terms in theta, then
/// tangential (p0, p1) and thin-prism (s0..s3) terms on the distorted point.
fn rad_tan_thin_prism(k: &[f64], u: f64, v: f64) -> (f64, f64) {
    let theta2 = u * u + v * v;
    let mut radial = 1.0;
    let mut power = 1.0;
    for coefficient in &k[..6] {
        power *= theta2;
        radial += coefficient * power;
    }
    let (x, y) = (radial * u, radial * v);
    let (p0, p1, s) = (k[6], k[7], &k[8..12]);
    let (x2, y2, xy) = (x * x, y * y, x * y);
    let r2 = x2 + y2;
    let r4 = r2 * r2;
    let xd = x + 2.0 * p1 * xy + p0 * (r2 + 2.0 * x2) + s[0] * r2 + s[1] * r4;
    let yd = y + 2.0 * p0 * xy + p1 * (r2 + 2.0 * y2) + s[2] * r2 + s[3] * r4;
    (xd - u, yd - v)
}

/// COLMAP's `IterativeUndistortion`: solve x + d(x) = x0 for x by Newton
/// steps inside a trust region. The Jacobian of d is taken by central
/// differences (COLMAP uses forward-mode autodiff; both give the same fixed
/// point). Returns `None` when the iteration does not converge.
fn iterative_undistortion(model: CameraModel, k: &[f64], x0: (f64, f64)) -> Option<(f64, f64)> {
    const NUM_ITERATIONS: usize = 100;
    const MIN_STEP_SQUARED_NORM: f64 = 1e-10;
    const REL_STEP_RADIUS: f64 = 0.1;
    const STEP_RADIUS: f64 = 0.1;
    const H: f64 = 1e-7;
    let d = |u: f64, v: f64| additive_distortion(model, k, u, v).unwrap_or((0.0, 0.0));
    let (mut u, mut v) = x0;
    for _ in 0..NUM_ITERATIONS {
        let (du, dv) = d(u, v);
        let (a_u, a_v) = d(u + H, v);
        let (b_u, b_v) = d(u - H, v);
        let (c_u, c_v) = d(u, v + H);
        let (e_u, e_v) = d(u, v - H);
        let j00 = (a_u - b_u) / (2.0 * H) + 1.0;
        let j10 = (a_v - b_v) / (2.0 * H);
        let j01 = (c_u - e_u) / (2.0 * H);
        let j11 = (c_v - e_v) / (2.0 * H) + 1.0;
        let (ru, rv) = (u + du - x0.0, v + dv - x0.1);
        let det = j00 * j11 - j01 * j10;
        if det.abs() < f64::MIN_POSITIVE {
            return None;
        }
        let mut step = ((j11 * ru - j01 * rv) / det, (j00 * rv - j10 * ru) / det);
        let radius_sqr = ((u * u + v * v) * REL_STEP_RADIUS * REL_STEP_RADIUS).max(STEP_RADIUS * STEP_RADIUS);
        let step_sqr = step.0 * step.0 + step.1 * step.1;
        if step_sqr > radius_sqr {
            let scale = (radius_sqr / step_sqr).sqrt();
            step = (step.0 * scale, step.1 * scale);
        }
        u -= step.0;
        v -= step.1;
        if step.0 * step.0 + step.1 * step.1 < MIN_STEP_SQUARED_NORM {
            return Some((u, v));
        }
    }
    None
}

/// Normalised plane -> equidistant fisheye plane (theta = atan r).
fn fisheye_from_normal(u: f64, v: f64) -> (f64, f64) {
    let r = (u * u + v * v).sqrt();
    if r > f64::EPSILON {
        let s = r.atan() / r;
        (u * s, v * s)
    } else {
        (u, v)
    }
}

/// Equidistant fisheye plane -> normalised plane.
fn normal_from_fisheye(uu: f64, vv: f64) -> (f64, f64) {
    let theta = (uu * uu + vv * vv).sqrt();
    let theta_cos_theta = theta * theta.cos();
    if theta_cos_theta > f64::EPSILON {
        let s = theta.sin() / theta_cos_theta;
        (uu * s, vv * s)
    } else {
        (uu, vv)
    }
}

/// COLMAP's `ImgFromCam`: project camera point `uvw` to pixel coordinates.
pub(crate) fn img_from_cam(model: CameraModel, params: &[f64], uvw: [f64; 3], check_cheirality: bool) -> Option<[f64; 2]> {
    use CameraModel::*;
    let [u, v, w] = uvw;
    match model {
        Equirectangular => return equirectangular_img_from_cam(params, uvw),
        SimpleDivision | Division => return division_img_from_cam(model, params, uvw),
        _ => {}
    }
    if !projectable(w, check_cheirality) {
        return None;
    }
    let k = &params[model.extra_params_idxs()];
    let cam = intrinsics(model, params);
    let (mut x, mut y) = (u / w, v / w);
    match model {
        Fov => (x, y) = fov_distortion(k[0], x, y),
        Eucm => {
            let (alpha, beta) = (k[0], k[1]);
            let rho2 = beta * (u * u + v * v) + w * w;
            if rho2 < 0.0 {
                return None;
            }
            let den = alpha * rho2.sqrt() + (1.0 - alpha) * w;
            if !projectable(den, check_cheirality) {
                return None;
            }
            (x, y) = (u / den, v / den);
        }
        _ => {
            if model.is_fisheye() {
                (x, y) = fisheye_from_normal(x, y);
            }
            if let Some((dx, dy)) = additive_distortion(model, k, x, y) {
                (x, y) = (x + dx, y + dy);
            }
        }
    }
    Some(cam.to_image(x, y))
}

/// COLMAP's `CamFromImg`: lift pixel `xy` to the normalised camera plane.
pub(crate) fn cam_from_img(model: CameraModel, params: &[f64], xy: [f64; 2]) -> Option<[f64; 2]> {
    use CameraModel::*;
    if model == Equirectangular {
        return equirectangular_cam_from_img(params, xy);
    }
    let k = &params[model.extra_params_idxs()];
    let (u, v) = intrinsics(model, params).normalised(xy[0], xy[1]);
    let (u, v) = match model {
        Fov => fov_undistortion(k[0], u, v),
        SimpleDivision | Division => {
            let denom = 1.0 + k[0] * (u * u + v * v);
            (u / denom, v / denom)
        }
        Eucm => eucm_cam_from_img(k[0], k[1], u, v)?,
        _ => {
            let undistorted =
                if additive_distortion(model, k, u, v).is_some() { iterative_undistortion(model, k, (u, v))? } else { (u, v) };
            if model.is_fisheye() {
                normal_from_fisheye(undistorted.0, undistorted.1)
            } else {
                undistorted
            }
        }
    };
    Some([u, v])
}

/// FOV model (Devernay & Faugeras): r_d = atan(2 r tan(omega/2)) / omega,
/// with COLMAP's Taylor expansions near omega = 0 and r = 0.
fn fov_distortion(omega: f64, u: f64, v: f64) -> (f64, f64) {
    const EPS: f64 = 1e-4;
    let radius2 = u * u + v * v;
    let omega2 = omega * omega;
    let factor = if omega2 < EPS {
        omega2 * radius2 / 3.0 - omega2 / 12.0 + 1.0
    } else if radius2 < EPS {
        let t = (omega / 2.0).tan();
        -2.0 * t * (4.0 * radius2 * t * t - 3.0) / (3.0 * omega)
    } else {
        let radius = radius2.sqrt();
        (radius * 2.0 * (omega / 2.0).tan()).atan() / (radius * omega)
    };
    (u * factor, v * factor)
}

/// Inverse of [`fov_distortion`]: r = tan(r_d omega) / (2 tan(omega/2)).
fn fov_undistortion(omega: f64, u: f64, v: f64) -> (f64, f64) {
    const EPS: f64 = 1e-4;
    let radius2 = u * u + v * v;
    let omega2 = omega * omega;
    let factor = if omega2 < EPS {
        omega2 * radius2 / 3.0 - omega2 / 12.0 + 1.0
    } else if radius2 < EPS {
        omega * (omega2 * radius2 + 3.0) / (6.0 * (omega / 2.0).tan())
    } else {
        let radius = radius2.sqrt();
        (radius * omega).tan() / (radius * 2.0 * (omega / 2.0).tan())
    };
    (u * factor, v * factor)
}

/// Fitzgibbon's division model: the closed-form root of
/// rho k r^2 - w r + rho = 0.
fn division_img_from_cam(model: CameraModel, params: &[f64], [u, v, w]: [f64; 3]) -> Option<[f64; 2]> {
    let k = params[model.extra_params_idxs()][0];
    let rho = (u * u + v * v).sqrt();
    let disc_sq = w * w - 4.0 * rho * rho * k;
    if disc_sq < 0.0 {
        return None;
    }
    let r = 2.0 / (w + disc_sq.sqrt());
    Some(intrinsics(model, params).to_image(r * u, r * v))
}

/// Enhanced unified camera model (Khomutenko et al.), unprojection.
fn eucm_cam_from_img(alpha: f64, beta: f64, u: f64, v: f64) -> Option<(f64, f64)> {
    let r2 = u * u + v * v;
    let gamma = 1.0 - alpha;
    let radicand = 1.0 - (alpha - gamma) * beta * r2;
    if radicand < 0.0 {
        return None;
    }
    let helper_den = alpha * radicand.sqrt() + gamma;
    if helper_den < f64::EPSILON {
        return None;
    }
    let helper = (1.0 - alpha * alpha * beta * r2) / helper_den;
    if helper < f64::EPSILON {
        return None;
    }
    Some((u / helper, v / helper))
}

/// Equirectangular panorama: azimuth along x, elevation along y.
fn equirectangular_img_from_cam(params: &[f64], [u, v, w]: [f64; 3]) -> Option<[f64; 2]> {
    let (width, height) = (params[0], params[1]);
    let horizontal = (u * u + w * w).sqrt();
    if horizontal + v.abs() < f64::EPSILON {
        return None;
    }
    let theta = u.atan2(w);
    let phi = (-v).atan2(horizontal);
    Some([(theta / (2.0 * std::f64::consts::PI) + 0.5) * width, (0.5 - phi / std::f64::consts::PI) * height])
}

fn equirectangular_cam_from_img(params: &[f64], [x, y]: [f64; 2]) -> Option<[f64; 2]> {
    use std::f64::consts::PI;
    let (width, height) = (params[0], params[1]);
    let theta = 2.0 * PI * (x / width - 0.5);
    let phi = PI * (0.5 - y / height);
    let (rx, ry, rz) = (phi.cos() * theta.sin(), -phi.sin(), phi.cos() * theta.cos());
    if rz <= f64::EPSILON {
        return None;
    }
    Some([rx / rz, ry / rz])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parameters with moderate distortion for every model.
    fn distorted_params(model: CameraModel) -> Vec<f64> {
        let mut p = model.initial_params(500.0, 640, 480);
        let extra = model.extra_params_idxs();
        let values = [0.05, -0.02, 0.001, -0.002, 0.003, 0.01, 0.002, -0.001, 0.0005, 0.0002, 0.0001, -0.0001];
        for (slot, value) in p[extra].iter_mut().zip(values) {
            *slot += value;
        }
        if model == CameraModel::Eucm {
            p[4] = 0.6;
            p[5] = 1.1;
        }
        p
    }

    #[test]
    fn cam_from_img_inverts_img_from_cam_for_every_model() {
        for model in CameraModel::ALL {
            let params = distorted_params(model);
            for &(u, v) in &[(0.0, 0.0), (0.1, -0.2), (-0.3, 0.25), (0.4, 0.1)] {
                let xy = img_from_cam(model, &params, [u, v, 1.0], true).unwrap_or_else(|| panic!("{model} project"));
                let uv = cam_from_img(model, &params, xy).unwrap_or_else(|| panic!("{model} unproject"));
                assert!((uv[0] - u).abs() < 1e-6 && (uv[1] - v).abs() < 1e-6, "{model}: ({u},{v}) -> {xy:?} -> {uv:?}");
            }
        }
    }

    #[test]
    fn simple_radial_matches_hand_computation() {
        // f=100, c=(50,40), k=0.1: (0.2, 0.1) has r^2=0.05, scale 1.005.
        let xy = img_from_cam(CameraModel::SimpleRadial, &[100.0, 50.0, 40.0, 0.1], [0.4, 0.2, 2.0], true).unwrap();
        assert!((xy[0] - 70.1).abs() < 1e-12 && (xy[1] - 50.05).abs() < 1e-12, "{xy:?}");
        assert!(img_from_cam(CameraModel::SimpleRadial, &[100.0, 50.0, 40.0, 0.1], [0.4, 0.2, -2.0], true).is_none());
    }
}
