//! What AMX's instructions cost on this CPU, one thread: a `tdpbf16ps`
//! (16x16 fp32 += 16x32 . 32x16 bf16), a `tileloadd` (16 rows of 64 bytes)
//! from L1 and from L2, and the order of loads and products of
//! `gemm::amx`'s inner loop (8 tile loads per 12 products, operands in L1),
//! with its tiles on cache lines and 16 bytes off them (as glibc's
//! 16-byte aligned buffers had put them).
//! `cargo bench --bench amx_tiles`.
//!
//! The inner loop's bound follows: with the loads' cost well above the
//! products', the fewest loads per product wins, and for bf16x3 with eight
//! tile registers that is the 2x2 block of accumulators (8 loads per 12
//! products; a 1x4 block needs 10, a 2x3 block with two operand registers
//! 22 per 18).
#[cfg(target_arch = "x86_64")]
fn main() {
    use std::arch::asm;
    use std::time::Instant;

    if !rdd_colmap::gemm::amx::supported() {
        println!("no AMX on this CPU");
        return;
    }
    // The kernel's own tile configuration (eight tiles of 16 rows x 64
    // bytes) on this thread, released when it is dropped.
    let _tiles = rdd_colmap::gemm::amx::BlockProduct::new();
    let runs = 2_000_000usize;
    let ns_each = |start: Instant, count: usize| start.elapsed().as_secs_f64() / count as f64 * 1e9;
    // Operands: 1 KB tiles from a 128 KB buffer (L2) or its first 8 KB (L1),
    // starting on a cache line as the kernel's do.
    let buffer = vec![0u16; 64 * 1024 + 64];
    let tiles = buffer[buffer.as_ptr().align_offset(64)..].as_ptr();

    let start = Instant::now();
    for _ in 0..runs / 4 {
        // SAFETY: tile registers only (the tiles hold zeros or earlier sums).
        unsafe {
            asm!(
                "tdpbf16ps tmm0, tmm4, tmm6",
                "tdpbf16ps tmm1, tmm4, tmm7",
                "tdpbf16ps tmm2, tmm5, tmm6",
                "tdpbf16ps tmm3, tmm5, tmm7",
                options(nostack, nomem)
            )
        };
    }
    println!("tdpbf16ps, four accumulators: {:.1} ns each", ns_each(start, runs));

    for (name, ring_kb) in [("L1, 8 KB", 8usize), ("L2, 128 KB", 128)] {
        let start = Instant::now();
        for i in 0..runs / 4 {
            // SAFETY: four consecutive tiles inside `buffer`.
            unsafe {
                let at = tiles.add((i * 4 % ring_kb) * 512);
                asm!("tileloadd tmm4, [{p} + {s}*1]", "tileloadd tmm5, [{p} + {s}*1 + 1024]", "tileloadd tmm6, [{p} + {s}*1 + 2048]", "tileloadd tmm7, [{p} + {s}*1 + 3072]",
                    p = in(reg) at, s = in(reg) 64usize, options(nostack, readonly));
            }
        }
        println!("tileloadd from {name}: {:.1} ns each", ns_each(start, runs));
    }

    for (name, shift) in [("on a cache line", 0usize), ("16 bytes off a line", 8)] {
        // SAFETY: still inside `buffer`, which has 64 values to spare.
        let tiles = unsafe { tiles.add(shift) };
        let start = Instant::now();
        for _ in 0..runs / 12 {
            // SAFETY: eight tiles inside `buffer`'s first 8 KB (plus the shift).
            unsafe {
                asm!(
                    "tileloadd tmm4, [{p} + {s}*1]", "tileloadd tmm5, [{p} + {s}*1 + 1024]", "tileloadd tmm6, [{p} + {s}*1 + 2048]", "tileloadd tmm7, [{p} + {s}*1 + 3072]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7", "tdpbf16ps tmm2, tmm5, tmm6", "tdpbf16ps tmm3, tmm5, tmm7",
                    "tileloadd tmm4, [{p} + {s}*1 + 4096]", "tileloadd tmm5, [{p} + {s}*1 + 5120]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7", "tdpbf16ps tmm2, tmm5, tmm6", "tdpbf16ps tmm3, tmm5, tmm7",
                    "tileloadd tmm6, [{p} + {s}*1 + 6144]", "tileloadd tmm7, [{p} + {s}*1 + 7168]",
                    "tdpbf16ps tmm0, tmm4, tmm6", "tdpbf16ps tmm1, tmm4, tmm7", "tdpbf16ps tmm2, tmm5, tmm6", "tdpbf16ps tmm3, tmm5, tmm7",
                    p = in(reg) tiles, s = in(reg) 64usize, options(nostack, readonly),
                );
            }
        }
        let per_product = ns_each(start, runs / 12 * 12);
        // A product of the bf16x3 scheme is a third of a 16x16x32 fp32 product.
        println!(
            "inner-loop order (8 loads, 12 products), tiles {name}: {per_product:.1} ns a product = {:.0} GFLOP/s of fp32 work a core",
            2.0 * 16.0 * 16.0 * 32.0 / 3.0 / per_product
        );
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn main() {
    println!("AMX is an x86-64 extension");
}
