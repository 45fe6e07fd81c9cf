//! `rdd-colmap merge`: shard databases (or any COLMAP databases of RDD
//! features) into one, with a progress bar and a summary.
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rdd_colmap::colmap::SchemaGeneration;
use rdd_colmap::sharding::{merge_databases, MergeProgress};

#[derive(clap::Args)]
#[command(after_help = "\
Images are unique by name and numbered in name order; cameras are shared as one unsharded
`extract` would have shared them; matches and two-view geometries follow their images.
OUT is built beside itself and replaces any previous OUT only when complete.

Exit codes:
  0  OUT holds the merge of every input
  1  an input is missing, unreadable, an unfinished or incomplete set of shards, or two inputs
     disagree (one image name with different features, one pair with different matches)
  2  the command line is malformed")]
pub struct Args {
    /// The merged database to write (replaced if it exists).
    #[arg(long, value_name = "OUT.db")]
    output: PathBuf,
    /// Schema of OUT: legacy or modern [default: the first input's].
    #[arg(long, value_parser = parse_schema)]
    schema: Option<SchemaGeneration>,
    /// No progress bar and no summary.
    #[arg(long, short)]
    quiet: bool,
    /// The databases to merge: extract shards, match shards and the features database they
    /// were matched from, in any order.
    #[arg(required = true, value_name = "IN.db")]
    inputs: Vec<PathBuf>,
}

fn parse_schema(name: &str) -> Result<SchemaGeneration, String> {
    SchemaGeneration::from_name(name).ok_or_else(|| format!("`{name}` is not a schema: use legacy or modern"))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let bar = Bar::new(args.quiet);
    let merged = merge_databases(&args.inputs, &args.output, args.schema, &bar);
    bar.0.finish_and_clear();
    let summary = merged.with_context(|| format!("merging {} databases into {}", args.inputs.len(), args.output.display()))?;
    if !args.quiet {
        eprintln!(
            "{}: {} images ({} with features), {} cameras, {} matched and {} verified pairs from {} databases in {:.1} s",
            args.output.display(),
            summary.images,
            summary.images_with_features,
            summary.cameras,
            summary.matched_pairs,
            summary.verified_pairs,
            summary.inputs,
            summary.seconds
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// A progress bar on stderr; hidden with --quiet or when stderr is not a terminal.
struct Bar(ProgressBar);

impl Bar {
    fn new(quiet: bool) -> Self {
        let target = if quiet || !std::io::stderr().is_terminal() { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() };
        let bar = ProgressBar::with_draw_target(None, target);
        bar.set_style(
            ProgressStyle::with_template("{msg} {bar:40} {pos}/{len}  {per_sec}  ETA {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        Bar(bar)
    }
}

impl MergeProgress for Bar {
    fn start(&self, stage: &str, total: usize) {
        self.0.set_message(stage.to_string());
        self.0.set_position(0);
        self.0.set_length(total as u64);
    }

    fn advance(&self) {
        self.0.inc(1);
    }
}
