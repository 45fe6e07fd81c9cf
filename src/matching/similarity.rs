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
        Descriptors {
            data: &self.data[start * self.dim..(start + count) * self.dim],
            count,
            dim: self.dim,
        }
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
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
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

/// Hands out `S` by blocks of rows, computing it once or on every pass.
pub struct SimilarityBlocks<'a> {
    d0: Descriptors<'a>,
    d1: Descriptors<'a>,
    scale: f32,
    block_rows: usize,
    /// The whole of `S` when it fits the budget.
    whole: Option<Vec<f32>>,
    /// The reused buffer of one block otherwise.
    block: Vec<f32>,
}

impl<'a> SimilarityBlocks<'a> {
    /// Plans blocks of `block_rows` rows (all rows when `block_rows >= d0.count`).
    pub fn new(d0: Descriptors<'a>, d1: Descriptors<'a>, scale: f32, block_rows: usize) -> Self {
        let block_rows = block_rows.clamp(1, d0.count.max(1));
        let whole = (block_rows >= d0.count).then(|| {
            let mut s = vec![0.0; d0.count * d1.count];
            scaled_dot_products(d0, d1, scale, &mut s);
            s
        });
        Self {
            d0,
            d1,
            scale,
            block_rows,
            whole,
            block: Vec::new(),
        }
    }

    /// Calls `visit(first_row, rows_of_S)` for every block, in row order.
    pub fn for_each_block(&mut self, mut visit: impl FnMut(usize, &[f32])) {
        let n1 = self.d1.count;
        if let Some(s) = &self.whole {
            visit(0, s);
            return;
        }
        for start in (0..self.d0.count).step_by(self.block_rows) {
            let rows = self.block_rows.min(self.d0.count - start);
            self.block.resize(rows * n1, 0.0);
            scaled_dot_products(
                self.d0.rows(start, rows),
                self.d1,
                self.scale,
                &mut self.block,
            );
            visit(start, &self.block);
        }
    }
}
