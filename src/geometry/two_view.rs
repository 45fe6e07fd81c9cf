//! COLMAP's two-view geometry estimation (`EstimateTwoViewGeometry`): which
//! models are fitted, how their inlier counts decide the configuration, watermark
//! detection and the relative pose.

use nalgebra::{Matrix3, Vector2, Vector3};
use rayon::prelude::*;

use super::camera::ImageToCamera;
use super::error::GeometryError;
use super::essential::{pose_from_essential, CamPoint, EssentialFivePoint};
use super::fundamental::{FundamentalEightPoint, FundamentalSevenPoint};
use super::homography::{pose_from_homography, HomographyEstimator};
use super::one_sided_focal::OneSidedFocalEstimator;
use super::pose::Rigid3;
use super::ransac::{LoRansac, RansacOptions, Report};
use super::shared_focal::{focal_is_identifiable, SharedFocalEstimator};
use super::watermark::{is_watermark, WatermarkOptions};

/// A match: keypoint index in image 1, keypoint index in image 2 (COLMAP's `FeatureMatch`).
pub type FeatureMatch = [u32; 2];

/// COLMAP's `TwoViewGeometry::ConfigurationType`, with its integer codes as stored
/// in the `two_view_geometries.config` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(i32)]
pub enum TwoViewConfig {
    /// Not estimated.
    Undefined = 0,
    /// No model with enough inliers.
    Degenerate = 1,
    /// Essential matrix, both cameras calibrated.
    Calibrated = 2,
    /// Fundamental matrix.
    Uncalibrated = 3,
    /// Homography of a planar scene (camera moved).
    Planar = 4,
    /// Homography of a pure rotation.
    Panoramic = 5,
    /// Homography, not told apart (relative pose not computed).
    PlanarOrPanoramic = 6,
    /// Pure image translation in the border: a watermark.
    Watermark = 7,
    /// Several models (see `multiple_models`).
    Multiple = 8,
    /// Calibrated camera rig (COLMAP's rig verification writes it; this
    /// estimator never returns it, but a database may hold it).
    CalibratedRig = 9,
}

impl TwoViewConfig {
    /// The integer COLMAP stores.
    pub fn code(self) -> i32 {
        self as i32
    }

    /// The configuration of a stored integer, if it is one.
    pub fn from_code(code: i32) -> Option<Self> {
        use TwoViewConfig::*;
        [Undefined, Degenerate, Calibrated, Uncalibrated, Planar, Panoramic, PlanarOrPanoramic, Watermark, Multiple, CalibratedRig]
            .into_iter()
            .find(|c| c.code() == code)
    }
}

/// COLMAP's `TwoViewGeometryOptions` (the fields this estimator implements).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometryOptions {
    /// Fewest inliers of a non-degenerate geometry.
    pub min_num_inliers: usize,
    /// Smallest inlier ratio of a calibrated geometry; disabled at 0.
    pub min_inlier_ratio: f64,
    /// E is trusted (CALIBRATED) when it has more than this fraction of F's inliers.
    pub min_e_f_inlier_ratio: f64,
    /// A homography with more than this fraction of E's / F's inliers means planar or panoramic.
    pub max_h_inlier_ratio: f64,
    /// Fraction of inliers in the border, following a translation, that makes a watermark.
    pub watermark_min_inlier_ratio: f64,
    /// Border width, as a fraction of the image diagonal.
    pub watermark_border_size: f64,
    /// Whether to look for watermarks.
    pub detect_watermark: bool,
    /// Whether watermark models are left out of multiple-model estimation.
    pub multiple_ignore_watermark: bool,
    /// Largest translation error (pixels) of a watermark inlier.
    pub watermark_detection_max_error: f64,
    /// Whether to compute `cam2_from_cam1` (and to tell PLANAR from PANORAMIC).
    pub compute_relative_pose: bool,
    /// Whether to fit models one after the other on the remaining matches.
    pub multiple_models: bool,
    /// LO-RANSAC settings shared by all models.
    pub ransac: RansacOptions,
}

