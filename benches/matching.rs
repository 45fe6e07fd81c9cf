//! Matcher benchmark: one image pair with 256-d unit descriptors at 2 threads.
//!
//! `cargo bench --bench matching` prints, for each case, the best and the
//! median of several runs (the best is the figure to quote on a shared,
//! noisy machine). The GEMM alone is timed both through the `gemm` crate, as
//! the matcher calls it, and through candle's `Tensor::matmul`, which wraps
//! the same crate.

use std::time::{Duration, Instant};

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rdd_colmap::matching::similarity::{scaled_dot_products, Descriptors};
use rdd_colmap::matching::DualSoftmaxMatcher;

const DIM: usize = 256;
const THREADS: usize = 2;

/// `count` unit rows; the second image holds noisy copies of the first's
/// rows in another order, so that most keypoints have a true match.
fn descriptor_pair(count: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
    let d0: Vec<f32> = (0..count * DIM).map(|_| rng.random::<f32>() - 0.5).collect();
    let mut d1 = Vec::with_capacity(d0.len());
    for k in 0..count {
        let source = (k * 7919) % count;
        d1.extend(d0[source * DIM..][..DIM].iter().map(|x| x + 0.1 * (rng.random::<f32>() - 0.5)));
    }
    (normalised(d0), normalised(d1))
}

fn normalised(mut data: Vec<f32>) -> Vec<f32> {
    for row in data.chunks_exact_mut(DIM) {
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        row.iter_mut().for_each(|x| *x /= norm);
    }
    data
}

/// Best and median of `runs` timed calls, after one warm-up call.
fn time(runs: usize, mut f: impl FnMut()) -> (Duration, Duration) {
    f();
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed()
        })
        .collect();
    times.sort();
    (times[0], times[runs / 2])
}

fn row(what: &str, (best, median): (Duration, Duration), note: &str) {
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!("{what:<44} {:>9.1} {:>9.1}  {note}", ms(best), ms(median));
}

fn gemm_rows(n: usize, d0: &[f32], d1: &[f32], runs: usize) {
    let gflop = 2.0 * (n * n * DIM) as f64 / 1e9;
    let mut s = vec![0.0f32; n * n];
    let a = Descriptors { data: d0, count: n, dim: DIM };
    let b = Descriptors { data: d1, count: n, dim: DIM };
    let t = time(runs, || scaled_dot_products(a, b, 20.0, &mut s));
    row(&format!("GEMM {n}x{n}x{DIM}, gemm crate"), t, &format!("{:.0} GFLOP/s", gflop / t.0.as_secs_f64()));

    let cpu = Device::Cpu;
    let t0 = Tensor::from_slice(d0, (n, DIM), &cpu).expect("tensor");
    let t1 = Tensor::from_slice(d1, (n, DIM), &cpu).expect("tensor");
    let t1t = t1.t().expect("transpose");
    let t = time(runs, || {
        t0.matmul(&t1t).expect("matmul");
    });
    row(&format!("GEMM {n}x{n}x{DIM}, candle matmul"), t, &format!("{:.0} GFLOP/s", gflop / t.0.as_secs_f64()));
}

fn match_row(what: &str, matcher: &DualSoftmaxMatcher, n: usize, d0: &[f32], d1: &[f32], runs: usize) {
    let mut count = 0;
    let t = time(runs, || {
        count = matcher.match_descriptors(d0, n, d1, n, DIM).expect("match").len();
    });
    row(what, t, &format!("{count} matches"));
}

fn main() {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().expect("thread pool");
    pool.install(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(2025);
        println!("{THREADS} threads, {DIM}-d descriptors; times in ms (best, median)");
        println!("{:<44} {:>9} {:>9}", "case", "best", "median");

        let (d0, d1) = descriptor_pair(4096, &mut rng);
        gemm_rows(4096, &d0, &d1, 9);
        let whole = DualSoftmaxMatcher::default();
        match_row("match 4096x4096, whole S (one GEMM)", &whole, 4096, &d0, &d1, 9);
        let blocked = DualSoftmaxMatcher { memory_budget_bytes: 16 << 20, ..whole.clone() };
        match_row("match 4096x4096, blocked (16 MiB budget)", &blocked, 4096, &d0, &d1, 9);

        let (d0, d1) = descriptor_pair(8192, &mut rng);
        match_row("match 8192x8192, blocked (128 MiB budget)", &whole, 8192, &d0, &d1, 5);
    });
}
