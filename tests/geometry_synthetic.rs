//! Two-view geometry on synthetic scenes with a known pose: 1 px noise, 20-40 %
//! outliers; planar scenes, pure rotations, watermarks and degenerate inputs.

use nalgebra::{Vector2, Vector3};
use rdd_colmap::geometry::shared_focal::focal_is_identifiable;
use rdd_colmap::geometry::{
    estimate_two_view_geometry, GeometryError, SimpleRadialCamera, TwoViewConfig, TwoViewGeometry, TwoViewGeometryOptions,
};
use rdd_colmap::synthetic::{SceneKind, TwoViewScene, TwoViewSpec};

fn with_pose() -> TwoViewGeometryOptions {
    TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() }
}

fn verify(scene: &TwoViewScene, options: &TwoViewGeometryOptions) -> TwoViewGeometry {
    estimate_two_view_geometry(&scene.camera1, &scene.points1, &scene.camera2, &scene.points2, &scene.matches, options)
        .expect("valid input")
}

/// (recall of the true inliers, fraction of the found inliers that are true).
fn inlier_quality(scene: &TwoViewScene, geometry: &TwoViewGeometry) -> (f64, f64) {
    let true_found = geometry.inlier_matches.iter().filter(|m| scene.is_inlier[m[0] as usize]).count();
    let num_true = scene.is_inlier.iter().filter(|&&b| b).count();
    (true_found as f64 / num_true as f64, true_found as f64 / geometry.inlier_matches.len().max(1) as f64)
}

/// (rotation error, translation direction error) in degrees.
fn pose_errors(scene: &TwoViewScene, geometry: &TwoViewGeometry) -> (f64, f64) {
    let pose = geometry.cam2_from_cam1.expect("relative pose");
    let rotation = pose.rotation.angle_to(&scene.cam2_from_cam1.rotation).to_degrees();
    let (t, truth) = (pose.translation.vector, scene.cam2_from_cam1.translation.vector);
    let translation = if truth.norm() == 0.0 { 0.0 } else { t.normalize().dot(&truth.normalize()).clamp(-1.0, 1.0).acos().to_degrees() };
    (rotation, translation)
}

#[test]
fn calibrated_scenes_recover_the_pose_within_a_tenth_of_a_degree() {
    for (seed, outliers) in [(1, 200), (2, 300), (3, 400), (4, 250)] {
        let scene = TwoViewScene::generate(&TwoViewSpec { seed, num_inliers: 1500, num_outliers: outliers * 15 / 6, ..Default::default() });
        let geometry = verify(&scene, &with_pose());
        assert_eq!(geometry.config, TwoViewConfig::Calibrated, "seed {seed}");
        let (recall, precision) = inlier_quality(&scene, &geometry);
        assert!(recall > 0.97 && precision > 0.97, "seed {seed}: recall {recall}, precision {precision}");
        let (rotation, translation) = pose_errors(&scene, &geometry);
        eprintln!("seed {seed}: {} inliers, recall {recall:.3}, precision {precision:.3}, rotation {rotation:.4} deg, translation {translation:.4} deg", geometry.inlier_matches.len());
        assert!(rotation < 0.1 && translation < 0.1, "seed {seed}: rotation {rotation} deg, translation {translation} deg");
        assert!(geometry.e.is_some() && geometry.f.is_some() && geometry.h.is_some());
    }
}

#[test]
fn uncalibrated_scenes_give_a_fundamental_matrix() {
    for seed in [5, 6] {
        let scene = TwoViewScene::generate(&TwoViewSpec { seed, has_prior_focal_length: false, ..Default::default() });
        let geometry = verify(&scene, &with_pose());
        assert_eq!(geometry.config, TwoViewConfig::Uncalibrated, "seed {seed}");
        let (recall, precision) = inlier_quality(&scene, &geometry);
        assert!(recall > 0.97 && precision > 0.97, "seed {seed}: recall {recall}, precision {precision}");
        // The true inliers satisfy F within the noise.
        let f = geometry.f.expect("F");
        let errors: Vec<f64> = (0..scene.matches.len())
            .filter(|&i| scene.is_inlier[i])
            .map(|i| rdd_colmap::geometry::fundamental::sampson_error_squared(&f, &scene.points1[i], &scene.points2[i]).sqrt())
            .collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        assert!(mean < 1.5, "seed {seed}: mean Sampson error of true inliers {mean} px");
        // With the true focal length the pose follows from F.
        let (rotation, _) = pose_errors(&scene, &geometry);
        assert!(rotation < 0.5, "seed {seed}: rotation {rotation} deg");
    }
}