impl Default for TwoViewGeometryOptions {
    fn default() -> Self {
        Self {
            min_num_inliers: 15,
            min_inlier_ratio: 0.0,
            min_e_f_inlier_ratio: 0.95,
            max_h_inlier_ratio: 0.8,
            watermark_min_inlier_ratio: 0.7,
            watermark_border_size: 0.1,
            detect_watermark: true,
            multiple_ignore_watermark: true,
            watermark_detection_max_error: 4.0,
            compute_relative_pose: false,
            multiple_models: false,
            ransac: RansacOptions::default(),
        }
    }
}

impl TwoViewGeometryOptions {
    /// COLMAP's `TwoViewGeometryOptions::Check`.
    pub fn check(&self) -> Result<(), GeometryError> {
        let unit = "must lie in [0, 1]";
        let ratios = [
            ("min_inlier_ratio", self.min_inlier_ratio),
            ("min_E_F_inlier_ratio", self.min_e_f_inlier_ratio),
            ("max_H_inlier_ratio", self.max_h_inlier_ratio),
            ("watermark_min_inlier_ratio", self.watermark_min_inlier_ratio),
            ("watermark_border_size", self.watermark_border_size),
            ("ransac.min_inlier_ratio", self.ransac.min_inlier_ratio),
            ("ransac.confidence", self.ransac.confidence),
        ];
        for (name, value) in ratios {
            if !(0.0..=1.0).contains(&value) {
                return Err(GeometryError::InvalidOption { name, value, reason: unit });
            }
        }
        let positive = [("ransac.max_error", self.ransac.max_error), ("watermark_detection_max_error", self.watermark_detection_max_error)];
        for (name, value) in positive {
            if value.is_nan() || value <= 0.0 {
                return Err(GeometryError::InvalidOption { name, value, reason: "must be positive" });
            }
        }
        if self.ransac.min_num_trials > self.ransac.max_num_trials {
            return Err(GeometryError::InvalidOption {
                name: "ransac.min_num_trials",
                value: self.ransac.min_num_trials as f64,
                reason: "must not exceed ransac.max_num_trials",
            });
        }
        Ok(())
    }

    fn watermark(&self) -> WatermarkOptions {
        WatermarkOptions {
            border_size: self.watermark_border_size,
            min_inlier_ratio: self.watermark_min_inlier_ratio,
            max_error: self.watermark_detection_max_error,
            ransac: self.ransac.clone(),
        }
    }
}

/// The verified geometry of an image pair (COLMAP's `TwoViewGeometry`).
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometry {
    /// The configuration.
    pub config: TwoViewConfig,
    /// Matches that are inliers of the chosen model.
    pub inlier_matches: Vec<FeatureMatch>,
    /// Fundamental matrix (pixels), `x2^T F x1 = 0`.
    pub f: Option<Matrix3<f64>>,
    /// Essential matrix (normalised coordinates).
    pub e: Option<Matrix3<f64>>,
    /// Homography (pixels), `x2 ~ H x1`.
    pub h: Option<Matrix3<f64>>,
    /// Relative pose, when `compute_relative_pose` and the configuration allows it.
    pub cam2_from_cam1: Option<Rigid3>,
}

impl TwoViewGeometry {
    /// A geometry with only a configuration (e.g. `Degenerate`) and no models.
    pub fn without_models(config: TwoViewConfig) -> Self {
        Self { config, inlier_matches: Vec::new(), f: None, e: None, h: None, cam2_from_cam1: None }
    }

    /// The same geometry seen from (image 2, image 1), as COLMAP's
    /// `TwoViewGeometry::Invert`: F and E transposed, H inverted, the pose
    /// inverted, match columns swapped.
    pub fn inverted(&self) -> TwoViewGeometry {
        TwoViewGeometry {
            config: self.config,
            inlier_matches: self.inlier_matches.iter().map(|&[a, b]| [b, a]).collect(),
            f: self.f.map(|f| f.transpose()),
            e: self.e.map(|e| e.transpose()),
            h: self.h.and_then(|h| h.try_inverse()),
            cam2_from_cam1: self.cam2_from_cam1.map(|p| p.inverse()),
        }
    }
}

