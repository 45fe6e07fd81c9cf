//! The similarity matrix `S = inv_temperature * d0 . d1^T`, whole or by row blocks.
//!
//! `S` is the only large object of the matcher (4 bytes per keypoint pair).
//! When it fits the memory budget it is computed once by a single GEMM;
//! otherwise it is produced a block of rows at a time, once for each pass of
//! the matcher, so that memory stays proportional to the block.

/// Descriptors of one image: `count` row-major rows of `dim` values.
#[derive(Clone, Copy, Debug)]
pub struct Descriptors<'a> {
    pub data: &'a [f32],
    pub count: usize,
    pub dim: usize,
}

impl<'a> Descriptors<'a> {
    /// Rows `start..start + count`.
    fn rows(&self, start: usize, count: usize) -> Descriptors<'a> {
        Descriptors { data: &self.data[start * self.dim..(start + count) * self.dim], count, dim: self.dim }
    }
}

/// Writes `scale * a . b^T` (a.count x b.count, row-major) into `out`.
///
/// The scale multiplies the finished dot products, as the reference does
/// (`(desc0 @ desc1.t()) * inv_temperature`).
pub fn scaled_dot_products(a: Descriptors, b: Descriptors, scale: f32, out: &mut [f32]) {
    debug_assert_eq!(a.dim, b.dim);
    debug_assert_eq!(out.len(), a.count * b.count);
    if a.count == 0 || b.count == 0 {
        return;
    }
    let threads = rayon::current_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    // SAFETY: the pointers and strides describe `out` (m x n, row-major),
    // `a` (m x k, row-major) and `b^T` (k x n: element (k, j) at j * dim + k),
    // all in bounds by the lengths checked above; `out` is not read.
    unsafe {
        gemm::gemm(
            a.count,
            b.count,
            a.dim,
            out.as_mut_ptr(),
            1,
            b.count as isize,
            false,
            a.data.as_ptr(),
            1,
            a.dim as isize,
            b.data.as_ptr(),
            b.dim as isize,
            1,
            0.0,
            scale,
            false,
            false,
            false,
            parallelism,
        );
    }
}

thread_local! {
    /// The buffer of `S` kept between the matches a thread runs: a fresh
    /// allocation of tens of MiB costs a page fault every 4 KiB on first
    /// touch, which is a sizeable part of a whole match.
    static SCRATCH: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Hands out `S` by blocks of rows, computing it once or on every pass.
pub struct SimilarityBlocks<'a> {
    d0: Descriptors<'a>,
    d1: Descriptors<'a>,
    scale: f32,
    block_rows: usize,
    /// All of `S` when one block covers every row, else the current block.
    buffer: Vec<f32>,
}

impl<'a> SimilarityBlocks<'a> {
    /// Plans blocks of `block_rows` rows; with `block_rows >= d0.count`, `S`
    /// is computed here, once.
    pub fn new(d0: Descriptors<'a>, d1: Descriptors<'a>, scale: f32, block_rows: usize) -> Self {
        let block_rows = block_rows.clamp(1, d0.count.max(1));
        let mut blocks = Self { d0, d1, scale, block_rows, buffer: SCRATCH.take() };
        if blocks.is_whole() {
            blocks.compute_block(0, d0.count);
        }
        blocks
    }

    /// A bound on `|S_ij|`: `|scale| max|d0_i| max|d1_j|` (Cauchy-Schwarz).
    pub fn magnitude_bound(&self) -> f32 {
        let max_norm =
            |d: &Descriptors| d.data.chunks_exact(d.dim.max(1)).map(|r| r.iter().map(|x| x * x).sum::<f32>()).fold(0.0, f32::max).sqrt();
        self.scale.abs() * max_norm(&self.d0) * max_norm(&self.d1)
    }

    fn is_whole(&self) -> bool {
        self.block_rows >= self.d0.count
    }

    fn compute_block(&mut self, start: usize, rows: usize) {
        self.buffer.resize(rows * self.d1.count, 0.0);
        scaled_dot_products(self.d0.rows(start, rows), self.d1, self.scale, &mut self.buffer);
    }

    /// Calls `visit(first_row, rows_of_S)` for every block, in row order.
    pub fn for_each_block(&mut self, mut visit: impl FnMut(usize, &[f32])) {
        if self.is_whole() {
            visit(0, &self.buffer);
            return;
        }
        for start in (0..self.d0.count).step_by(self.block_rows) {
            let rows = self.block_rows.min(self.d0.count - start);
            self.compute_block(start, rows);
            visit(start, &self.buffer);
        }
    }
}

impl Drop for SimilarityBlocks<'_> {
    fn drop(&mut self) {
        SCRATCH.set(std::mem::take(&mut self.buffer));
    }
}
