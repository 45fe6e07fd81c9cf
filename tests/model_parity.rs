//! Parity with the official RDD implementation on every case of
//! `../shared/parity` (three checkpoints in three forms, two images):
//! maps within 1e-4 of their max abs value, keypoints within 0.01 px,
//! descriptors with cosine >= 0.9999, dense (RDD*) outputs likewise.
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rdd_colmap::images::load_image;
use rdd_colmap::model::extract::resize_to_multiple_of_32;
use rdd_colmap::model::{ExtractOptions, PointFeatures, Rdd};

mod common;
mod requirements;
use common::{assert_map_close, assert_points_close, pairs, values, Reference};
use requirements::Need;

fn parity_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/parity")
}

fn fixture(name: &str) -> PathBuf {
    let p = parity_dir().join(name);
    assert!(p.exists(), "missing parity fixture {} (../shared must be beside the repository)", p.display());
    p
}

fn expected(case: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(fixture(&format!("{case}.expected.safetensors")), &Device::Cpu).expect("expected outputs")
}

/// The fixtures were made with top_k 512.
const FIXTURE_TOP_K: usize = 512;

/// `config_top_k`: what the resolved config must say (the reference
/// default 4096 when neither a YAML nor an embedded config is given).
fn check_case(case: &str, weights: &str, yaml: Option<&str>, config_top_k: usize) {
    let model_config = yaml.map(fixture);
    let (model, _) = Rdd::load(&fixture(weights), model_config.as_deref(), &Device::Cpu).expect("load checkpoint");
    assert_eq!(model.arch.top_k, config_top_k, "{case}: top_k of the resolved config");
    let exp = expected(case);
    for image in ["a", "b"] {
        let get = |k: &str| exp.get(&format!("{image}.{k}")).unwrap_or_else(|| panic!("{case}: no {image}.{k} in the fixture"));
        let tag = format!("{case}/{image}");
        let input = load_image(&fixture(&format!("image_{image}.png")), 0, &Device::Cpu).expect("image");
        assert_map_close(&format!("{tag} preprocessed"), &resize_to_multiple_of_32(&input.tensor).unwrap(), get("preprocessed"));
        let options = ExtractOptions { dense: Some(1000), ..ExtractOptions::new(FIXTURE_TOP_K) };
        let (features, maps) = model.extract(&input.tensor, &options).expect("extract");
        for (l, map) in maps.descriptor.backbone.iter().enumerate() {
            assert_map_close(&format!("{tag} backbone.{l}"), map, get(&format!("backbone.{l}")));
        }
        assert_map_close(&format!("{tag} pos.0"), &maps.descriptor.positions[0], get("pos.0"));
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

#[test]
fn v2_mini_lightning_checkpoint_with_embedded_config() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case("v2_mini", "v2_mini.ckpt.pth", None, 512);
}

#[test]
fn cvpr_mini_resnet_bare_state_dict_with_yaml() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case("cvpr_mini", "cvpr_mini.pth", Some("cvpr_mini.yaml"), 512);
}

#[test]
fn cvpr_mini_without_yaml_gives_the_same_result() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case("cvpr_mini", "cvpr_mini.pth", None, 4096);
}

#[test]
fn v2_mini_shared_safetensors_with_yaml() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_case("v2_mini_shared", "v2_mini_shared.safetensors", Some("v2_mini_shared.yaml"), 512);
}