/// A general scene without a focal prior whose true pose fixes a shared
/// focal clearly: optical axes skew (the sine of the baseline's angle to
/// their plane) well above COLMAP's 0.05.
fn scene_with_skew_axes() -> TwoViewScene {
    (0..200)
        .map(|seed| TwoViewScene::generate(&TwoViewSpec { seed, has_prior_focal_length: false, ..Default::default() }))
        .find(|scene| {
            let pose = &scene.cam2_from_cam1;
            let axis2 = pose.rotation.inverse() * Vector3::z();
            pose.inverse().translation.vector.normalize().dot(&Vector3::z().cross(&axis2)).abs() > 0.2
        })
        .expect("a seed with skew optical axes")
}

fn verified_with_ids(scene: &TwoViewScene, focal_scale: f64, ids: [Option<u32>; 2]) -> TwoViewGeometry {
    let camera = |c: &SimpleRadialCamera, id| SimpleRadialCamera { camera_id: id, focal_length: c.focal_length * focal_scale, ..c.clone() };
    let (camera1, camera2) = (camera(&scene.camera1, ids[0]), camera(&scene.camera2, ids[1]));
    estimate_two_view_geometry(&camera1, &scene.points1, &camera2, &scene.points2, &scene.matches, &with_pose()).expect("valid")
}

#[test]
fn one_shared_camera_takes_the_shared_focal_path_two_cameras_do_not() {
    let scene = scene_with_skew_axes();
    for (ids, shared) in [([Some(1), Some(1)], true), ([Some(1), Some(2)], false), ([None, None], false)] {
        let geometry = verified_with_ids(&scene, 1.0, ids);
        assert_eq!(geometry.config, TwoViewConfig::Uncalibrated, "{ids:?}");
        let (recall, precision) = inlier_quality(&scene, &geometry);
        assert!(recall > 0.97 && precision > 0.97, "{ids:?}: recall {recall}, precision {precision}");
        // Only the shared-focal path has an essential matrix without a focal prior.
        assert_eq!(geometry.e.is_some(), shared, "{ids:?}");
        let (rotation, _) = pose_errors(&scene, &geometry);
        assert!(rotation < 0.5, "{ids:?}: rotation {rotation} deg");
    }
}

/// The cameras' focal guessed 30% long (as a default guess without EXIF
/// may be): one shared camera's pose comes from the focal the shared-focal
/// path estimates, two cameras' from F and the guess.
#[test]
fn a_shared_cameras_pose_comes_from_its_estimated_focal() {
    let scene = scene_with_skew_axes();
    let shared = pose_errors(&scene, &verified_with_ids(&scene, 1.3, [Some(1), Some(1)]));
    let separate = pose_errors(&scene, &verified_with_ids(&scene, 1.3, [Some(1), Some(2)]));
    assert!(shared.0 < 0.5 && shared.1 < 2.0, "shared camera: rotation {} deg, translation {} deg", shared.0, shared.1);
    assert!(separate.0 > 2.0 * shared.0 || separate.1 > 2.0 * shared.1, "two cameras, the guess: {separate:?}; shared: {shared:?}");
}

