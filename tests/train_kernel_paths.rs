//! The two kernel paths of training agree: a whole training step's
//! gradients through the CPU kernels (one candle op a layer, with backward
//! passes of ours) against candle's op-by-op autograd of the tensor-ops
//! twins, on the built-in model, both stages' losses; and a trained
//! checkpoint's dense outputs through the CPU kernels (inference) and the
//! candle-ops path.
use crate::support;
use crate::support::requirements;

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use rdd_colmap::model::{Compute, Rdd};
use rdd_colmap::train::stage::Stage;
use rdd_colmap::train::trainer::{StageOptions, StepDecay, TrainOptions, Trainer};
use rdd_colmap::train::warp::PlanarImage;
use requirements::Need;

fn max_abs(t: &Tensor) -> f32 {
    t.abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn cpu_kernel_gradients_match_candle_autograd_on_the_built_in_model() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let init = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models/rdd-small.safetensors");
    let stages = StageOptions { stage: Some(Stage::Both), init: Some(init) };
    // The campaign's 256 px: at 64 the fifth level is one pixel, whose
    // GroupNorm (two values a group) turns last-bit differences into 1e-3
    // of a gradient. Flat regions of the photo tie in the keypoint branch's
    // max-pools, which both paths resolve to the window's first maximum.
    let options = TrainOptions { resolution: 256, ..support::training::tiny_run(dir.path()) };
    let mut trainer = Trainer::with_stage(options, stages).unwrap();
    let mut losses_and_grads = Vec::new();
    for compute in [Compute::default(), Compute::candle_ops()] {
        trainer.options.compute = compute;
        let loss = trainer.batch_loss(0).unwrap().total().unwrap();
        let grads = loss.backward().unwrap();
        losses_and_grads.push((loss.to_scalar::<f32>().unwrap(), grads));
    }
    let ((fast_loss, fast), (reference_loss, reference)) = (&losses_and_grads[0], &losses_and_grads[1]);
    assert!((fast_loss - reference_loss).abs() <= 1e-4 * reference_loss.abs(), "losses {fast_loss} and {reference_loss}");
    let mut worst = (0f32, String::new());
    for (name, var) in &trainer.params.trainable {
        let (a, b) = (fast.get(var.as_tensor()).expect(name), reference.get(var.as_tensor()).expect(name));
        let relative = max_abs(&(a - b).unwrap()) / max_abs(b).max(f32::MIN_POSITIVE);
        if relative > worst.0 {
            worst = (relative, name.clone());
        }
    }
    eprintln!("largest relative gradient difference: {} in {}", worst.0, worst.1);
    // Sums of fp32 products in other orders: 1.3e-5 of a tensor's gradient
    // scale at most, measured; the bound for a kernel's gradient.
    assert!(worst.0 <= 1e-4, "gradient of {} differs by {} of its scale", worst.1, worst.0);
}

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
        steps: 4,
        batch: 1,
        resolution: 64,
        seed: 5,
        checkpoint_every: 4,
        schedule: StepDecay { base: 1e-3, ..StepDecay::default() },
        ..TrainOptions::new(vec![photos.clone()], output.clone())
    };
    Trainer::new(options).unwrap().run(|_| {}).unwrap();

    let photo = image::open(photos.join("02928139_3448003521.jpg")).unwrap().resize_exact(128, 96, image::imageops::FilterType::Triangle);
    let input = PlanarImage::from_rgb8(&photo.to_rgb8()).to_tensor(&Device::Cpu).unwrap();
    let load = |compute| Rdd::load(&output, None, &Device::Cpu, compute).unwrap().0;
    let ops = load(Compute::candle_ops()).forward(&input).unwrap();
    let fast = load(Compute::default()).forward(&input).unwrap();
    for (name, a, b) in [
        ("descriptor map", &ops.descriptor.descriptor_map, &fast.descriptor.descriptor_map),
        ("matchability", &ops.descriptor.matchability, &fast.descriptor.matchability),
        ("score map", &ops.scoremap, &fast.scoremap),
    ] {
        let d = relative_diff(a, b);
        assert!(d < 1e-4, "{name}: relative difference {d}");
    }
}