/// Verifies `matches` between keypoints `points1` (pixels, image 1) and
/// `points2`: the essential matrix when both cameras have a prior focal length,
/// the pose and the other focal when one has, the shared-focal pose when both
/// images are of one camera without one, else the fundamental matrix, each
/// against a homography, as COLMAP 4.x does.
pub fn estimate_two_view_geometry(
    camera1: &impl ImageToCamera,
    points1: &[Vector2<f64>],
    camera2: &impl ImageToCamera,
    points2: &[Vector2<f64>],
    matches: &[FeatureMatch],
    options: &TwoViewGeometryOptions,
) -> Result<TwoViewGeometry, GeometryError> {
    options.check()?;
    check_matches(points1, points2, matches)?;
    if options.multiple_models {
        return Ok(estimate_multiple(camera1, points1, camera2, points2, matches, options));
    }
    Ok(estimate_single(camera1, points1, camera2, points2, matches, options))
}

fn check_matches(points1: &[Vector2<f64>], points2: &[Vector2<f64>], matches: &[FeatureMatch]) -> Result<(), GeometryError> {
    for (match_index, m) in matches.iter().enumerate() {
        for (image, keypoint, num_keypoints) in [(1u8, m[0], points1.len()), (2u8, m[1], points2.len())] {
            if keypoint as usize >= num_keypoints {
                return Err(GeometryError::MatchOutOfRange { match_index, image, keypoint, num_keypoints });
            }
        }
    }
    Ok(())
}

fn estimate_single(
    camera1: &impl ImageToCamera,
    points1: &[Vector2<f64>],
    camera2: &impl ImageToCamera,
    points2: &[Vector2<f64>],
    matches: &[FeatureMatch],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    if matches.len() < options.min_num_inliers {
        return TwoViewGeometry::without_models(TwoViewConfig::Degenerate);
    }
    let pair = MatchedPoints::new(points1, points2, matches);
    let shared_camera = camera1.camera_id().is_some() && camera1.camera_id() == camera2.camera_id();
    let mut geometry = if camera1.has_prior_focal_length() && camera2.has_prior_focal_length() {
        estimate_calibrated(camera1, camera2, &pair, options)
    } else if camera1.has_prior_focal_length() || camera2.has_prior_focal_length() {
        estimate_one_sided_focal(camera1, camera2, &pair, options)
    } else if shared_camera && !camera1.has_prior_focal_length() {
        estimate_shared_focal(camera1, &pair, options)
    } else {
        estimate_uncalibrated(&pair, options)
    };
    if let Some(mask) = geometry.chosen_mask.take() {
        if options.detect_watermark && is_watermark(camera1, &pair.pixels1, camera2, &pair.pixels2, &mask, &options.watermark()) {
            geometry.geometry.config = TwoViewConfig::Watermark;
        }
        if options.compute_relative_pose {
            // The rays of the estimated focal, not the camera's own guess (with
            // them, E from F is the estimated E), as COLMAP 4.x.
            let g = &mut geometry.geometry;
            match geometry.estimated_focal {
                EstimatedFocal::None => estimate_relative_pose(camera1, camera2, &pair, &mask, g),
                EstimatedFocal::Shared(focal) => {
                    let camera = camera1.with_focal_length(focal);
                    estimate_relative_pose(&camera, &camera, &pair, &mask, g);
                }
                EstimatedFocal::First(focal) => estimate_relative_pose(&camera1.with_focal_length(focal), camera2, &pair, &mask, g),
                EstimatedFocal::Second(focal) => estimate_relative_pose(camera1, &camera2.with_focal_length(focal), &pair, &mask, g),
            }
        }
    }
    geometry.geometry
}

/// The pixel coordinates of the matched keypoints, in match order.
struct MatchedPoints<'a> {
    matches: &'a [FeatureMatch],
    pixels1: Vec<Vector2<f64>>,
    pixels2: Vec<Vector2<f64>>,
}

