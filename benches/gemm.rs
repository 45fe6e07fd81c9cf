//! GEMM backends on the encoder's shapes (1024x683 input: ~58k tokens):
//! `rdd_colmap::gemm::Gemm::sgemm` (AMX bf16x3 where the CPU has it), the `gemm`
//! crate's fp32 kernels and candle's matmul, best of 5, fp32. `RAYON_NUM_THREADS=2 cargo bench --bench gemm`.
use std::time::Instant;

use candle_core::{Device, Tensor};
use rdd_colmap::gemm;

fn best_of(runs: usize, mut f: impl FnMut()) -> f64 {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let shapes = [
        (58_000, 1024, 256, "ffn linear1"),
        (58_000, 256, 1024, "ffn linear2"),
        (58_000, 256, 256, "value/output proj"),
        (58_000, 960, 256, "offsets+weights"),
    ];
    println!("threads: {}", rayon::current_num_threads());
    println!("{:<20} {:>14} {:>14} {:>14}", "GFLOP/s", "sgemm (AMX)", "gemm crate", "candle matmul");
    for (m, n, k, name) in shapes {
        let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
        let b: Vec<f32> = (0..n * k).map(|i| (i % 7) as f32 * 0.01).collect();
        let mut c = vec![0f32; m * n];
        let flop = 2.0 * (m * n * k) as f64 / 1e9;
        // beta = 1 as a linear layer calls it (c holds the bias).
        let ours = flop / best_of(5, || gemm::Gemm::default().sgemm(m, n, k, &a, &b, true, &mut c, 1.0, 1.0));
        let fp32 = flop / best_of(5, || gemm::sgemm_fp32(m, n, k, &a, &b, true, &mut c, 1.0, 1.0));
        let ta = Tensor::from_vec(a.clone(), (m, k), &Device::Cpu).unwrap();
        let tb = Tensor::from_vec(b.clone(), (n, k), &Device::Cpu).unwrap().t().unwrap().contiguous().unwrap();
        let cand = flop
            / best_of(5, || {
                ta.matmul(&tb).unwrap();
            });
        println!("{name:<20} {ours:>14.1} {fp32:>14.1} {cand:>14.1}");
    }
    chained_linears();
    pack_weights();
}

/// Feed-forward networks as the model calls them, both layers a block of
/// rows at a time: one encoder layer's (256 -> 1024 -> 256 over 58k tokens,
/// ReLU between) and a block of each ConvNeXt-tiny stage at 1024 px (the
/// last one's 672 pixels must still be shared evenly between the threads).
fn chained_linears() {
    let stages = [
        (43_008, 96, 384, "ConvNeXt stage 1"),
        (10_752, 192, 768, "ConvNeXt stage 2"),
        (2688, 384, 1536, "ConvNeXt stage 3"),
        (672, 768, 3072, "ConvNeXt stage 4"),
    ];
    for (m, k, hidden, name) in std::iter::once((58_000, 256, 1024, "encoder")).chain(stages) {
        let values = |len: usize, seed: usize| -> Vec<f32> { (0..len).map(|i| ((i * seed) % 97) as f32 / 97.0 - 0.5).collect() };
        let x = values(m * k, 7919);
        let (w1, b1, w2, b2) = (values(hidden * k, 31), values(hidden, 17), values(k * hidden, 13), values(k, 11));
        let relu = |v: &mut [f32]| v.iter_mut().for_each(|x| *x = x.max(0.0));
        let (first, second) = (gemm::LinearWeights { weight: &w1, bias: &b1 }, gemm::LinearWeights { weight: &w2, bias: &b2 });
        let runs = if m < 1000 { 50 } else { 5 };
        let s = best_of(runs, || {
            std::hint::black_box(gemm::Gemm::default().chained_linears(&x, first, &relu, second, None));
        });
        println!("feed-forward, {name}, {m} x {k} -> {hidden} -> {k}: {:.4} s, {:.1} GFLOP/s", s, 4.0 * (m * k * hidden) as f64 / 1e9 / s);
    }
}

/// Splitting and packing every linear layer's weights into AMX tiles, as
/// each call does: ConvNeXt-tiny's pointwise layers (stage 3: nine blocks
/// of 384 -> 1536 -> 384) are most of the model's values.
#[cfg(target_arch = "x86_64")]
fn pack_weights() {
    if !gemm::amx::supported() {
        return;
    }
    let (n, k) = (1536, 384);
    let w: Vec<f32> = (0..n * k).map(|i| (i % 11) as f32 * 0.01 - 0.05).collect();
    let s = best_of(5, || {
        for _ in 0..9 {
            std::hint::black_box(gemm::amx::PackedB::new(n, k, &w));
            std::hint::black_box(gemm::amx::PackedB::new(k, n, &w));
        }
    });
    println!("packing B, ConvNeXt stage 3's pointwise weights (10.6 M values): {:.1} ms", s * 1e3);
}

#[cfg(not(target_arch = "x86_64"))]
fn pack_weights() {}
