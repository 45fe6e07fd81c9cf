//! Single-precision matrix products for the network's linear layers: AMX
//! tiles with bf16x3 splitting where the CPU has them ([`amx`]), else the
//! `gemm` crate's AVX-512 (`x86-v4`) kernels.
//!
//! Measured with `cargo bench --bench gemm` on the encoder's shapes (58k
//! tokens x 256 -> 1024 etc., 2 threads, one run): AMX 245-336 GFLOP/s (in
//! fp32 operations), the `gemm` crate 201-266, candle's matmul 139-252;
//! earlier, Debian's OpenBLAS 0.3.21 gave 15-17 as detected on this virtual
//! CPU and 60-88 with OPENBLAS_CORETYPE=SkylakeX. The encoder's linear
//! layers are most of RDD's arithmetic, so they call this directly.

#[cfg(target_arch = "x86_64")]
pub mod amx;

/// `c = alpha * a . op(b) + beta * c`, row-major: `a` is `m x k`; `op(b)` is
/// `k x n`, stored as `b` (`k x n`) or, with `b_transposed`, as `n x k`.
///
/// A linear layer's product (`c += a . b^T`, `c` holding the bias) runs on
/// AMX tiles where the CPU has them ([`amx`]), the rest on the `gemm` crate.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_transposed: bool, c: &mut [f32], alpha: f32, beta: f32) {
    #[cfg(target_arch = "x86_64")]
    if b_transposed && alpha == 1.0 && beta == 1.0 && n.is_multiple_of(32) && m >= 32 && amx::available() {
        let done = amx::accumulate_a_bt(m, n, k, a, b, c);
        return sgemm_fp32(m - done, n, k, &a[done * k..], b, b_transposed, &mut c[done * n..], alpha, beta);
    }
    sgemm_fp32(m, n, k, a, b, b_transposed, c, alpha, beta)
}

/// [`sgemm`] on the `gemm` crate's fp32 kernels.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_fp32(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_transposed: bool, c: &mut [f32], alpha: f32, beta: f32) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "sgemm: operand sizes");
    if m == 0 || n == 0 {
        return;
    }
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    let (b_cs, b_rs) = if b_transposed { (k as isize, 1) } else { (1, n as isize) };
    // SAFETY: the asserted lengths cover row-major a (m x k), c
    // (m x n) and b under the strides above; gemm reads c only when beta != 0.
    unsafe {
        gemm::gemm(
            m, n, k, c.as_mut_ptr(), 1, n as isize, beta != 0.0, a.as_ptr(), 1, k as isize, b.as_ptr(), b_cs, b_rs,
            beta, alpha, false, false, false, parallelism,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], bt: bool) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * if bt { b[j * k + p] } else { b[p * n + j] }).sum();
            }
        }
        c
    }

    #[test]
    fn sgemm_agrees_with_the_definition() {
        let (m, n, k) = (37, 29, 53);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5).collect();
        for bt in [false, true] {
            let want = naive(m, n, k, &a, &b, bt);
            let mut got = vec![1f32; m * n];
            sgemm(m, n, k, &a, &b, bt, &mut got, 1.0, 0.0);
            assert!(want.iter().zip(&got).all(|(x, y)| (x - y).abs() < 1e-4));
            let mut acc = vec![1f32; m * n];
            sgemm(m, n, k, &a, &b, bt, &mut acc, 1.0, 1.0);
            assert!(want.iter().zip(&acc).all(|(x, y)| (x + 1.0 - y).abs() < 1e-4));
        }
    }
}