impl<'a> MatchedPoints<'a> {
    /// The unit camera rays of the inliers in `mask`, through each image's camera.
    fn inlier_rays(
        &self,
        camera1: &impl ImageToCamera,
        camera2: &impl ImageToCamera,
        mask: &[bool],
    ) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let ray = |camera: &dyn Fn(Vector2<f64>) -> Vector2<f64>, p: &Vector2<f64>| camera(*p).push(1.0).normalize();
        let (c1, c2) = (|p| camera1.cam_from_img(p), |p| camera2.cam_from_img(p));
        let inliers = || self.pixels1.iter().zip(&self.pixels2).zip(mask).filter(|(_, &m)| m).map(|(pq, _)| pq);
        (inliers().map(|(p, _)| ray(&c1, p)).collect(), inliers().map(|(_, q)| ray(&c2, q)).collect())
    }

    fn new(points1: &[Vector2<f64>], points2: &[Vector2<f64>], matches: &'a [FeatureMatch]) -> Self {
        Self {
            matches,
            pixels1: matches.iter().map(|m| points1[m[0] as usize]).collect(),
            pixels2: matches.iter().map(|m| points2[m[1] as usize]).collect(),
        }
    }

    fn len(&self) -> usize {
        self.matches.len()
    }

    fn inliers(&self, mask: &[bool]) -> Vec<FeatureMatch> {
        self.matches.iter().zip(mask).filter(|(_, &inlier)| inlier).map(|(m, _)| *m).collect()
    }
}

/// A geometry before the watermark test and the pose, with the inlier mask of its chosen model.
struct Decided {
    geometry: TwoViewGeometry,
    chosen_mask: Option<Vec<bool>>,
    /// The focal length a focal path estimated, when its model won (and,
    /// shared, the focal is identifiable): COLMAP's `camera1`/`camera2` of the geometry.
    estimated_focal: EstimatedFocal,
}

/// Which cameras of a pair a focal path found the focal length of.
#[derive(Debug, Clone, Copy, PartialEq)]
enum EstimatedFocal {
    None,
    /// Both images' (one camera).
    Shared(f64),
    /// Image 1's (image 2's camera has a focal prior).
    First(f64),
    /// Image 2's.
    Second(f64),
}

impl Decided {
    fn degenerate(mut geometry: TwoViewGeometry) -> Self {
        geometry.config = TwoViewConfig::Degenerate;
        geometry.inlier_matches.clear();
        Self { geometry, chosen_mask: None, estimated_focal: EstimatedFocal::None }
    }
}

/// Parallel: undistortion and its Jacobian can cost as much as the E search
/// for distorted cameras, and lie on its critical path.
fn cam_points(camera: &impl ImageToCamera, pixels: &[Vector2<f64>]) -> Vec<CamPoint> {
    pixels
        .par_iter()
        .map(|&p| {
            let u = camera.cam_from_img(p);
            CamPoint::new(u.x, u.y, camera.cam_from_img_jacobian(p))
        })
        .collect()
}

fn estimate_essential(
    camera1: &impl ImageToCamera,
    camera2: &impl ImageToCamera,
    pair: &MatchedPoints,
    ransac: &RansacOptions,
) -> Report<Matrix3<f64>> {
    let (cam1, cam2) = (cam_points(camera1, &pair.pixels1), cam_points(camera2, &pair.pixels2));
    LoRansac::new(ransac, EssentialFivePoint::default(), EssentialFivePoint::default()).estimate(&cam1, &cam2)
}

fn estimate_fundamental(pair: &MatchedPoints, ransac: &RansacOptions) -> Report<Matrix3<f64>> {
    LoRansac::new(ransac, FundamentalSevenPoint, FundamentalEightPoint).estimate(&pair.pixels1, &pair.pixels2)
}

/// The homography, with its trial budget cut to the inlier ratio it must reach
/// to be chosen over `competitor_inliers` (COLMAP's budgeted H search).
fn estimate_homography(
    pair: &MatchedPoints,
    ransac: &RansacOptions,
    max_h_inlier_ratio: f64,
    competitor_inliers: usize,
) -> Report<Matrix3<f64>> {
    let needed_ratio = max_h_inlier_ratio * competitor_inliers as f64 / pair.len() as f64;
    let options = RansacOptions { min_inlier_ratio: ransac.min_inlier_ratio.max(needed_ratio), ..ransac.clone() };
    LoRansac::new(&options, HomographyEstimator, HomographyEstimator).estimate(&pair.pixels1, &pair.pixels2)
}

fn usable(report: &Report<Matrix3<f64>>, min_num_inliers: usize) -> bool {
    report.success && report.support.num_inliers >= min_num_inliers
}

fn ratio(a: &Report<Matrix3<f64>>, b: &Report<Matrix3<f64>>) -> f64 {
    a.support.num_inliers as f64 / b.support.num_inliers as f64
}

