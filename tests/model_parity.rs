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

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Max abs difference relative to the reference map's max abs value.
fn assert_map_close(name: &str, ours: &Tensor, reference: &Tensor) {
    assert_eq!(ours.dims(), reference.dims(), "{name}: shape");
    let (a, b) = (values(ours), values(reference));
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    let diff = a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(diff / scale <= 1e-4, "{name}: max abs difference {diff} is {:.2e} of the map's max {scale}", diff / scale);
}

/// Same count; >= 99% of the reference keypoints within 0.01 px of one of
/// ours, and the descriptors of those with cosine >= 0.9999.
fn assert_points_close(name: &str, ours: &PointFeatures, kps: &Tensor, descs: &Tensor, scores: Option<&Tensor>) {
    let ref_kps = values(kps);
    let ref_desc = values(descs);
    let n = ref_kps.len() / 2;
    let dim = ref_desc.len() / n.max(1);
    assert_eq!(ours.len(), n, "{name}: keypoint count");
    assert_eq!(ours.dim, dim, "{name}: descriptor size");
    let ref_scores = scores.map(values);
    let mut matched = 0;
    for i in 0..n {
        let r = [ref_kps[2 * i], ref_kps[2 * i + 1]];
        let nearest = (0..ours.len())
            .min_by(|&a, &b| dist(ours.keypoints[a], r).total_cmp(&dist(ours.keypoints[b], r)))
            .expect("non-empty");
        if dist(ours.keypoints[nearest], r) > 0.01 {
            continue;
        }
        matched += 1;
        let d = &ours.descriptors[nearest * dim..(nearest + 1) * dim];
        let cos: f32 = d.iter().zip(&ref_desc[i * dim..(i + 1) * dim]).map(|(a, b)| a * b).sum();
        assert!(cos >= 0.9999, "{name}: keypoint {i} descriptor cosine {cos}");
        if let Some(s) = &ref_scores {
            assert!((ours.scores[nearest] - s[i]).abs() <= 1e-4, "{name}: keypoint {i} score {} vs {}", ours.scores[nearest], s[i]);
        }
    }
    assert!(matched * 100 >= n * 99, "{name}: only {matched} of {n} keypoints within 0.01 px");
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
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
        assert_points_close(&format!("{tag} sparse"), &features.sparse, get("keypoints"), get("descriptors"), Some(get("scores_at_keypoints")));
        let dense = features.dense.as_ref().expect("dense features");
        assert_points_close(&format!("{tag} dense"), dense, get("keypoints_dense"), get("descriptors_dense"), Some(get("scores_dense")));
    }
}

#[test]
fn v2_mini_lightning_checkpoint_with_embedded_config() {
    check_case("v2_mini", "v2_mini.ckpt.pth", None, 512);
}

#[test]
fn cvpr_mini_resnet_bare_state_dict_with_yaml() {
    check_case("cvpr_mini", "cvpr_mini.pth", Some("cvpr_mini.yaml"), 512);
}

#[test]
fn cvpr_mini_without_yaml_gives_the_same_result() {
    check_case("cvpr_mini", "cvpr_mini.pth", None, 4096);
}

#[test]
fn v2_mini_shared_safetensors_with_yaml() {
    check_case("v2_mini_shared", "v2_mini_shared.safetensors", Some("v2_mini_shared.yaml"), 512);
}
