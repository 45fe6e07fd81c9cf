//! `rdd-colmap`: RDD features into COLMAP. A thin layer over the library:
//! argument parsing, progress, and error reporting with context.
mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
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