/// COLMAP's `EstimateCalibratedTwoViewGeometry`: E, F and H; E wins when it keeps
/// nearly all of F's inliers, H when it explains nearly as many as the winner.
fn estimate_calibrated(
    camera1: &impl ImageToCamera,
    camera2: &impl ImageToCamera,
    pair: &MatchedPoints,
    options: &TwoViewGeometryOptions,
) -> Decided {
    let mut ransac = options.ransac.clone();
    if options.min_inlier_ratio > 0.0 {
        ransac.min_inlier_ratio = options.min_inlier_ratio;
    }
    // E and F are independent; H's trial budget needs both inlier counts.
    let (e_report, f_report) = rayon::join(|| estimate_essential(camera1, camera2, pair, &ransac), || estimate_fundamental(pair, &ransac));
    let competitor = e_report.support.num_inliers.min(f_report.support.num_inliers);
    let h_report = estimate_homography(pair, &ransac, options.max_h_inlier_ratio, competitor);
    let mut geometry = TwoViewGeometry::without_models(TwoViewConfig::Undefined);
    geometry.e = e_report.model;
    geometry.f = f_report.model;
    geometry.h = h_report.model;

    let min = options.min_num_inliers;
    let all_failed = !e_report.success && !f_report.success && !h_report.success;
    let all_few = [&e_report, &f_report, &h_report].iter().all(|r| r.support.num_inliers < min);
    if all_failed || all_few {
        return Decided::degenerate(geometry);
    }
    let (config, chosen) =
        if e_report.success && ratio(&e_report, &f_report) > options.min_e_f_inlier_ratio && e_report.support.num_inliers >= min {
            let best = if e_report.support.num_inliers >= f_report.support.num_inliers { &e_report } else { &f_report };
            if ratio(&h_report, &e_report) > options.max_h_inlier_ratio {
                let chosen = if h_report.support.num_inliers > best.support.num_inliers { &h_report } else { best };
                (TwoViewConfig::PlanarOrPanoramic, chosen)
            } else {
                (TwoViewConfig::Calibrated, best)
            }
        } else if usable(&f_report, min) {
            if ratio(&h_report, &f_report) > options.max_h_inlier_ratio {
                let chosen = if h_report.support.num_inliers > f_report.support.num_inliers { &h_report } else { &f_report };
                (TwoViewConfig::PlanarOrPanoramic, chosen)
            } else {
                (TwoViewConfig::Uncalibrated, &f_report)
            }
        } else if usable(&h_report, min) {
            (TwoViewConfig::PlanarOrPanoramic, &h_report)
        } else {
            return Decided::degenerate(geometry);
        };
    let num_inliers = chosen.support.num_inliers;
    let mask = chosen.inlier_mask.clone();
    geometry.config = config;
    geometry.inlier_matches = pair.inliers(&mask);
    if options.min_inlier_ratio > 0.0 && (num_inliers as f64 / pair.len() as f64) < options.min_inlier_ratio {
        return Decided::degenerate(geometry);
    }
    Decided { geometry, chosen_mask: Some(mask), estimated_focal: EstimatedFocal::None }
}

/// COLMAP's `EstimateUncalibratedTwoViewGeometry`: F against H.
fn estimate_uncalibrated(pair: &MatchedPoints, options: &TwoViewGeometryOptions) -> Decided {
    let f_report = estimate_fundamental(pair, &options.ransac);
    let h_report = estimate_homography(pair, &options.ransac, options.max_h_inlier_ratio, f_report.support.num_inliers);
    let mut geometry = TwoViewGeometry::without_models(TwoViewConfig::Undefined);
    geometry.f = f_report.model;
    geometry.h = h_report.model;
    let min = options.min_num_inliers;
    if (!f_report.success && !h_report.success) || (f_report.support.num_inliers < min && h_report.support.num_inliers < min) {
        return Decided::degenerate(geometry);
    }
    let (config, chosen) = if ratio(&h_report, &f_report) > options.max_h_inlier_ratio {
        let chosen = if h_report.support.num_inliers >= f_report.support.num_inliers { &h_report } else { &f_report };
        (TwoViewConfig::PlanarOrPanoramic, chosen)
    } else {
        (TwoViewConfig::Uncalibrated, &f_report)
    };
    let mask = chosen.inlier_mask.clone();
    geometry.config = config;
    geometry.inlier_matches = pair.inliers(&mask);
    Decided { geometry, chosen_mask: Some(mask), estimated_focal: EstimatedFocal::None }
}

