//! `rdd-colmap`: RDD features into COLMAP. A thin layer over the library:
//! argument parsing, progress, and error reporting with context.
mod cli;

use std::process::ExitCode;

use clap::Parser;

/// glibc serves every allocation above 128 KiB-32 MiB with a fresh `mmap`
/// and returns it on free, so each of the network's large intermediate
/// tensors is page-faulted in anew: 3.5 s of system time in a 10.4 s
/// full-size extraction. Serving them from the heap, which keeps freed
/// memory for reuse, cut the system time to 0.6 s and the run to 8.8 s,
/// with peak RSS unchanged (950 MB).
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
        libc::mallopt(libc::M_TOP_PAD, 256 << 20);
    }
}

fn main() -> ExitCode {
    // candle's elementwise ops fan out to a thread pool whose workers
    // spin-wait; our own kernels (rayon) do the heavy work, and on a busy
    // machine the spinning halved the training step rate. One thread unless
    // the user says otherwise (set before candle creates its pool).
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    keep_freed_memory();
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {}", one_line(&err));
            ExitCode::from(1)
        }
    }
}

/// The error and its causes on one line, whatever the underlying messages
/// contain, each cause once: the library's typed errors already name their
/// source in their own message, which `{:#}` then repeated.
fn one_line(err: &anyhow::Error) -> String {
    let mut message = String::new();
    for cause in err.chain().map(|c| c.to_string()) {
        if !message.contains(&cause) {
            if !message.is_empty() {
                message.push_str(": ");
            }
            message.push_str(&cause);
        }
    }
    message.split_whitespace().collect::<Vec<_>>().join(" ")
}
