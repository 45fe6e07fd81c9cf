//! Training on the CPU kernels: the forward-only kernels step aside for any
//! input that needs a gradient, and the deformable sampling kernel has its
//! own backward pass, so every trainable tensor still gets a gradient (its
//! own binary: the kernel switch is process-wide).
mod requirements;
mod train_common;

use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::train::trainer::Trainer;
use requirements::Need;

#[test]
fn every_trainable_tensor_gets_a_gradient_with_the_cpu_kernels_on() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let trainer = Trainer::new(train_common::tiny_run(dir.path())).unwrap();
    use_candle_ops_on_cpu(false);
    let missing = train_common::tensors_without_gradient(&trainer);
    assert!(missing.is_empty(), "no gradient for {} tensors: {missing:?}", missing.len());
}