/// COLMAP 4.x's `EstimateSharedFocalTwoViewGeometry`, for two images of one
/// camera without a focal prior: the shared-focal pose against H.
/// UNCALIBRATED when the pose wins, with its E and the F it implies.
fn estimate_shared_focal(camera: &impl ImageToCamera, pair: &MatchedPoints, options: &TwoViewGeometryOptions) -> Decided {
    let principal_point = principal_point(camera);
    let centred = |pixels: &[Vector2<f64>]| -> Vec<Vector2<f64>> { pixels.iter().map(|p| p - principal_point).collect() };
    let (x, y) = (centred(&pair.pixels1), centred(&pair.pixels2));
    let estimate = |ransac: &RansacOptions| LoRansac::new(ransac, SharedFocalEstimator, SharedFocalEstimator).estimate(&x, &y);
    focal_path(pair, options, estimate, |geometry, mask, model| {
        let k_inv = focal_calibration(principal_point, model.focal).try_inverse().unwrap_or_else(Matrix3::identity);
        geometry.e = Some(model.e);
        geometry.f = Some(k_inv.transpose() * model.e * k_inv);
        // A focal the pose cannot determine is dropped with its E, as COLMAP
        // does: the pair is then a plain uncalibrated one (F stays).
        let estimated = camera.with_focal_length(model.focal);
        let (rays1, rays2) = pair.inlier_rays(&estimated, &estimated, mask);
        let identifiable =
            pose_from_essential(&model.e, &rays1, &rays2).is_some_and(|(pose, valid)| !valid.is_empty() && focal_is_identifiable(&pose));
        if identifiable {
            EstimatedFocal::Shared(model.focal)
        } else {
            geometry.e = None;
            EstimatedFocal::None
        }
    })
}

/// COLMAP 4.x's `EstimateOneSidedFocalTwoViewGeometry`, for a pair of which
/// exactly one camera has a focal prior: the pose and the other camera's
/// focal against H, UNCALIBRATED with E and F when the pose wins. It
/// estimates with the uncalibrated image first, as COLMAP does (the
/// geometry is inverted back when that is image 2).
fn estimate_one_sided_focal(
    camera1: &impl ImageToCamera,
    camera2: &impl ImageToCamera,
    pair: &MatchedPoints,
    options: &TwoViewGeometryOptions,
) -> Decided {
    if !camera1.has_prior_focal_length() {
        return estimate_one_sided_focal_first(camera1, camera2, pair, options);
    }
    let swapped_matches: Vec<FeatureMatch> = pair.matches.iter().map(|&[a, b]| [b, a]).collect();
    let swapped = MatchedPoints { matches: &swapped_matches, pixels1: pair.pixels2.clone(), pixels2: pair.pixels1.clone() };
    let mut decided = estimate_one_sided_focal_first(camera2, camera1, &swapped, options);
    decided.geometry = decided.geometry.inverted();
    if let EstimatedFocal::First(focal) = decided.estimated_focal {
        decided.estimated_focal = EstimatedFocal::Second(focal);
    }
    decided
}

/// The one-sided path with image 1 the uncalibrated one.
fn estimate_one_sided_focal_first(
    uncalibrated: &impl ImageToCamera,
    calibrated: &impl ImageToCamera,
    pair: &MatchedPoints,
    options: &TwoViewGeometryOptions,
) -> Decided {
    let principal_point = principal_point(uncalibrated);
    let x: Vec<Vector2<f64>> = pair.pixels1.iter().map(|p| p - principal_point).collect();
    let y = cam_points(calibrated, &pair.pixels2);
    let estimate = |ransac: &RansacOptions| LoRansac::new(ransac, OneSidedFocalEstimator, OneSidedFocalEstimator).estimate(&x, &y);
    focal_path(pair, options, estimate, |geometry, _, model| {
        let k1_inv = focal_calibration(principal_point, model.focal).try_inverse().unwrap_or_else(Matrix3::identity);
        let k2_inv = calibrated.calibration_matrix().try_inverse().unwrap_or_else(Matrix3::identity);
        geometry.e = Some(model.e);
        geometry.f = Some(k2_inv.transpose() * model.e * k1_inv);
        EstimatedFocal::First(model.focal)
    })
}

