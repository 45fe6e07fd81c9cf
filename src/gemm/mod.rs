//! Single-precision matrix products for the network's linear layers: AMX
//! tiles with bf16x3 splitting where the CPU has them ([`amx`]), else the
//! `gemm` crate's fp32 kernels (AVX-512 with `x86-v4`, or AVX2, as the CPU
//! has them).
//!
//! The encoder's linear layers are most of RDD's arithmetic, so they call
//! this directly rather than candle's matmul or a system BLAS, both slower
//! on these shapes (`cargo bench --bench gemm`; figures in
//! `docs/performance.md`).

#[cfg(target_arch = "x86_64")]
pub mod amx;

use std::cell::Cell;

use crate::buffers::{par_overwrite, with_scratch};

/// The arithmetic of the CPU matrix products: a choice a model's options
/// carry, resolved against what the CPU has by [`Gemm::new`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GemmArithmetic {
    /// AMX tiles with bf16x3 splitting where the CPU has them, else fp32.
    #[default]
    Fastest,
    /// fp32 on every CPU (the `gemm` crate).
    Fp32,
}

/// The matrix products of one [`GemmArithmetic`] on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gemm {
    amx: bool,
}

impl Default for Gemm {
    fn default() -> Self {
        Self::new(GemmArithmetic::Fastest)
    }
}

impl Gemm {
    /// The products `arithmetic` asks for, on AMX only where the CPU and
    /// the kernel allow it.
    pub fn new(arithmetic: GemmArithmetic) -> Self {
        #[cfg(target_arch = "x86_64")]
        let amx = arithmetic == GemmArithmetic::Fastest && amx::supported();
        #[cfg(not(target_arch = "x86_64"))]
        let amx = false;
        Self { amx }
    }

    /// fp32 products.
    pub fn fp32() -> Self {
        Self { amx: false }
    }

    /// Whether linear layers' products run on AMX tiles.
    pub fn on_amx(self) -> bool {
        self.amx
    }

    /// `c = alpha * a . op(b) + beta * c`, row-major: `a` is `m x k`; `op(b)` is
    /// `k x n`, stored as `b` (`k x n`) or, with `b_transposed`, as `n x k`.
    ///
    /// A linear layer's product (`c += a . b^T`, `c` holding the bias) runs on
    /// AMX tiles where they are on ([`amx`]), the rest on the `gemm` crate.
    #[allow(clippy::too_many_arguments)]
    pub fn sgemm(self, m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_transposed: bool, c: &mut [f32], alpha: f32, beta: f32) {
        #[cfg(target_arch = "x86_64")]
        if self.amx && b_transposed && alpha == 1.0 && beta == 1.0 && n.is_multiple_of(32) && m >= 32 {
            let done = amx::accumulate_a_bt(m, n, k, a, b, c);
            return sgemm_fp32(m - done, n, k, &a[done * k..], b, b_transposed, &mut c[done * n..], alpha, beta);
        }
        sgemm_fp32(m, n, k, a, b, b_transposed, c, alpha, beta)
    }

    /// Bound on the error of a dot product of `depth` terms as these
    /// products and the layers compute it, relative to `sum |a_i b_i|`. On
    /// AMX, bf16x3 drops `lo_a lo_b` and what each operand's two bf16 parts
    /// leave of it, each within 2^-16 of `|a b|`; fp32's rounding adds at
    /// most 2^-24 a term (product and sum) on every path.
    pub fn dot_error_bound(self, depth: usize) -> f32 {
        let split = if self.amx { 3.0 * 2f32.powi(-16) } else { 0.0 };
        split + (depth + 1) as f32 * 2f32.powi(-24)
    }

