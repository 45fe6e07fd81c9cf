//! `rdd-colmap`: RDD features into COLMAP. A thin layer over the library:
//! argument parsing, progress, and error reporting with context.
mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    rdd_colmap::process::configure();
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