/// What the focal paths share: the pose model of `estimate` against H
/// ([`pose_or_homography`]), `finish` writing a winning model into the
/// geometry and saying which focal it estimated, and the inlier-ratio test.
fn focal_path<M: Clone>(
    pair: &MatchedPoints,
    options: &TwoViewGeometryOptions,
    estimate: impl FnOnce(&RansacOptions) -> Report<M>,
    finish: impl FnOnce(&mut TwoViewGeometry, &[bool], M) -> EstimatedFocal,
) -> Decided {
    let ransac = focal_path_ransac(options);
    let report = estimate(&ransac);
    let mut geometry = TwoViewGeometry::without_models(TwoViewConfig::Undefined);
    let Some((mask, model)) = pose_or_homography(pair, options, &ransac, report, &mut geometry) else {
        return Decided::degenerate(geometry);
    };
    let estimated_focal = model.map_or(EstimatedFocal::None, |model| finish(&mut geometry, &mask, model));
    if options.min_inlier_ratio > 0.0 && (geometry.inlier_matches.len() as f64 / pair.len() as f64) < options.min_inlier_ratio {
        return Decided::degenerate(geometry);
    }
    Decided { geometry, chosen_mask: Some(mask), estimated_focal }
}

/// The focal paths' RANSAC options: `min_inlier_ratio`, where set, replaces RANSAC's own.
fn focal_path_ransac(options: &TwoViewGeometryOptions) -> RansacOptions {
    let mut ransac = options.ransac.clone();
    if options.min_inlier_ratio > 0.0 {
        ransac.min_inlier_ratio = options.min_inlier_ratio;
    }
    ransac
}

fn principal_point(camera: &impl ImageToCamera) -> Vector2<f64> {
    let k = camera.calibration_matrix();
    Vector2::new(k[(0, 2)], k[(1, 2)])
}

fn focal_calibration(principal_point: Vector2<f64>, focal: f64) -> Matrix3<f64> {
    Matrix3::new(focal, 0.0, principal_point.x, 0.0, focal, principal_point.y, 0.0, 0.0, 1.0)
}

/// The focal paths' choice between their pose model (`report`) and a
/// homography, as COLMAP 4.x makes it, written into `geometry` (H, the
/// configuration, the inliers): the pose (UNCALIBRATED; its model is
/// returned) when it has enough inliers and H explains at most
/// `max_h_inlier_ratio` of them, else H with enough inliers
/// (PLANAR_OR_PANORAMIC), else none (DEGENERATE).
fn pose_or_homography<M: Clone>(
    pair: &MatchedPoints,
    options: &TwoViewGeometryOptions,
    ransac: &RansacOptions,
    report: Report<M>,
    geometry: &mut TwoViewGeometry,
) -> Option<(Vec<bool>, Option<M>)> {
    let h_report = estimate_homography(pair, ransac, options.max_h_inlier_ratio, report.support.num_inliers);
    geometry.h = h_report.model;
    let (min, pose_inliers, h_inliers) = (options.min_num_inliers, report.support.num_inliers, h_report.support.num_inliers);
    if (!report.success && !h_report.success) || (pose_inliers < min && h_inliers < min) {
        return None;
    }
    let (config, mask, model) =
        if report.success && pose_inliers >= min && h_inliers as f64 / pose_inliers as f64 <= options.max_h_inlier_ratio {
            (TwoViewConfig::Uncalibrated, report.inlier_mask, report.model)
        } else if h_report.success && h_inliers >= min {
            (TwoViewConfig::PlanarOrPanoramic, h_report.inlier_mask, None)
        } else {
            return None;
        };
    geometry.config = config;
    geometry.inlier_matches = pair.inliers(&mask);
    Some((mask, model))
}

/// Translations shorter than this (squared) mean a pure rotation (COLMAP's `1e-12`).
const MIN_SQUARED_TRANSLATION: f64 = 1e-12;