    /// A linear layer, `epilogue(x . W^T + b)`, over the rows of `x`, in
    /// parallel tasks of [`task_rows`] rows.
    ///
    /// Each task's products start from the bias (so the output is written
    /// once, never pre-filled) and the epilogue runs on the task's rows while
    /// they are in cache.
    pub fn linear(self, x: &[f32], layer: LinearWeights, epilogue: RowsOp) -> Vec<f32> {
        let (n, k) = (layer.outputs(), layer.inputs());
        let m = x.len() / k.max(1);
        let prepared = Prepared::new(layer, m, self);
        per_task(m, n, prepared.on_amx(), |first, out| {
            prepared.rows(&x[first * k..][..out.len() / n * k], out);
            epilogue(out);
        })
    }

    /// Two linear layers with an activation between, `second(activation(first(x)))`,
    /// plus `residual` (`m x n`, ConvNeXt's skip connection) where given: the
    /// kernel under the model's feed-forward layers (`model::layers::feed_forward`).
    ///
    /// Each task's rows go through both layers at once, so the wide hidden
    /// activations (`rows x ffn_dim`) only ever exist a task at a time, in
    /// L2: no pass over memory fills, activates or re-reads them, and no
    /// fresh pages are touched for them. On AMX a task's four 32-row blocks
    /// share each block of packed weights while it is in L1.
    pub fn chained_linears(
        self,
        x: &[f32],
        first: LinearWeights,
        activation: RowsOp,
        second: LinearWeights,
        residual: Option<&[f32]>,
    ) -> Vec<f32> {
        let (k, n) = (first.inputs(), second.outputs());
        let m = x.len() / k.max(1);
        assert!(residual.is_none_or(|r| r.len() == m * n), "chained_linears: residual size");
        let network = ChainedLinears::new(first, activation, second, m, self);
        per_task(m, n, network.on_amx(), |first_row, out| {
            network.rows(&x[first_row * k..][..out.len() / n * k], out);
            if let Some(residual) = residual {
                add_rows(out, &residual[first_row * n..]);
            }
        })
    }
}

/// [`Gemm::sgemm`] on the `gemm` crate's fp32 kernels.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_fp32(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], b_transposed: bool, c: &mut [f32], alpha: f32, beta: f32) {
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    gemm_crate(parallelism, m, n, k, a, b, b_transposed, c, alpha, beta)
}

/// `c = a^T . b + beta * c`, row-major: `a` is stored `k x m`, `b` `k x n`,
/// `c` `m x n`. The backward passes' weight gradients (`dY^T . X`) and
/// input patches (`W^T . dY`) are products of this form; on the `gemm`
/// crate, which reads any strides.
pub fn sgemm_a_transposed(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c: &mut [f32], beta: f32) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "sgemm_a_transposed: operand sizes");
    if m == 0 || n == 0 {
        return;
    }
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    // SAFETY: the asserted lengths cover c (m x n, row-major), a^T (element
    // (i, l) at a[l * m + i]) and b (k x n, row-major) under these strides;
    // gemm reads c only when beta != 0.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            beta != 0.0,
            a.as_ptr(),
            m as isize,
            1,
            b.as_ptr(),
            1,
            n as isize,
            beta,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// One linear layer's weights: `weight` `n x k` (PyTorch's layout), `bias` `n`.
#[derive(Clone, Copy)]
pub struct LinearWeights<'a> {
    pub weight: &'a [f32],
    pub bias: &'a [f32],
}

impl LinearWeights<'_> {
    fn outputs(&self) -> usize {
        self.bias.len()
    }

    fn inputs(&self) -> usize {
        self.weight.len() / self.bias.len().max(1)
    }
}

/// An in-place operation on a block of a layer's output rows (an
/// activation), applied while the block is in cache.
pub type RowsOp<'a> = &'a (dyn Fn(&mut [f32]) + Sync);

/// Output rows a task computes before its epilogue, on AMX: as many 32-row
/// blocks as keep a layer's output of a few hundred values in L2.
const TASK_ROWS: usize = 4 * 32;

/// The same on the `gemm` crate, which packs the weights into its own
/// panels on every call: larger tasks pay for that packing less often, up to
/// where a task's rows no longer stay in cache (the sizes measured are in
/// `docs/performance.md`).
const FP32_TASK_ROWS: usize = 512;

