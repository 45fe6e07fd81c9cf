//! The full-size architectures (ConvNeXt-tiny v2 and ResNet-50 CVPR, d_model
//! 256, 4 layers, 8 heads, 8 points) with seeded random weights saved by our
//! code and reloaded: the reloaded model computes exactly the same features,
//! and the dedicated CPU kernels agree with the candle-ops path (what CUDA
//! and Metal run) within the parity tolerances, on a real photo.
use crate::support::requirements;
use std::path::Path;

use candle_core::Device;
use rdd_colmap::images::load_image;
use rdd_colmap::model::architecture::Architecture;
use rdd_colmap::model::checkpoint::{save_safetensors, CONFIG_METADATA_KEY};
use rdd_colmap::model::config::{self, RddConfig};
use rdd_colmap::model::weights::RandomWeights;
use rdd_colmap::model::{Compute, ExtractOptions, Rdd};

use crate::support::compare::{assert_map_close, assert_points_close, Reference};
use requirements::Need;

fn full_size_config(backbone: &str) -> RddConfig {
    let mut cfg = config::resolve(None, None).unwrap().config;
    cfg.descriptor.backbone = backbone.to_string();
    cfg.top_k = 1024;
    cfg
}

fn check_full_size(backbone: &str, seed: u64) {
    let cfg = full_size_config(backbone);
    let random = RandomWeights::new(seed);
    let arch = Architecture::from_config(&cfg).unwrap();
    let original = Rdd::new(&random.var_builder(&Device::Cpu), arch, Compute::default()).unwrap();

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.safetensors");
    let meta = [(CONFIG_METADATA_KEY.to_string(), serde_json::to_string(&cfg).unwrap())].into();
    save_safetensors(&random.tensors(), Some(meta), &path).unwrap();
    let (reloaded, report) = Rdd::load(&path, None, &Device::Cpu, Compute::default()).unwrap();
    assert_eq!(reloaded.arch, original.arch, "{backbone}: architecture read back from the shapes");
    assert!(report.parameters > 20_000_000, "{backbone}: {} parameters", report.parameters);

    let photo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur/02928139_3448003521.jpg");
    assert!(photo.exists(), "missing {} (../shared must be beside the repository)", photo.display());
    let image = load_image(&photo, 320, &Device::Cpu).unwrap();
    let options = ExtractOptions { dense: Some(500), ..ExtractOptions::new(cfg.top_k) };

    let (a, maps_a) = original.extract(&image.tensor, &options).unwrap();
    let (b, _) = reloaded.extract(&image.tensor, &options).unwrap();
    assert_eq!(a.sparse.keypoints, b.sparse.keypoints, "{backbone}: reloaded keypoints");
    assert_eq!(a.sparse.descriptors, b.sparse.descriptors, "{backbone}: reloaded descriptors");

    // The extraction commands' path computes the last encoder layer only
    // at the tokens that the keypoints' descriptors read (with 64 of them,
    // a fraction of the tokens): the same features, to the bit.
    let few = ExtractOptions::new(64);
    let (full, _) = reloaded.extract(&image.tensor, &few).unwrap();
    let lazy = reloaded.features(&image.tensor, &few).unwrap();
    assert_eq!(lazy.sparse.keypoints, full.sparse.keypoints, "{backbone}: features() keypoints");
    assert_eq!(lazy.sparse.scores, full.sparse.scores, "{backbone}: features() scores");
    assert_eq!(lazy.sparse.descriptors, full.sparse.descriptors, "{backbone}: features() descriptors");

    let (candle_ops, _) = Rdd::load(&path, None, &Device::Cpu, Compute::candle_ops()).unwrap();
    let (c, maps_c) = candle_ops.extract(&image.tensor, &options).unwrap();
    assert_map_close(&format!("{backbone} descriptor_map"), &maps_a.descriptor.descriptor_map, &maps_c.descriptor.descriptor_map);
    assert_map_close(&format!("{backbone} scoremap"), &maps_a.scoremap, &maps_c.scoremap);
    assert_map_close(&format!("{backbone} matchability"), &maps_a.descriptor.matchability, &maps_c.descriptor.matchability);
    for (l, (x, y)) in maps_a.descriptor.backbone.iter().zip(&maps_c.descriptor.backbone).enumerate() {
        assert_map_close(&format!("{backbone} backbone.{l}"), x, y);
    }
    let reference = |f: &rdd_colmap::model::PointFeatures| (f.keypoints.clone(), f.descriptors.clone(), f.scores.clone());
    for (name, ours, theirs) in [("sparse", &a.sparse, &c.sparse), ("dense", a.dense.as_ref().unwrap(), c.dense.as_ref().unwrap())] {
        let (k, d, s) = reference(theirs);
        assert_points_close(&format!("{backbone} {name}"), ours, &Reference { keypoints: &k, descriptors: &d, scores: Some(&s) });
    }
}

#[test]
fn convnext_tiny_v2_full_size() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_full_size("convnext_tiny", 7);
}

#[test]
fn resnet50_cvpr_full_size() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    check_full_size("resnet50", 11);
}
