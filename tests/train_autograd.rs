//! Both kernel paths are differentiable end to end: the candle-ops path's
//! replacements of ops without a backward pass in candle 0.11 compute the
//! same values, and on either path every trainable tensor of the descriptor
//! branch receives a gradient from the stage-1 loss (a silently cut graph, as the
//! fused layer norm and softmax cause, would leave some at none or zero).
use crate::support;
use crate::support::requirements;

use candle_core::{Device, Module, Tensor};
use rdd_colmap::model::layers::{resize_bilinear, LayerNorm};
use rdd_colmap::model::weights::seeded_normal;
use rdd_colmap::model::weights::RandomWeights;
use rdd_colmap::model::Compute;
use rdd_colmap::train::trainer::{TrainOptions, Trainer};
use requirements::Need;

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn matrix_resize_equals_candles_upsample_bilinear() {
    let x = seeded_normal(0.0, 1.0, (1, 3, 5, 7), 101).unwrap();
    for (h, w) in [(10, 14), (20, 28), (5, 7), (13, 9)] {
        for align in [false, true] {
            let ours = resize_bilinear(Compute::candle_ops(), &x, h, w, align).unwrap();
            let candle = x.upsample_bilinear2d(h, w, align).unwrap();
            assert!(max_abs_diff(&ours, &candle) < 1e-5, "{h}x{w} align {align}");
        }
    }
}

#[test]
fn composed_layer_norm_equals_the_fused_one() {
    let random = RandomWeights::new(3);
    let norm = LayerNorm::new(random.var_builder(&Device::Cpu).pp("n"), Compute::candle_ops(), 16, 1e-6).unwrap();
    let t = random.tensors();
    let x = seeded_normal(0.0, 2.0, (2, 5, 16), 102).unwrap();
    let fused = candle_nn::ops::layer_norm(&x, &t["n.weight"], &t["n.bias"], 1e-6).unwrap();
    assert!(max_abs_diff(&norm.forward(&x).unwrap(), &fused) < 1e-5);
}

/// On both kernel paths: the CPU kernels step aside for any input that
/// needs a gradient, and the deformable sampling kernel has a backward pass
/// of its own.
#[test]
fn every_trainable_tensor_gets_a_gradient_on_both_kernel_paths() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    for compute in [Compute::default(), Compute::candle_ops()] {
        let dir = tempfile::tempdir().unwrap();
        let options = TrainOptions { compute, ..support::training::tiny_run(dir.path()) };
        let trainer = Trainer::new(options).unwrap();
        let missing = support::training::tensors_without_gradient(&trainer);
        assert!(missing.is_empty(), "{:?}: no gradient for {} tensors: {missing:?}", compute.kernels, missing.len());
    }
}