/// The rows of each task over `m` rows: at most [`TASK_ROWS`] where the
/// products run on AMX (whole 32-row blocks), else [`FP32_TASK_ROWS`], and
/// as few fewer as make every thread's share equal. ConvNeXt's last stage
/// has 672 rows at 1024 px: in tasks of 512 and 160 rows one of two
/// threads sat idle most of the time.
fn task_rows(m: usize, on_amx: bool) -> usize {
    let (most, multiple) = if on_amx { (TASK_ROWS, 32) } else { (FP32_TASK_ROWS, 8) };
    let threads = rayon::current_num_threads().max(1);
    let rounds = m.div_ceil(threads * most).max(1);
    m.div_ceil(rounds * threads).next_multiple_of(multiple).min(most)
}

/// Two linear layers with an activation between, ready for tasks of rows.
pub(crate) struct ChainedLinears<'a> {
    first: Prepared<'a>,
    activation: RowsOp<'a>,
    second: Prepared<'a>,
}

impl<'a> ChainedLinears<'a> {
    /// Ready for up to `m` rows.
    pub(crate) fn new(first: LinearWeights<'a>, activation: RowsOp<'a>, second: LinearWeights<'a>, m: usize, gemm: Gemm) -> Self {
        Self { first: Prepared::new(first, m, gemm), activation, second: Prepared::new(second, m, gemm) }
    }

    fn on_amx(&self) -> bool {
        self.first.on_amx() || self.second.on_amx()
    }

    /// The rows of each task over `m` rows ([`task_rows`]).
    pub(crate) fn task_rows(&self, m: usize) -> usize {
        task_rows(m, self.on_amx())
    }

    /// `out = second(activation(first(x)))` for the rows of `x`, on this
    /// thread, the hidden activations in its scratch buffer.
    pub(crate) fn rows(&self, x: &[f32], out: &mut [f32]) {
        let rows = x.len() / self.first.layer.inputs();
        with_scratch(&HIDDEN, rows * self.first.layer.outputs(), |inner| {
            self.first.rows(x, inner);
            (self.activation)(inner);
            self.second.rows(inner, out);
        });
    }
}

/// `out += residual`, over `out`'s length.
fn add_rows(out: &mut [f32], residual: &[f32]) {
    out.iter_mut().zip(residual).for_each(|(o, r)| *o += r);
}

thread_local! {
    /// Each thread's buffer of a feed-forward task's hidden activations.
    static HIDDEN: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// `m x n` values computed in parallel tasks of [`task_rows`] rows:
/// `task(first_row, rows)` must write every value of its rows.
fn per_task(m: usize, n: usize, on_amx: bool, task: impl Fn(usize, &mut [f32]) + Sync) -> Vec<f32> {
    let rows = task_rows(m, on_amx);
    par_overwrite(m * n, rows * n, |i, out| task(i * rows, out))
}

/// A linear layer's weights as a task's products read them: packed into
/// AMX tiles once per call where the CPU has them and the layer fits them,
/// else as given (the `gemm` crate packs its own panels).
pub(crate) struct Prepared<'a> {
    layer: LinearWeights<'a>,
    #[cfg(target_arch = "x86_64")]
    tiles: Option<amx::PackedB>,
}

impl<'a> Prepared<'a> {
    /// Ready for products over up to `m` rows (AMX, where `gemm` is on it,
    /// takes a layer only where it has a whole 32-row block).
    pub(crate) fn new(layer: LinearWeights<'a>, m: usize, gemm: Gemm) -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let (n, k) = (layer.outputs(), layer.inputs());
            let amx_fits = gemm.amx && n.is_multiple_of(amx::BLOCK_ROWS) && m >= amx::BLOCK_ROWS;
            Self { layer, tiles: amx_fits.then(|| amx::PackedB::new(n, k, layer.weight)) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (m, gemm);
            Self { layer }
        }
    }

