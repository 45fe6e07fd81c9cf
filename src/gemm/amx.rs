//! Matrix products on Intel AMX tiles, with single-precision accuracy
//! recovered from bfloat16 parts.
//!
//! AMX multiplies bf16 tiles into fp32 accumulators at 2.0-2.9 TFLOP/s a
//! core on this CPU (a `tdpbf16ps` loop without loads), against ~110
//! GFLOP/s for fp32 AVX-512.
//! A bf16 value keeps 8 bits of an f32's 24, so each f32 is split into
//! `hi = bf16(x)` and `lo = bf16(x - hi)`, which together keep 16 bits, and
//! `a . b` is computed as `hi_a . hi_b + hi_a . lo_b + lo_a . hi_b` (the
//! "bf16x3" scheme of Henry et al., 2019): three bf16 products into the
//! same accumulators, relative error ~1e-5 per product instead of fp32's
//! 6e-8. An operand is stored split as its hi part, then its lo part.
//!
//! The instructions are written with `asm!`: Rust's AMX intrinsics and
//! feature detection are not stable.
use std::arch::asm;
use std::cell::Cell;
use std::sync::OnceLock;

use rayon::prelude::*;

use super::TASK_ROWS;
use crate::buffers::{line_slack, line_start, with_scratch};

/// Rows of a tile; a tile row is 64 bytes: 16 f32 or 32 bf16.
const ROWS: usize = 16;
/// Depth of one tile product (bf16 values in a row of an A tile).
const DEPTH: usize = 32;

/// The bf16 parts of a split operand, in their order along its depth.
const PARTS: [Part; 2] = [Part::Hi, Part::Lo];

#[derive(Clone, Copy)]
enum Part {
    Hi,
    Lo,
}

/// Whether the CPU has AMX-BF16 and the kernel lets this process use the
/// tile registers (Linux grants them on request, once per process).
pub fn supported() -> bool {
    static SUPPORTED: OnceLock<bool> = OnceLock::new();
    *SUPPORTED.get_or_init(|| cpu_has_amx() && request_tile_data())
}

fn cpu_has_amx() -> bool {
    // CPUID leaf 7: EDX bit 22 is AMX-BF16, bit 24 AMX-TILE.
    let leaf = std::arch::x86_64::__cpuid_count(7, 0);
    (leaf.edx >> 22) & 1 == 1 && (leaf.edx >> 24) & 1 == 1
}

#[cfg(target_os = "linux")]
fn request_tile_data() -> bool {
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: arch_prctl with these arguments only changes this process's
    // permission to use the AMX state.
    unsafe { libc::syscall(libc::SYS_arch_prctl, ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA) == 0 }
}

#[cfg(not(target_os = "linux"))]
fn request_tile_data() -> bool {
    false
}

/// Rows of A (and C) in one block product: two tiles of 16.
pub const BLOCK_ROWS: usize = 2 * ROWS;

/// `c += a . b^T` for `a` `m x k`, `b` `n x k` (a linear layer's weights),
/// `c` `m x n`, all row-major; `n` must be a multiple of 32. Computes the
/// first `m / 32 * 32` rows and returns how many it did (the caller takes
/// the rest).
pub fn accumulate_a_bt(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c: &mut [f32]) -> usize {
    assert!(a.len() >= m * k && c.len() >= m * n, "amx gemm: operand sizes");
    let packed = PackedB::new(n, k, b);
    let done = m / BLOCK_ROWS * BLOCK_ROWS;
    c[..done * n].par_chunks_mut(TASK_ROWS * n).zip(a[..done * k].par_chunks(TASK_ROWS * k)).for_each(|(c, a)| {
        let mut blocks = BlockProduct::new();
        // SAFETY: `c` holds the task's rows of n values.
        unsafe { blocks.multiply(a, &packed, Start::Output, c.as_mut_ptr()) };
    });
    done
}

/// What a block product adds to.
#[derive(Clone, Copy)]
pub enum Start<'a> {
    /// The values in C (`c += a . b^T`).
    Output,
    /// A bias row, C's values unread (`c = a . b^T + bias`): the
    /// accumulators are loaded with a zero row stride, so the bias is never
    /// copied into C first.
    Bias(&'a [f32]),
}

/// Products of whole 32-row blocks on one thread, which holds the tile
/// configuration while this lives.
pub struct BlockProduct {
    _tiles: Tiles,
}