/// One camera with its focal as a prior, the other's guessed 30% long
/// without one, in either order: the one-sided path estimates the other
/// focal (UNCALIBRATED with E), and the pose from it beats F's with the guess.
#[test]
fn one_focal_prior_takes_the_one_sided_path_whose_pose_uses_the_estimated_focal() {
    let scene = TwoViewScene::generate(&TwoViewSpec { seed: 7, has_prior_focal_length: false, ..Default::default() });
    let known = SimpleRadialCamera { has_prior_focal_length: true, camera_id: Some(1), ..scene.camera1.clone() };
    let guessed = SimpleRadialCamera { focal_length: scene.camera2.focal_length * 1.3, camera_id: Some(2), ..scene.camera2.clone() };
    let guessed_first = SimpleRadialCamera { camera_id: Some(1), ..guessed.clone() };
    let known_second = SimpleRadialCamera { camera_id: Some(2), ..known.clone() };
    let verified = |c1: &SimpleRadialCamera, c2: &SimpleRadialCamera| {
        estimate_two_view_geometry(c1, &scene.points1, c2, &scene.points2, &scene.matches, &with_pose()).expect("valid")
    };
    let plain_f = pose_errors(&scene, &verified(&guessed_first, &SimpleRadialCamera { camera_id: Some(2), ..guessed.clone() }));
    for (name, geometry) in [("image 2 unknown", verified(&known, &guessed)), ("image 1 unknown", verified(&guessed_first, &known_second))]
    {
        assert_eq!(geometry.config, TwoViewConfig::Uncalibrated, "{name}");
        assert!(geometry.e.is_some() && geometry.f.is_some(), "{name}: E {:?}", geometry.e);
        let (recall, precision) = inlier_quality(&scene, &geometry);
        assert!(recall > 0.97 && precision > 0.97, "{name}: recall {recall}, precision {precision}");
        let one_sided = pose_errors(&scene, &geometry);
        assert!(one_sided.0 < 0.5 && one_sided.1 < 2.0, "{name}: rotation {} deg, translation {} deg", one_sided.0, one_sided.1);
        assert!(
            plain_f.0 > 2.0 * one_sided.0 || plain_f.1 > 2.0 * one_sided.1,
            "{name}: F and the guess {plain_f:?}; one-sided {one_sided:?}"
        );
    }
}

/// Where the true pose leaves the focal undetermined (COLMAP's test on the
/// optical axes), the shared-focal path keeps F and drops its E and focal.
#[test]
fn an_unidentifiable_focal_leaves_a_plain_uncalibrated_pair() {
    let scene = (0..200)
        .map(|seed| TwoViewScene::generate(&TwoViewSpec { seed, has_prior_focal_length: false, ..Default::default() }))
        .find(|scene| !focal_is_identifiable(&scene.cam2_from_cam1))
        .expect("a seed with an unidentifiable focal");
    let geometry = verified_with_ids(&scene, 1.0, [Some(1), Some(1)]);
    assert_eq!(geometry.config, TwoViewConfig::Uncalibrated);
    assert!(geometry.e.is_none() && geometry.f.is_some(), "E {:?}", geometry.e);
    let (rotation, _) = pose_errors(&scene, &geometry);
    assert!(rotation < 0.5, "rotation {rotation} deg");
}

#[test]
fn planar_scene_is_planar_with_its_pose() {
    for (seed, calibrated) in [(7, true), (8, false)] {
        let scene = TwoViewScene::generate(&TwoViewSpec {
            seed,
            kind: SceneKind::Planar,
            has_prior_focal_length: calibrated,
            ..Default::default()
        });
        let geometry = verify(&scene, &with_pose());
        assert_eq!(geometry.config, TwoViewConfig::Planar, "seed {seed}");
        let (recall, precision) = inlier_quality(&scene, &geometry);
        assert!(recall > 0.97 && precision > 0.97, "seed {seed}: recall {recall}, precision {precision}");
        let (rotation, translation) = pose_errors(&scene, &geometry);
        assert!(rotation < 0.5 && translation < 2.0, "seed {seed}: rotation {rotation} deg, translation {translation} deg");
    }
}

#[test]
fn planar_or_panoramic_without_the_pose() {
    let scene = TwoViewScene::generate(&TwoViewSpec { seed: 9, kind: SceneKind::Planar, ..Default::default() });
    let geometry = verify(&scene, &TwoViewGeometryOptions::default());
    assert_eq!(geometry.config, TwoViewConfig::PlanarOrPanoramic);
    assert!(geometry.cam2_from_cam1.is_none());
}

#[test]
fn pure_rotation_is_panoramic() {
    for (seed, calibrated) in [(10, true), (11, false)] {
        let scene = TwoViewScene::generate(&TwoViewSpec {
            seed,
            kind: SceneKind::Rotation,
            noise_px: 0.5,
            has_prior_focal_length: calibrated,
            ..Default::default()
        });
        let geometry = verify(&scene, &with_pose());
        assert_eq!(geometry.config, TwoViewConfig::Panoramic, "seed {seed}");
        let (rotation, _) = pose_errors(&scene, &geometry);
        assert!(rotation < 0.1, "seed {seed}: rotation {rotation} deg");
        assert_eq!(geometry.cam2_from_cam1.unwrap().translation.vector.norm(), 0.0);
    }
}

