//! Parity with the official RDD implementation: maps within 1e-4 of their
//! max abs value, keypoints within 0.01 px, descriptors with cosine >=
//! 0.9999, dense (RDD*) outputs likewise.
//!
//! Two sets of cases: every case of `../shared/parity` (three checkpoints in
//! three forms, two images; skipped with a reason without `../shared`), and
//! those of the repository's `fixtures/parity`, which run on a fresh clone
//! (the built-in model and an f16 CVPR-family checkpoint on a photo whose
//! size is not a multiple of 32; made by `scripts/make_parity_fixtures.py`,
//! see `fixtures/parity/README.md`).
use crate::support::requirements;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rdd_colmap::gemm::GemmArithmetic;
use rdd_colmap::images::load_image;
use rdd_colmap::model::extract::resize_to_multiple_of_32;
use rdd_colmap::model::{Compute, ExtractOptions, KernelPath, PointFeatures, Rdd};

use crate::support::compare::{assert_map_close, assert_points_close, pairs, values, Reference};
use requirements::Need;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The official fixtures (needs `../shared`).
fn shared_parity() -> PathBuf {
    repo().join("../shared/parity")
}

/// Ours, in the repository.
fn repo_parity() -> PathBuf {
    repo().join("fixtures/parity")
}

fn fixture(dir: &Path, name: &str) -> PathBuf {
    let p = dir.join(name);
    assert!(p.exists(), "missing parity fixture {}", p.display());
    p
}

/// The fixtures were made with top_k 512.
const FIXTURE_TOP_K: usize = 512;

/// One parity case: a checkpoint, and the reference's outputs on some images.
struct Case<'a> {
    /// The folder of `<name>.expected.safetensors`, the images
    /// (`image_<image>.png`, keys `<image>.*`) and the yaml.
    dir: PathBuf,
    name: &'a str,
    weights: PathBuf,
    yaml: Option<&'a str>,
    /// What the resolved config must say (the reference default 4096 when
    /// neither a YAML nor an embedded config gives it).
    config_top_k: usize,
    images: &'a [&'a str],
    /// Whether the expected outputs hold the backbone maps and level 0's
    /// position encoding (those of `fixtures/parity` leave them out).
    inner_maps: bool,
}

fn shared_case<'a>(name: &'a str, weights: &str, yaml: Option<&'a str>, config_top_k: usize) -> Case<'a> {
    let dir = shared_parity();
    Case { weights: fixture(&dir, weights), dir, name, yaml, config_top_k, images: &["a", "b"], inner_maps: true }
}

/// The case with the CPU kernels on both GEMM arithmetics (the same fp32
/// products on a CPU without AMX).
fn check_case(case: &Case) {
    for arithmetic in [GemmArithmetic::Fastest, GemmArithmetic::Fp32] {
        check_case_on(case, Compute::new(KernelPath::CpuKernels, arithmetic));
    }
}

fn check_case_on(case: &Case, compute: Compute) {
    let (dir, name) = (&case.dir, case.name);
    let model_config = case.yaml.map(|y| fixture(dir, y));
    let (model, _) = Rdd::load(&case.weights, model_config.as_deref(), &Device::Cpu, compute).expect("load checkpoint");
    assert_eq!(model.arch.top_k, case.config_top_k, "{name}: top_k of the resolved config");
    let exp: HashMap<String, Tensor> =
        candle_core::safetensors::load(fixture(dir, &format!("{name}.expected.safetensors")), &Device::Cpu).expect("expected outputs");
    for image in case.images {
        let get = |k: &str| exp.get(&format!("{image}.{k}")).unwrap_or_else(|| panic!("{name}: no {image}.{k} in the fixture"));
        let tag = format!("{name}/{image} ({:?})", compute.gemm);
        let input = load_image(&fixture(dir, &format!("image_{image}.png")), 0, &Device::Cpu).expect("image");
        assert_map_close(
            &format!("{tag} preprocessed"),
            &resize_to_multiple_of_32(model.compute(), &input.tensor).unwrap(),
            get("preprocessed"),
        );
        let options = ExtractOptions { dense: Some(1000), ..ExtractOptions::new(FIXTURE_TOP_K) };
        let (features, maps) = model.extract(&input.tensor, &options).expect("extract");
        if case.inner_maps {
            for (l, map) in maps.descriptor.backbone.iter().enumerate() {
                assert_map_close(&format!("{tag} backbone.{l}"), map, get(&format!("backbone.{l}")));
            }
            assert_map_close(&format!("{tag} pos.0"), &maps.descriptor.positions[0], get("pos.0"));
        }
        assert_map_close(&format!("{tag} descriptor_map"), &maps.descriptor.descriptor_map, get("descriptor_map"));
        assert_map_close(&format!("{tag} scoremap"), &maps.scoremap, get("scoremap"));
        assert_map_close(&format!("{tag} matchability"), &maps.descriptor.matchability, get("matchability"));
        check_points(&format!("{tag} sparse"), &features.sparse, get("keypoints"), get("descriptors"), get("scores_at_keypoints"));
        // The extraction commands' path (the last encoder layer only where
        // the keypoints' descriptors read) against the same reference.
        let commands = model.features(&input.tensor, &ExtractOptions::new(FIXTURE_TOP_K)).expect("features");
        check_points(
            &format!("{tag} sparse by features()"),
            &commands.sparse,
            get("keypoints"),
            get("descriptors"),
            get("scores_at_keypoints"),
        );
        let dense = features.dense.as_ref().expect("dense features");
        check_points(&format!("{tag} dense"), dense, get("keypoints_dense"), get("descriptors_dense"), get("scores_dense"));
    }
}