thread_local! {
    /// Each thread's buffer of A's split rows, kept from one product to the
    /// next: a fresh, zeroed one per task is an allocation and a pass over
    /// memory per product.
    static SPLIT_A: Cell<Vec<u16>> = const { Cell::new(Vec::new()) };
}

impl BlockProduct {
    /// Configures this thread's tiles: use it on the thread that made it
    /// (inside one rayon task). No `Default`: making one has that side
    /// effect, which a default value should not hide.
    #[allow(clippy::new_without_default)]
    pub fn new() -> Self {
        Self { _tiles: Tiles::configure() }
    }

    /// `c = start + a . b^T` for the rows of `a` (`rows x b.k`, `rows` a
    /// multiple of 32); `c` `rows x b.n` (row-major, row stride `b.n`).
    ///
    /// # Safety
    /// `c` is valid for writes of `rows * b.n` values, and for reads with
    /// [`Start::Output`]; a [`Start::Bias`] row holds `b.n` values.
    pub unsafe fn multiply(&mut self, a: &[f32], b: &PackedB, start: Start, c: *mut f32) {
        let (depth, rows) = (split_depth(b.k), a.len() / b.k);
        assert!(rows.is_multiple_of(BLOCK_ROWS), "amx block: operand sizes");
        if let Start::Bias(bias) = start {
            assert!(bias.len() >= b.n, "amx block: bias length");
        }
        with_scratch(&SPLIT_A, rows * depth, |split_a| {
            split_rows(a, b.k, depth, split_a);
            multiply_block(split_a, depth, b.tiles(), b.n, start, c);
        });
    }
}

/// The depth of a split operand: its two parts, each `k` rounded up to
/// whole tiles (the padding is zero).
fn split_depth(k: usize) -> usize {
    PARTS.len() * segment(k)
}

/// The depth of one product's part: `k` rounded up to whole tiles.
fn segment(k: usize) -> usize {
    k.div_ceil(DEPTH) * DEPTH
}

/// Round to nearest even bf16 (NaN is not preserved: no input here is NaN).
#[inline(always)]
fn bf16_bits(x: f32) -> u16 {
    let bits = x.to_bits();
    ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
}

#[inline(always)]
fn part(x: f32, which: Part) -> u16 {
    let hi = bf16_bits(x);
    match which {
        Part::Hi => hi,
        Part::Lo => bf16_bits(x - f32::from_bits((hi as u32) << 16)),
    }
}

/// Where value `d` of split row `r` goes in A's tiled layout: each group
/// of 16 rows is a run of whole tiles (16 rows x 32 values, 1 KB), one per
/// 32-deep slice of the split depth. A tile load then reads 16 consecutive
/// cache lines; from split rows laid end to end it read lines a row (1-4
/// KB) apart, which share a few L1 sets.
#[inline(always)]
fn tiled(r: usize, d: usize, depth: usize) -> usize {
    (r / ROWS * depth + d / DEPTH * DEPTH) * ROWS + r % ROWS * DEPTH + d % DEPTH
}

/// Rows of `a` (`k` values each) split into `depth` bf16 values each (the
/// hi part, then the lo part), in the [`tiled`] layout.
fn split_rows(a: &[f32], k: usize, depth: usize, out: &mut [u16]) {
    if std::arch::is_x86_feature_detected!("avx512bf16") {
        // SAFETY: the CPU has the instructions.
        unsafe { split_rows_avx512(a, k, depth, out) }
    } else {
        split_rows_scalar(a, k, depth, out)
    }
}

fn split_rows_scalar(a: &[f32], k: usize, depth: usize, out: &mut [u16]) {
    let seg = segment(k);
    for (r, row) in a.chunks_exact(k).enumerate() {
        for (s, &which) in PARTS.iter().enumerate() {
            for i in 0..seg {
                out[tiled(r, s * seg + i, depth)] = row.get(i).map_or(0, |&x| part(x, which));
            }
        }
    }
}