#[test]
fn identical_border_points_are_a_watermark() {
    let camera = SimpleRadialCamera::pinhole(1000, 800, 900.0, true);
    // A logo in the bottom-left corner, at the same pixels in both images.
    let points: Vec<Vector2<f64>> = (0..200).map(|i| Vector2::new(20.0 + (i % 20) as f64 * 4.0, 730.0 + (i / 20) as f64 * 5.0)).collect();
    let matches: Vec<[u32; 2]> = (0..200).map(|i| [i, i]).collect();
    let geometry = estimate_two_view_geometry(&camera, &points, &camera, &points, &matches, &with_pose()).unwrap();
    assert_eq!(geometry.config, TwoViewConfig::Watermark);
    assert_eq!(geometry.inlier_matches.len(), 200);
    let no_detection = TwoViewGeometryOptions { detect_watermark: false, ..Default::default() };
    let geometry = estimate_two_view_geometry(&camera, &points, &camera, &points, &matches, &no_detection).unwrap();
    assert_ne!(geometry.config, TwoViewConfig::Watermark);
}

#[test]
fn too_few_or_random_matches_are_degenerate() {
    let few = TwoViewScene::generate(&TwoViewSpec { seed: 12, num_inliers: 14, num_outliers: 0, ..Default::default() });
    let geometry = verify(&few, &TwoViewGeometryOptions::default());
    assert_eq!(geometry.config, TwoViewConfig::Degenerate);
    assert!(geometry.inlier_matches.is_empty());

    let random = TwoViewScene::generate(&TwoViewSpec { seed: 13, num_inliers: 0, num_outliers: 300, ..Default::default() });
    for calibrated in [true, false] {
        let mut scene = random.clone();
        scene.camera1.has_prior_focal_length = calibrated;
        scene.camera2.has_prior_focal_length = calibrated;
        let geometry = verify(&scene, &TwoViewGeometryOptions::default());
        // 300 random matches leave at most chance inliers, which COLMAP's rule
        // (>= 15) may still accept; such geometries keep very few matches.
        assert!(
            geometry.config == TwoViewConfig::Degenerate || geometry.inlier_matches.len() < 60,
            "calibrated {calibrated}: {:?} with {} inliers",
            geometry.config,
            geometry.inlier_matches.len()
        );
    }
}

#[test]
fn out_of_range_match_is_an_error() {
    let scene = TwoViewScene::generate(&TwoViewSpec { seed: 14, num_inliers: 30, num_outliers: 0, ..Default::default() });
    let mut matches = scene.matches.clone();
    matches[3] = [3, 999];
    let result = estimate_two_view_geometry(&scene.camera1, &scene.points1, &scene.camera2, &scene.points2, &matches, &Default::default());
    assert_eq!(result, Err(GeometryError::MatchOutOfRange { match_index: 3, image: 2, keypoint: 999, num_keypoints: 30 }));
}

#[test]
fn seeded_estimation_is_reproducible() {
    let scene = TwoViewScene::generate(&TwoViewSpec { seed: 15, ..Default::default() });
    let options = with_pose();
    assert_eq!(verify(&scene, &options), verify(&scene, &options));
}

#[test]
fn multiple_models_collect_two_motions() {
    // Two independent rigid motions in the same pair (say a car and the street).
    let a = TwoViewScene::generate(&TwoViewSpec { seed: 16, num_inliers: 400, num_outliers: 0, ..Default::default() });
    let b = TwoViewScene::generate(&TwoViewSpec { seed: 17, num_inliers: 300, num_outliers: 0, ..Default::default() });
    let mut scene = a.clone();
    scene.points1.extend(&b.points1);
    scene.points2.extend(&b.points2);
    scene.matches = (0..700).map(|i| [i, i]).collect();
    let options = TwoViewGeometryOptions { multiple_models: true, ..Default::default() };
    let geometry = verify(&scene, &options);
    assert_eq!(geometry.config, TwoViewConfig::Multiple);
    assert!(geometry.inlier_matches.len() > 650, "{} inliers", geometry.inlier_matches.len());
}
