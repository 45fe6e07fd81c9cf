//! The candle-ops path that training uses is differentiable end to end:
//! its replacements of ops without a backward pass in candle 0.11 compute
//! the same values, and every trainable tensor of the descriptor branch
//! receives a gradient from the stage-1 loss (a silently cut graph, as the
//! fused layer norm and softmax cause, would leave some at none or zero).
mod requirements;
mod train_common;

use candle_core::{Device, Module, Tensor};
use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::model::layers::{resize_bilinear, LayerNorm};
use rdd_colmap::model::weights::seeded_normal;
use rdd_colmap::model::weights::RandomWeights;
use rdd_colmap::train::trainer::Trainer;
use requirements::Need;

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap()
}

#[test]
fn matrix_resize_equals_candles_upsample_bilinear() {
    use_candle_ops_on_cpu(true);
    let x = seeded_normal(0.0, 1.0, (1, 3, 5, 7), 101).unwrap();
    for (h, w) in [(10, 14), (20, 28), (5, 7), (13, 9)] {
        for align in [false, true] {
            let ours = resize_bilinear(&x, h, w, align).unwrap();
            let candle = x.upsample_bilinear2d(h, w, align).unwrap();
            assert!(max_abs_diff(&ours, &candle) < 1e-5, "{h}x{w} align {align}");
        }
    }
}

#[test]
fn composed_layer_norm_equals_the_fused_one() {
    use_candle_ops_on_cpu(true);
    let random = RandomWeights::new(3);
    let norm = LayerNorm::new(random.var_builder(&Device::Cpu).pp("n"), 16, 1e-6).unwrap();
    let t = random.tensors();
    let x = seeded_normal(0.0, 2.0, (2, 5, 16), 102).unwrap();
    let fused = candle_nn::ops::layer_norm(&x, &t["n.weight"], &t["n.bias"], 1e-6).unwrap();
    assert!(max_abs_diff(&norm.forward(&x).unwrap(), &fused) < 1e-5);
}

#[test]
fn every_trainable_tensor_gets_a_gradient() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let trainer = Trainer::new(train_common::tiny_run(dir.path())).unwrap();
    use_candle_ops_on_cpu(true);
    let missing = train_common::tensors_without_gradient(&trainer);
    assert!(missing.is_empty(), "no gradient for {} tensors: {missing:?}", missing.len());
}
