//! The network's CPU kernels on the full-size model's shapes (1024x683
//! input), each against its candle-ops twin: best of 3 wall times.
//! `RAYON_NUM_THREADS=2 cargo bench --bench kernels`
use std::time::Instant;

use candle_core::{Device, Tensor, Var};
use rdd_colmap::model::kernels::activation::gelu_erf_serial;
use rdd_colmap::model::kernels::autograd::convolution::conv2d;
use rdd_colmap::model::kernels::channels_last::{depthwise_conv_nhwc, depthwise_conv_nhwc_ops};
use rdd_colmap::model::kernels::deformable_sampling::{deformable_sampling, DeformableLayout};
use rdd_colmap::model::kernels::resize::resize_bilinear_cpu;
use rdd_colmap::model::kernels::transpose::transposed;
use rdd_colmap::model::Compute;
use rdd_colmap::train::homography::Homography;
use rdd_colmap::train::keypoint_losses::mutual_matches;
use rdd_colmap::train::losses::dual_softmax_focal_loss;
use rdd_colmap::train::reliability::reliability;

fn best_of(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() -> candle_core::Result<()> {
    rdd_colmap::process::configure();
    let dev = Device::Cpu;
    println!("threads: {}", rayon::current_num_threads());
    // Five levels of a 1024x672 image: strides 4..64.
    let layout = DeformableLayout { shapes: vec![(168, 256), (84, 128), (42, 64), (21, 32), (11, 16)], heads: 8, points: 8 };
    let (t, d) = (layout.tokens(), 256);
    let value = Tensor::randn(0f32, 1.0, (t, d), &dev)?;
    let offsets = Tensor::randn(0f32, 1.0, (t, 8 * 5 * 8 * 2), &dev)?;
    let logits = Tensor::randn(0f32, 1.0, (t, 8 * 5 * 8), &dev)?;
    let kernel = best_of(3, || {
        deformable_sampling(Compute::default(), &value, &offsets, &logits, &layout).unwrap();
    });
    println!("deformable sampling, {t} queries (one layer), offsets ~ N(0, 1): kernel {kernel:.3} s");
    let spread = (grid_offsets(&layout, t)? + &offsets)?;
    let kernel = best_of(3, || {
        deformable_sampling(Compute::default(), &value, &spread, &logits, &layout).unwrap();
    });
    println!("deformable sampling, {t} queries (one layer), offsets on Deformable DETR's initial grid: kernel {kernel:.3} s");

    deformable_training_pass(&dev)?;
    training_reliability(&dev)?;
    training_mutual_matches();
    training_convolution(&dev)?;
    training_descriptor_loss(&dev)?;

    let x = Tensor::randn(0f32, 1.0, (1, 168, 256, 96), &dev)?;
    let w = Tensor::randn(0f32, 1.0, (96, 1, 7, 7), &dev)?;
    let b = Tensor::randn(0f32, 1.0, 96, &dev)?;
    let fast = best_of(3, || {
        depthwise_conv_nhwc(Compute::default(), &x, &w, &b, 3).unwrap();
    });
    let slow = best_of(1, || {
        depthwise_conv_nhwc_ops(&x, &w, &b, 3).unwrap();
    });
    println!("depthwise 7x7, 168 x 256 x 96 (NHWC): kernel {fast:.3} s, candle grouped conv {slow:.3} s");

    // The descriptor map's upsampling: level 1 (1/8) to level 0 (1/4).
    let level = Tensor::randn(0f32, 1.0, (1, 256, 84, 128), &dev)?;
    let fast = best_of(3, || {
        resize_bilinear_cpu(&level, 168, 256, false).unwrap();
    });
    let slow = best_of(1, || {
        level.upsample_bilinear2d(168, 256, false).unwrap();
    });
    println!("bilinear 2x upsampling, 256 x 84 x 128: kernel {fast:.3} s, candle {slow:.3} s");

    // The encoder's level 0 between NCHW and token rows (its input and its
    // position encoding go in, the output comes back, the descriptor map
    // goes channels-last: five such transposes a run).
    let level = Tensor::randn(0f32, 1.0, (256, 168 * 256), &dev)?;
    let fast = best_of(3, || {
        transposed(Compute::default(), &level).unwrap();
    });
    let slow = best_of(1, || {
        level.t().unwrap().contiguous().unwrap();
    });
    println!("transpose, 256 x 43008 (level 0, channels to token rows): kernel {fast:.3} s, candle {slow:.3} s");
    let tokens = Tensor::randn(0f32, 1.0, (168 * 256, 256), &dev)?;
    let fast = best_of(3, || {
        transposed(Compute::default(), &tokens).unwrap();
    });
    println!("transpose, 43008 x 256 (level 0, token rows to channels): kernel {fast:.3} s");

    // GELU on one feed-forward block (32 rows x 1024, in cache) on one
    // thread, as the fused feed-forward runs it; 900 blocks are one encoder
    // layer's share of a thread.
    let hidden = Tensor::randn(0f32, 1.0, 32 * 1024, &dev)?;
    let mut values = hidden.to_vec1::<f32>()?;
    let fast = best_of(3, || (0..900).for_each(|_| gelu_erf_serial(&mut values)));
    let slow = best_of(1, || {
        (0..900).for_each(|_| {
            hidden.gelu_erf().unwrap();
        })
    });
    println!("GELU (erf), 900 blocks of 32 x 1024 on one thread: kernel {fast:.4} s, candle {slow:.3} s");
    Ok(())
}

/// The built-in model's encoder layer as training runs it on one 256 px
/// view (five levels, strides 4..64; 8 heads of 8 channels, 4 points):
/// the forward pass alone, then forward and backward.
fn deformable_training_pass(dev: &Device) -> candle_core::Result<()> {
    let layout = DeformableLayout { shapes: vec![(64, 64), (32, 32), (16, 16), (8, 8), (4, 4)], heads: 8, points: 4 };
    let (t, samples) = (layout.tokens(), 8 * 5 * 4);
    let value = Var::from_tensor(&Tensor::randn(0f32, 1.0, (t, 64), dev)?)?;
    let offsets = Var::from_tensor(&(grid_offsets(&layout, t)? + Tensor::randn(0f32, 1.0, (t, samples * 2), dev)?)?)?;
    let logits = Var::from_tensor(&Tensor::randn(0f32, 1.0, (t, samples), dev)?)?;
    let weights = Tensor::randn(0f32, 1.0, (t, 64), dev)?;
    let forward = || deformable_sampling(Compute::default(), &value, &offsets, &logits, &layout).unwrap();
    let alone = best_of(5, || drop(forward()));
    let both = best_of(5, || drop((forward() * &weights).unwrap().sum_all().unwrap().backward().unwrap()));
    println!("deformable sampling, {t} queries (built-in model, 256 px view): forward {alone:.4} s, forward and backward {both:.4} s");
    Ok(())
}

/// The keypoint branch's second 3x3 convolution of block 1 (8 to 8
/// channels) on one 256 px view, forward and backward.
fn training_convolution(dev: &Device) -> candle_core::Result<()> {
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1, 8, 256, 256), dev)?)?;
    let weight = Var::from_tensor(&Tensor::randn(0f32, 0.1, (8, 8, 3, 3), dev)?)?;
    let bias = Var::from_tensor(&Tensor::zeros(8, candle_core::DType::F32, dev)?)?;
    let weights = Tensor::randn(0f32, 1.0, (1, 8, 256, 256), dev)?;
    let gemm = Compute::default().gemm;
    let both = best_of(5, || {
        let out = conv2d(gemm, &x, &weight, &bias, (1, 1), false).unwrap();
        drop((out * &weights).unwrap().sum_all().unwrap().backward().unwrap())
    });
    println!("convolution 3x3, 8 to 8 channels, 256 x 256 (keypoint branch, 256 px view): forward and backward {both:.4} s");
    Ok(())
}