fn check_points(name: &str, ours: &PointFeatures, keypoints: &Tensor, descriptors: &Tensor, scores: &Tensor) {
    let (k, d, s) = (pairs(&values(keypoints)), values(descriptors), values(scores));
    assert_points_close(name, ours, &Reference { keypoints: &k, descriptors: &d, scores: Some(&s) });
}

// Cases of the repository's fixtures/parity: they run on a fresh clone.

/// A v2 model with its config embedded in the safetensors metadata (the
/// built-in model of training step 1350, kept in fixtures/ so that this
/// case stays when the built-in model is replaced) on a 180x135 photo,
/// which the reference resizes to 160x128.
#[test]
fn builtin_v2_model_on_a_photo_not_a_multiple_of_32() {
    let dir = repo_parity();
    let weights = fixture(&dir, "builtin_v2.safetensors");
    // The fixture records which weights it was made from: other weights
    // need new expected outputs, not a parity investigation.
    let expected = std::fs::read(fixture(&dir, "builtin_v2.expected.safetensors")).expect("read the fixture");
    let (_, header) = safetensors::SafeTensors::read_metadata(&expected).expect("fixture header");
    let made: serde_json::Value = serde_json::from_str(&header.metadata().as_ref().expect("fixture metadata")["fixture"]).unwrap();
    let now = format!("{:016x}", rdd_colmap::fnv::fnv1a(&std::fs::read(&weights).expect("read the fixture's weights")));
    assert_eq!(
        made["weights_fnv1a64"].as_str(),
        Some(now.as_str()),
        "fixtures/parity/builtin_v2.expected was made from other weights than builtin_v2.safetensors: rerun scripts/make_parity_fixtures.py"
    );
    check_case(&Case { dir, name: "builtin_v2", weights, yaml: None, config_top_k: 4096, images: &["chelsea"], inner_maps: false });
}

/// The CVPR family (ResNet-50, legacy detector) from f16 safetensors with
/// its yaml; the reference computed with the same f16 values in f32.
#[test]
fn cvpr_tiny_f16_safetensors_with_yaml() {
    let dir = repo_parity();
    check_case(&Case {
        weights: fixture(&dir, "cvpr_tiny.safetensors"),
        dir,
        name: "cvpr_tiny",
        yaml: Some("cvpr_tiny.yaml"),
        config_top_k: 512,
        images: &["chelsea"],
        inner_maps: false,
    });
}

/// Its heads and points are the reference defaults: no yaml, same result.
#[test]
fn cvpr_tiny_without_yaml_gives_the_same_result() {
    let dir = repo_parity();
    check_case(&Case {
        weights: fixture(&dir, "cvpr_tiny.safetensors"),
        dir,
        name: "cvpr_tiny",
        yaml: None,
        config_top_k: 4096,
        images: &["chelsea"],
        inner_maps: false,
    });
}

// Cases of ../shared/parity.

#[test]
fn v2_mini_lightning_checkpoint_with_embedded_config() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case(&shared_case("v2_mini", "v2_mini.ckpt.pth", None, 512));
}

#[test]
fn cvpr_mini_resnet_bare_state_dict_with_yaml() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case(&shared_case("cvpr_mini", "cvpr_mini.pth", Some("cvpr_mini.yaml"), 512));
}

#[test]
fn cvpr_mini_without_yaml_gives_the_same_result() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case(&shared_case("cvpr_mini", "cvpr_mini.pth", None, 4096));
}

#[test]
fn v2_mini_shared_safetensors_with_yaml() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case(&shared_case("v2_mini_shared", "v2_mini_shared.safetensors", Some("v2_mini_shared.yaml"), 512));
}