/// [`split_rows_scalar`] 16 values at a time with `vcvtneps2bf16`, which
/// rounds to nearest even as [`bf16_bits`] does.
#[target_feature(enable = "avx512f,avx512bf16")]
fn split_rows_avx512(a: &[f32], k: usize, depth: usize, out: &mut [u16]) {
    use std::arch::x86_64::*;
    let seg = segment(k);
    let whole = k / 16 * 16;
    assert!(out.len() >= (a.len() / k).div_ceil(ROWS) * ROWS * depth, "amx split: output size");
    for (r, row) in a.chunks_exact(k).enumerate() {
        for i in (0..whole).step_by(16) {
            // 16 values from a multiple of 16 stay inside one 32-deep slice.
            let (hi_at, lo_at) = (tiled(r, i, depth), tiled(r, seg + i, depth));
            // SAFETY: `i + 16 <= k`; both runs of 16 lie inside row r's tiles, inside `out`.
            unsafe {
                let x = _mm512_loadu_ps(row.as_ptr().add(i));
                let hi: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(x));
                let hi_f = _mm512_castsi512_ps(_mm512_slli_epi32::<16>(_mm512_cvtepu16_epi32(hi)));
                let lo: __m256i = std::mem::transmute(_mm512_cvtneps_pbh(_mm512_sub_ps(x, hi_f)));
                _mm256_storeu_si256(out.as_mut_ptr().add(hi_at).cast(), hi);
                _mm256_storeu_si256(out.as_mut_ptr().add(lo_at).cast(), lo);
            }
        }
        for i in whole..seg {
            let x = row.get(i).copied();
            out[tiled(r, i, depth)] = x.map_or(0, |x| part(x, Part::Hi));
            out[tiled(r, seg + i, depth)] = x.map_or(0, |x| part(x, Part::Lo));
        }
    }
}

/// `b` (`n x k`) as AMX B tiles: for each block of 16 columns (rows of
/// `b`) and each 32-deep slice of the split depth, 16 rows of 16 column
/// pairs, `tile[r][col] = (B'[col][2r], B'[col][2r + 1])` (the VNNI layout
/// `tdpbf16ps` expects).
pub struct PackedB {
    n: usize,
    k: usize,
    /// The tiles from `start` on, which is on a cache line ([`line_start`]).
    values: Vec<u16>,
    start: usize,
}

impl PackedB {
    /// `n` must be a multiple of 32.
    ///
    /// Each block of 16 rows of `b` is split as A's rows are ([`split_rows`],
    /// vectorised), which puts 32 depth values of a row in a tile row; a
    /// B tile is that tile with its pairs of values transposed.
    pub fn new(n: usize, k: usize, b: &[f32]) -> Self {
        assert!(n.is_multiple_of(BLOCK_ROWS) && b.len() >= n * k, "amx gemm: B sizes");
        let depth = split_depth(k);
        let mut values = vec![0u16; n * depth + line_slack::<u16>()];
        let start = line_start(&values);
        values[start..start + n * depth].par_chunks_mut(ROWS * depth).enumerate().for_each(|(block, dst)| {
            let mut rows = vec![0u16; ROWS * depth];
            split_rows(&b[block * ROWS * k..][..ROWS * k], k, depth, &mut rows);
            for (src, dst) in rows.chunks_exact(ROWS * DEPTH).zip(dst.chunks_exact_mut(ROWS * DEPTH)) {
                // Pair p of row `col` goes to row p, pair `col`.
                for col in 0..ROWS {
                    for p in 0..DEPTH / 2 {
                        let (from, to) = (col * DEPTH + 2 * p, p * DEPTH + 2 * col);
                        dst[to..to + 2].copy_from_slice(&src[from..from + 2]);
                    }
                }
            }
        });
        Self { n, k, values, start }
    }

    fn tiles(&self) -> &[u16] {
        &self.values[self.start..self.start + self.n * split_depth(self.k)]
    }
}

/// The tile configuration of this thread, released when dropped: eight
/// 16 x 64-byte tiles (0-3 the fp32 accumulators of a 32 x 32 block of C,
/// 4-5 two A tiles, 6-7 two B tiles).
struct Tiles;

impl Tiles {
    fn configure() -> Self {
        let mut config = [0u8; 64];
        config[0] = 1; // palette 1
        for t in 0..8 {
            config[16 + 2 * t] = 64; // bytes a row
            config[48 + t] = ROWS as u8;
        }
        // SAFETY: a valid palette-1 configuration; the process has the tile
        // permission (`supported`).
        unsafe { asm!("ldtilecfg [{0}]", in(reg) config.as_ptr(), options(nostack, readonly)) };
        Tiles
    }
}

impl Drop for Tiles {
    fn drop(&mut self) {
        // SAFETY: releases this thread's tile state.
        unsafe { asm!("tilerelease", options(nostack, nomem)) };
    }
}

