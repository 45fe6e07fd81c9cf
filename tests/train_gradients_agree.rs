//! A whole training step's gradients through the CPU kernels (one candle
//! op a layer, with backward passes of ours) against candle's op-by-op
//! autograd of the tensor-ops twins, on the built-in model, both stages'
//! losses (its own binary: the kernel switch is process-wide).
mod requirements;
mod train_common;

use std::path::PathBuf;

use candle_core::Tensor;
use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::train::stage::Stage;
use rdd_colmap::train::trainer::{StageOptions, Trainer};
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
    let trainer = Trainer::with_stage(train_common::tiny_run(dir.path()), stages).unwrap();
    let mut losses_and_grads = Vec::new();
    for candle_ops in [false, true] {
        use_candle_ops_on_cpu(candle_ops);
        let loss = trainer.batch_loss(0).unwrap().total().unwrap();
        let grads = loss.backward().unwrap();
        losses_and_grads.push((loss.to_scalar::<f32>().unwrap(), grads));
    }
    let ((fast_loss, fast), (reference_loss, reference)) = (&losses_and_grads[0], &losses_and_grads[1]);
    assert!((fast_loss - reference_loss).abs() <= 1e-4 * reference_loss.abs(), "losses {fast_loss} and {reference_loss}");
    // The keypoint branch's first block runs at full resolution into a
    // ReLU and a 2x2 max-pool: a last-bit difference between the paths
    // flips a ReLU at zero or a near-tie of the pool at some pixels, and
    // each flip moves a whole pixel's gradient. Its weights get their own bound.
    let full_resolution = |name: &str| name.starts_with("detector.block1.");
    let mut worst = [(0f32, String::new()), (0f32, String::new())];
    for (name, var) in &trainer.params.trainable {
        let (a, b) = (fast.get(var.as_tensor()).expect(name), reference.get(var.as_tensor()).expect(name));
        let relative = max_abs(&(a - b).unwrap()) / max_abs(b).max(f32::MIN_POSITIVE);
        let worst = &mut worst[usize::from(full_resolution(name))];
        if relative > worst.0 {
            *worst = (relative, name.clone());
        }
    }
    eprintln!("largest relative gradient differences: {:?}", worst);
    // Sums of fp32 products in other orders: under 1e-4 of each tensor's
    // gradient scale here; a bound ten times that.
    assert!(worst[0].0 <= 1e-3, "gradient of {} differs by {} of its scale", worst[0].1, worst[0].0);
    assert!(worst[1].0 <= 2e-2, "gradient of {} differs by {} of its scale", worst[1].1, worst[1].0);
}