    /// Whether the products run on AMX tiles.
    fn on_amx(&self) -> bool {
        #[cfg(target_arch = "x86_64")]
        return self.tiles.is_some();
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// `out = x . W^T + b` on this thread: whole 32-row blocks on AMX
    /// where there are tiles, the other rows on the `gemm` crate.
    pub(crate) fn rows(&self, x: &[f32], out: &mut [f32]) {
        let (n, k) = (self.layer.outputs(), self.layer.inputs());
        let rows = x.len() / k;
        let done = self.amx_rows(x, out);
        let rest = &mut out[done * n..rows * n];
        for row in rest.chunks_exact_mut(n) {
            row.copy_from_slice(self.layer.bias);
        }
        gemm_crate(gemm::Parallelism::None, rows - done, n, k, &x[done * k..], self.layer.weight, true, rest, 1.0, 1.0);
    }

    /// The leading whole 32-row blocks of [`Self::rows`] on AMX; returns
    /// how many rows it computed.
    #[cfg(target_arch = "x86_64")]
    fn amx_rows(&self, x: &[f32], out: &mut [f32]) -> usize {
        let Some(tiles) = &self.tiles else { return 0 };
        let whole = x.len() / self.layer.inputs() / amx::BLOCK_ROWS * amx::BLOCK_ROWS;
        if whole == 0 {
            // No block to multiply: leave the tiles unconfigured.
            return 0;
        }
        // SAFETY: `out` holds the task's rows of n values; the bias n values.
        unsafe {
            amx::BlockProduct::new().multiply(&x[..whole * self.layer.inputs()], tiles, amx::Start::Bias(self.layer.bias), out.as_mut_ptr())
        };
        whole
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn amx_rows(&self, _x: &[f32], _out: &mut [f32]) -> usize {
        0
    }
}

#[allow(clippy::too_many_arguments)]
fn gemm_crate(
    parallelism: gemm::Parallelism,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    b: &[f32],
    b_transposed: bool,
    c: &mut [f32],
    alpha: f32,
    beta: f32,
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n, "sgemm: operand sizes");
    if m == 0 || n == 0 {
        return;
    }
    let (b_cs, b_rs) = if b_transposed { (k as isize, 1) } else { (1, n as isize) };
    // SAFETY: the asserted lengths cover row-major a (m x k), c
    // (m x n) and b under the strides above; gemm reads c only when beta != 0.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            beta != 0.0,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            b_cs,
            b_rs,
            beta,
            alpha,
            false,
            false,
            false,
            parallelism,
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

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len).map(|i| ((i * seed) % 97) as f32 / 97.0 - 0.5).collect()
    }

    /// `x . W^T + b`, row by row.
    fn naive_linear(x: &[f32], w: &[f32], b: &[f32]) -> Vec<f32> {
        let k = w.len() / b.len();
        x.chunks_exact(k)
            .flat_map(|row| w.chunks_exact(k).zip(b).map(|(wr, bj)| bj + row.iter().zip(wr).map(|(p, q)| p * q).sum::<f32>()))
            .collect()
    }

    fn abs(v: &[f32]) -> Vec<f32> {
        v.iter().map(|x| x.abs()).collect()
    }

    /// Whether `got` is within `bound` of `want`, value by value.
    fn within(got: &[f32], want: &[f32], bound: &[f32]) -> bool {
        got.len() == want.len() && got.iter().zip(want).zip(bound).all(|((g, w), b)| (g - w).abs() <= *b)
    }

    /// On both arithmetics (AMX is fp32 where the CPU has none): each
    /// output within [`Gemm::dot_error_bound`] of its `sum |x w| + |b|`;
    /// the second layer adds what the first's error becomes through it.
    #[test]
    fn linear_and_chained_linears_agree_with_the_definition() {
        // 1061 rows: whole tasks (128 rows on AMX; on the gemm crate as
        // many as share the rows evenly, at most 512), a partial task and,
        // on AMX, a partial 32-row block.
        let (m, k, hidden, n) = (1061, 40, 64, 32);
        let x = values(m * k, 7919);
        let (w1, b1, w2, b2) = (values(hidden * k, 104729), values(hidden, 31), values(n * hidden, 613), values(n, 17));
        let (first, second) = (LinearWeights { weight: &w1, bias: &b1 }, LinearWeights { weight: &w2, bias: &b2 });
        let relu = |v: &mut [f32]| v.iter_mut().for_each(|x| *x = x.max(0.0));
        let mut want_hidden = naive_linear(&x, &w1, &b1);
        relu(&mut want_hidden);
        let want = naive_linear(&want_hidden, &w2, &b2);
        let residual = values(m * n, 541);
        let with_residual: Vec<f32> = want.iter().zip(&residual).map(|(w, r)| w + r).collect();
        for gemm in [Gemm::fp32(), Gemm::new(GemmArithmetic::Fastest)] {
            let hidden_bound: Vec<f32> = naive_linear(&abs(&x), &abs(&w1), &abs(&b1)).iter().map(|v| gemm.dot_error_bound(k) * v).collect();
            let through_second = naive_linear(&hidden_bound, &abs(&w2), &vec![0.0; n]);
            let out_bound: Vec<f32> = naive_linear(&abs(&want_hidden), &abs(&w2), &abs(&b2))
                .iter()
                .zip(&through_second)
                .zip(&residual)
                .map(|((v, t), r)| gemm.dot_error_bound(hidden + 1) * (v + r.abs()) + t)
                .collect();
            assert!(within(&gemm.linear(&x, first, &relu), &want_hidden, &hidden_bound), "linear, {gemm:?}");
            assert!(within(&gemm.chained_linears(&x, first, &relu, second, None), &want, &out_bound), "chained_linears, {gemm:?}");
            let got = gemm.chained_linears(&x, first, &relu, second, Some(&residual));
            assert!(within(&got, &with_residual, &out_bound), "chained_linears with residual, {gemm:?}");
        }
    }

    #[test]
    fn sgemm_agrees_with_the_definition() {
        let (m, n, k) = (37, 29, 53);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5).collect();
        // n = 29 is no multiple of 32, so every product is fp32: 53 terms
        // under 0.25 in magnitude round to within 54 * 2^-24 * 13.25 = 4.3e-5.
        let gemm = Gemm::new(GemmArithmetic::Fastest);
        for bt in [false, true] {
            let want = naive(m, n, k, &a, &b, bt);
            let mut got = vec![1f32; m * n];
            gemm.sgemm(m, n, k, &a, &b, bt, &mut got, 1.0, 0.0);
            assert!(want.iter().zip(&got).all(|(x, y)| (x - y).abs() < 1e-4));
            let mut acc = vec![1f32; m * n];
            gemm.sgemm(m, n, k, &a, &b, bt, &mut acc, 1.0, 1.0);
            assert!(want.iter().zip(&acc).all(|(x, y)| (x + 1.0 - y).abs() < 1e-4));
        }
    }

    #[test]
    fn sgemm_a_transposed_agrees_with_the_definition() {
        let (m, n, k) = (37, 29, 53);
        let a_t: Vec<f32> = (0..k * m).map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5).collect();
        let a: Vec<f32> = (0..m * k).map(|i| a_t[(i % k) * m + i / k]).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5).collect();
        let want = naive(m, n, k, &a, &b, false);
        // 53 products of values under 0.5 in magnitude: rounding error under 54 * 2^-24 * 13.25 = 4.3e-5.
        let mut got = vec![1f32; m * n];
        sgemm_a_transposed(m, n, k, &a_t, &b, &mut got, 0.0);
        assert!(want.iter().zip(&got).all(|(x, y)| (x - y).abs() < 1e-4));
        sgemm_a_transposed(m, n, k, &a_t, &b, &mut got, 1.0);
        assert!(want.iter().zip(&got).all(|(x, y)| (2.0 * x - y).abs() < 2e-4));
    }
}
