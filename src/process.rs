//! Settings that belong to a whole process, for its entry points (the
//! binary's `main`, the benchmarks) to make once before any thread starts;
//! nothing in the library reads them.

/// Configures the allocator and candle's thread pool as the tool runs.
///
/// - candle's elementwise ops fan out to a thread pool whose workers
///   spin-wait; our kernels (rayon) do the heavy work, and on a busy
///   machine the spinning halved the training step rate. One thread unless
///   `CANDLE_NUM_THREADS` says otherwise (read when candle creates its pool).
/// - glibc serves every allocation above 128 KiB-32 MiB with a fresh `mmap`
///   and returns it on free, so each of the network's large intermediate
///   tensors was page-faulted in anew; served from the heap, which keeps
///   freed memory for reuse, they cost no system time.
pub fn configure() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
}

/// The peak resident memory of this process so far, in bytes.
#[cfg(target_os = "linux")]
pub fn peak_rss_bytes() -> Option<u64> {
    let mut usage = std::mem::MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage writes a whole rusage into the pointer it is given.
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, usage.as_mut_ptr()) } == 0;
    // SAFETY: a successful getrusage initialised it (and zeroed is a valid rusage).
    let usage = unsafe { usage.assume_init() };
    // Linux reports ru_maxrss in KiB.
    ok.then(|| usage.ru_maxrss as u64 * 1024)
}

/// Not measured off Linux.
#[cfg(not(target_os = "linux"))]
pub fn peak_rss_bytes() -> Option<u64> {
    None
}