/// COLMAP's `EstimateTwoViewGeometryPose`: decomposes the model of the
/// configuration on the inlier rays; resolves PLANAR_OR_PANORAMIC.
fn estimate_relative_pose(
    camera1: &impl ImageToCamera,
    camera2: &impl ImageToCamera,
    pair: &MatchedPoints,
    mask: &[bool],
    geometry: &mut TwoViewGeometry,
) {
    let (rays1, rays2) = pair.inlier_rays(camera1, camera2, mask);
    if rays1.is_empty() {
        return;
    }
    let (k1, k2) = (camera1.calibration_matrix(), camera2.calibration_matrix());
    let essential = match geometry.config {
        TwoViewConfig::Calibrated => geometry.e,
        TwoViewConfig::Uncalibrated => geometry.f.map(|f| k2.transpose() * f * k1),
        TwoViewConfig::Planar | TwoViewConfig::Panoramic | TwoViewConfig::PlanarOrPanoramic => {
            let Some(h) = geometry.h else { return };
            let Some((pose, points)) = pose_from_homography(&h, &k1, &k2, &rays1, &rays2) else { return };
            if geometry.config == TwoViewConfig::PlanarOrPanoramic {
                geometry.config = if pose.translation.vector.norm_squared() < MIN_SQUARED_TRANSLATION {
                    TwoViewConfig::Panoramic
                } else {
                    TwoViewConfig::Planar
                };
            }
            if geometry.config == TwoViewConfig::Planar && points.is_empty() {
                return;
            }
            geometry.cam2_from_cam1 = Some(pose);
            return;
        }
        _ => return,
    };
    let Some(e) = essential else { return };
    if let Some((pose, valid)) = pose_from_essential(&e, &rays1, &rays2) {
        if !valid.is_empty() {
            geometry.cam2_from_cam1 = Some(pose);
        }
    }
}

/// COLMAP's `EstimateMultipleTwoViewGeometries`: fits geometries one after the
/// other, each on the matches the previous ones left out.
fn estimate_multiple(
    camera1: &impl ImageToCamera,
    points1: &[Vector2<f64>],
    camera2: &impl ImageToCamera,
    points2: &[Vector2<f64>],
    matches: &[FeatureMatch],
    options: &TwoViewGeometryOptions,
) -> TwoViewGeometry {
    let mut remaining = matches.to_vec();
    let mut geometries = Vec::new();
    loop {
        let geometry = estimate_single(camera1, points1, camera2, points2, &remaining, options);
        if geometry.config == TwoViewConfig::Degenerate {
            break;
        }
        let inliers: std::collections::HashSet<FeatureMatch> = geometry.inlier_matches.iter().copied().collect();
        remaining.retain(|m| !inliers.contains(m));
        if !(options.multiple_ignore_watermark && geometry.config == TwoViewConfig::Watermark) {
            geometries.push(geometry);
        }
    }
    match geometries.len() {
        0 => TwoViewGeometry::without_models(TwoViewConfig::Degenerate),
        1 => geometries.remove(0),
        _ => {
            let mut multiple = TwoViewGeometry::without_models(TwoViewConfig::Multiple);
            multiple.inlier_matches = geometries.into_iter().flat_map(|g| g.inlier_matches).collect();
            multiple
        }
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Translation3, UnitQuaternion};

    use super::*;

    #[test]
    fn inverting_twice_is_identity() {
        let g = TwoViewGeometry {
            config: TwoViewConfig::Calibrated,
            inlier_matches: vec![[1, 2], [3, 4]],
            f: Some(Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)),
            e: None,
            h: Some(Matrix3::new(2.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0)),
            cam2_from_cam1: Some(Rigid3::from_parts(Translation3::new(1.0, 2.0, 3.0), UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3))),
        };
        let inv = g.inverted();
        assert_eq!(inv.inlier_matches, vec![[2, 1], [4, 3]]);
        let back = inv.inverted();
        assert!((back.h.unwrap() - g.h.unwrap()).norm() < 1e-12);
        let pose = back.cam2_from_cam1.unwrap();
        assert!((pose.translation.vector - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn configurations_are_colmaps_codes() {
        assert_eq!(TwoViewConfig::from_code(9), Some(TwoViewConfig::CalibratedRig));
        assert_eq!(TwoViewConfig::from_code(8), Some(TwoViewConfig::Multiple));
        assert_eq!(TwoViewConfig::from_code(10), None);
        assert_eq!(TwoViewConfig::from_code(-1), None);
    }
}
