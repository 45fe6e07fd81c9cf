//! A trained checkpoint gives the same dense outputs through the fast CPU
//! kernels (inference) as through the candle-op path it was trained on.
//! One test in this binary: the path switch is process-wide.
mod requirements;

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::model::Rdd;
use rdd_colmap::train::trainer::{StepDecay, TrainOptions, Trainer};
use rdd_colmap::train::warp::PlanarImage;
use requirements::Need;

fn relative_diff(a: &Tensor, b: &Tensor) -> f32 {
    let scalar = |t: Tensor| t.flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
    scalar((a - b).unwrap().abs().unwrap()) / scalar(a.abs().unwrap()).max(1e-6)
}

#[test]
fn cpu_kernels_and_candle_ops_agree_on_a_trained_checkpoint() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let photos = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(photos.is_dir(), "{} is missing", photos.display());
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("m.safetensors");
    let options = TrainOptions {
        images: vec![photos.clone()],
        output: output.clone(),
        steps: 4,
        batch: 1,
        resolution: 64,
        seed: 5,
        resume: false,
        model_config: None,
        checkpoint_every: 4,
        schedule: StepDecay { base: 1e-3, ..StepDecay::default() },
        weight_decay: 0.01,
    };
    Trainer::new(options).unwrap().run(|_| {}).unwrap();

    let photo = image::open(photos.join("02928139_3448003521.jpg")).unwrap().resize_exact(128, 96, image::imageops::FilterType::Triangle);
    let input = PlanarImage::from_rgb8(&photo.to_rgb8()).to_tensor(&Device::Cpu).unwrap();
    let (model, _) = Rdd::load(&output, None, &Device::Cpu).unwrap();
    use_candle_ops_on_cpu(true);
    let ops = model.forward(&input).unwrap();
    use_candle_ops_on_cpu(false);
    let fast = model.forward(&input).unwrap();
    for (name, a, b) in [
        ("descriptor map", &ops.descriptor.descriptor_map, &fast.descriptor.descriptor_map),
        ("matchability", &ops.descriptor.matchability, &fast.descriptor.matchability),
        ("score map", &ops.scoremap, &fast.scoremap),
    ] {
        let d = relative_diff(a, b);
        assert!(d < 1e-4, "{name}: relative difference {d}");
    }
}