/// Stage 1's dual-softmax focal loss of one pair (1024 correspondences
/// of 64-d descriptors), forward and backward: the op and its tensor-ops twin.
fn training_descriptor_loss(dev: &Device) -> candle_core::Result<()> {
    let a = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1024, 64), dev)?)?;
    let b = Var::from_tensor(&(a.as_tensor() + Tensor::randn(0f32, 2.0, (1024, 64), dev)?)?)?;
    let pass = |compute| best_of(5, || drop(dual_softmax_focal_loss(compute, &a, &b, 20.0).unwrap().backward().unwrap()));
    let (op, ops) = (pass(Compute::default()), pass(Compute::candle_ops()));
    println!("dual-softmax focal loss, 1024 correspondences, forward and backward: op {op:.4} s, tensor ops {ops:.4} s");
    Ok(())
}

/// Stage 2's reliability as training runs it on a 256 px pair: 1024
/// keypoints of A matched densely against B's 64 x 64 descriptor map.
fn training_reliability(dev: &Device) -> candle_core::Result<()> {
    let (map_a, map_b) = (Tensor::randn(0f32, 1.0, (1, 64, 64, 64), dev)?, Tensor::randn(0f32, 1.0, (1, 64, 64, 64), dev)?);
    let points: Vec<[f32; 2]> = (0..1024).map(|k| [(k * 37 % 256) as f32 + 0.25, (k * 101 % 256) as f32 + 0.5]).collect();
    let seconds = best_of(5, || drop(reliability(&map_a, &map_b, &points, &points).unwrap()));
    println!("reliability, 1024 keypoints against a 64 x 64 map (256 px view): {seconds:.4} s");
    Ok(())
}

/// Stage 2's reprojection matching on a 256 px pair: the mutual nearest
/// neighbours of 1000 points of A and 1000 of B (500 detections and 500
/// random points an image) under a shift.
fn training_mutual_matches() {
    let points = |seed: usize| -> Vec<[f32; 2]> {
        (0..1000).map(|k| [((k * 37 + seed) % 251) as f32 + 0.25, ((k * 101 + 3 * seed) % 241) as f32 + 0.5]).collect()
    };
    let (a, b) = (points(0), points(7));
    let h = Homography::translation(3.0, -2.0);
    let seconds = best_of(5, || drop(mutual_matches(&a, &b, &h, (256, 256), (256, 256), 5.0)));
    println!("mutual matches, 1000 x 1000 points (256 px pair): {seconds:.4} s");
}

/// Offsets as Deformable DETR initialises their bias (and trained models
/// keep their spread): head `h` samples along direction `2 pi h / heads`,
/// point `p` at `p + 1` cells (the larger coordinate), on every level.
fn grid_offsets(layout: &DeformableLayout, tokens: usize) -> candle_core::Result<Tensor> {
    let mut row = Vec::new();
    for h in 0..layout.heads {
        let angle = 2.0 * std::f32::consts::PI * h as f32 / layout.heads as f32;
        let (x, y) = (angle.cos(), angle.sin());
        let scale = x.abs().max(y.abs());
        for _ in 0..layout.levels() {
            for p in 0..layout.points {
                row.extend([x / scale * (p + 1) as f32, y / scale * (p + 1) as f32]);
            }
        }
    }
    let width = row.len();
    Tensor::from_vec(row, (1, width), &Device::Cpu)?.broadcast_as((tokens, width))?.contiguous()
}