/// `c[rows x n] = start + A'[rows x depth] . B'`, 32 x 32 blocks of C at a
/// time. Column blocks outermost: one block of B (32 columns, ~32 KB) stays
/// in L1 while every row block of A uses it, instead of all of B (~1 MB)
/// streaming through L2 for each 32 rows.
///
/// # Safety
/// Tiles configured by [`Tiles::configure`] on this thread; `split_a` holds
/// whole 32-row blocks of split rows of `depth` values ([`tiled`]),
/// `packed_b` n / 16 column blocks of `depth / 32` tiles; `c` and `start`
/// as in [`BlockProduct::multiply`].
unsafe fn multiply_block(split_a: &[u16], depth: usize, packed_b: &[u16], n: usize, start: Start, c: *mut f32) {
    for col in (0..n).step_by(2 * ROWS) {
        for block in 0..split_a.len() / (BLOCK_ROWS * depth) {
            let a = split_a.as_ptr().add(block * BLOCK_ROWS * depth);
            multiply_tile_block(a, depth, packed_b, n, start, c.add(block * BLOCK_ROWS * n), col);
        }
    }
}

/// One 32 x 32 block of C: rows 0..32 of `c`, columns `col..col + 32`.
#[inline(always)]
unsafe fn multiply_tile_block(a0: *const u16, depth: usize, packed_b: &[u16], n: usize, start: Start, c: *mut f32, col: usize) {
    // A and B tiles alike are 16 rows of 64 bytes, back to back.
    let (a_stride, c_stride, b_stride) = (DEPTH * 2, n * 4, DEPTH * 2);
    let a1 = a0.add(ROWS * depth);
    let c00 = c.add(col);
    let c10 = c00.add(ROWS * n);
    let b0 = packed_b.as_ptr().add(col * depth);
    let b1 = b0.add(ROWS * depth);
    let (s00, s01, s10, s11, ss) = match start {
        Start::Output => (c00.cast_const(), c00.add(ROWS).cast_const(), c10.cast_const(), c10.add(ROWS).cast_const(), c_stride),
        // Row stride 0: every row of the accumulator is the bias.
        Start::Bias(bias) => {
            (bias.as_ptr().add(col), bias.as_ptr().add(col + ROWS), bias.as_ptr().add(col), bias.as_ptr().add(col + ROWS), 0)
        }
    };
    asm!(
        "tileloadd tmm0, [{s00} + {ss}*1]",
        "tileloadd tmm1, [{s01} + {ss}*1]",
        "tileloadd tmm2, [{s10} + {ss}*1]",
        "tileloadd tmm3, [{s11} + {ss}*1]",
        s00 = in(reg) s00, s01 = in(reg) s01, s10 = in(reg) s10, s11 = in(reg) s11, ss = in(reg) ss,
        options(nostack, readonly),
    );
    // Per 32-deep slice, the three products in the order that reloads
    // fewest tiles: lo_a.hi_b, then (new A) hi_a.hi_b, then (new B)
    // hi_a.lo_b: 8 tile loads for 12 products instead of 12. Tile loads,
    // not products, bound this loop.
    let lo = depth / 2 / DEPTH * ROWS * DEPTH;
    for t in 0..depth / 2 / DEPTH {
        let tile = t * ROWS * DEPTH;
        let (a0, a1, b0, b1) = (a0.add(tile), a1.add(tile), b0.add(tile), b1.add(tile));
        asm!(
            "tileloadd tmm4, [{a0l} + {as}*1]",
            "tileloadd tmm5, [{a1l} + {as}*1]",
            "tileloadd tmm6, [{b0} + {bs}*1]",
            "tileloadd tmm7, [{b1} + {bs}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "tileloadd tmm4, [{a0} + {as}*1]",
            "tileloadd tmm5, [{a1} + {as}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "tileloadd tmm6, [{b0l} + {bs}*1]",
            "tileloadd tmm7, [{b1l} + {bs}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            a0 = in(reg) a0, a1 = in(reg) a1, a0l = in(reg) a0.add(lo), a1l = in(reg) a1.add(lo), as = in(reg) a_stride,
            b0 = in(reg) b0, b1 = in(reg) b1, b0l = in(reg) b0.add(lo), b1l = in(reg) b1.add(lo), bs = in(reg) b_stride,
            options(nostack, readonly),
        );
    }
    asm!(
        "tilestored [{c00} + {cs}*1], tmm0",
        "tilestored [{c01} + {cs}*1], tmm1",
        "tilestored [{c10} + {cs}*1], tmm2",
        "tilestored [{c11} + {cs}*1], tmm3",
        c00 = in(reg) c00, c01 = in(reg) c00.add(ROWS), c10 = in(reg) c10, c11 = in(reg) c10.add(ROWS), cs = in(reg) c_stride,
        options(nostack),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_parts_keep_sixteen_bits() {
        for x in [1.0f32, -3.3, 1e-3, 12345.678, -0.1] {
            let (hi, lo) = (f32::from_bits((part(x, Part::Hi) as u32) << 16), f32::from_bits((part(x, Part::Lo) as u32) << 16));
            assert!(((hi + lo) - x).abs() <= x.abs() * 2f32.powi(-16), "{x}: {hi} + {lo}");
        }
    }

    #[test]
    fn vector_split_is_the_scalar_split() {
        if !std::arch::is_x86_feature_detected!("avx512bf16") {
            eprintln!("no AVX512-BF16 on this CPU: the scalar split serves");
            return;
        }
        let k = 45; // two vectors and a tail, padded to 64
        let a: Vec<f32> = (0..3 * k).map(|i| ((i * 7919) % 97) as f32 / 9.7 - 5.0 + 1e-4 * i as f32).collect();
        let depth = split_depth(k);
        // Three rows fill the first three rows of each of their tiles.
        let (mut scalar, mut vector) = (vec![1u16; ROWS * depth], vec![1u16; ROWS * depth]);
        split_rows_scalar(&a, k, depth, &mut scalar);
        // SAFETY: checked above.
        unsafe { split_rows_avx512(&a, k, depth, &mut vector) };
        assert_eq!(scalar, vector);
    }

    #[test]
    fn bias_start_ignores_the_output() {
        if !supported() {
            eprintln!("no AMX on this CPU: the AVX-512 path serves every product");
            return;
        }
        let (n, k) = (64, 40);
        let a: Vec<f32> = (0..BLOCK_ROWS * k).map(|i| ((i * 31) % 17) as f32 / 17.0 - 0.5).collect();
        let b: Vec<f32> = (0..n * k).map(|i| ((i * 13) % 11) as f32 / 11.0 - 0.5).collect();
        let bias: Vec<f32> = (0..n).map(|j| j as f32).collect();
        let packed = PackedB::new(n, k, &b);
        let mut c = vec![f32::NAN; BLOCK_ROWS * n];
        let mut blocks = BlockProduct::new();
        // SAFETY: `c` holds 32 rows of n values; the bias n values.
        unsafe { blocks.multiply(&a, &packed, Start::Bias(&bias), c.as_mut_ptr()) };
        for i in 0..BLOCK_ROWS {
            for j in 0..n {
                let exact: f32 = (0..k).map(|p| a[i * k + p] * b[j * k + p]).sum::<f32>() + bias[j];
                assert!((c[i * n + j] - exact).abs() < 1e-4, "({i}, {j}): {} vs {exact}", c[i * n + j]);
            }
        }
    }

    #[test]
    fn agrees_with_the_definition_to_single_precision_scale() {
        if !supported() {
            eprintln!("no AMX on this CPU: the AVX-512 path serves every product");
            return;
        }
        let (m, n, k) = (70, 64, 300);
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 7919) % 97) as f32 / 97.0 - 0.5).collect();
        let b: Vec<f32> = (0..n * k).map(|i| ((i * 104729) % 89) as f32 / 89.0 - 0.5).collect();
        let mut c: Vec<f32> = (0..m * n).map(|i| (i % 5) as f32).collect();
        let done = accumulate_a_bt(m, n, k, &a, &b, &mut c);
        assert_eq!(done, 64);
        for i in 0..done {
            for j in 0..n {
                let exact: f64 = (0..k).map(|p| a[i * k + p] as f64 * b[j * k + p] as f64).sum::<f64>() + ((i * n + j) % 5) as f64;
                let scale: f64 = (0..k).map(|p| (a[i * k + p] as f64 * b[j * k + p] as f64).abs()).sum();
                assert!((c[i * n + j] as f64 - exact).abs() <= 1e-5 * scale, "({i}, {j}): {} vs {exact}", c[i * n + j]);
            }
        }
        assert!(c[done * n..].iter().enumerate().all(|(i, &v)| v == ((done * n + i) % 5) as f32), "rows past `done` untouched");
    }
}
