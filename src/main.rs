//! `rdd-colmap`: RDD features into COLMAP. A thin layer over the library:
//! argument parsing, progress, and error reporting with context.
mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    // candle's elementwise ops fan out to a thread pool whose workers
    // spin-wait; our own kernels (rayon) do the heavy work, and on a busy
    // machine the spinning halved the training step rate. One thread unless
    // the user says otherwise (set before candle creates its pool).
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(err) => {
            // One line per error, whatever the underlying messages contain.
            let message = format!("{err:#}").split_whitespace().collect::<Vec<_>>().join(" ");
            eprintln!("error: {message}");
            ExitCode::from(1)
        }
    }
}
