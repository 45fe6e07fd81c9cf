//! Subcommands of `rdd-colmap`.
mod compute;
mod demo;
mod extract;
mod features;
mod init_weights;
mod matching;
mod merge;
mod model_info;
mod shard;
mod show;
mod spatial;
mod train;
mod verification;
mod weights;

use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "rdd-colmap", version, about = "RDD features (CVPR 2025) for COLMAP")]
pub struct Cli {
    /// Worker threads (default: RAYON_NUM_THREADS, else all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// RDD features of an image folder, written into a COLMAP database (cameras, images, keypoints, descriptors).
    Extract(extract::Args),
    /// RDD features of one image, written as safetensors.
    Features(features::Args),
    /// What a checkpoint holds: backbone, sizes, heads, detector, parameters.
    ModelInfo(model_info::Args),
    /// Write seeded random weights of an RDD architecture (tests, benchmarks, training init).
    InitWeights(init_weights::Args),
    /// Match the RDD features of a COLMAP database and verify the pairs geometrically, as COLMAP's matchers do.
    #[command(name = "match")]
    Match(matching::Args),
    /// Merge databases (shards of `extract --shard` and `match --shard`) into one, as one run would have written it.
    Merge(merge::Args),
    /// PNG pictures of a database: a pair's matches, an image's keypoints, the match matrix.
    Show(show::Args),
    /// The whole pipeline on rendered views of a synthetic scene: extract, match and, with COLMAP on PATH, reconstruct.
    Demo(demo::Args),
    /// Train RDD (stage 1: descriptor branch; 2: keypoint branch; or both) on random-homography pairs of photos.
    Train(train::Args),
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    if let Some(n) = cli.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global().context("setting the thread count")?;
    }
    match cli.command {
        Command::Extract(a) => extract::run(a),
        Command::Features(a) => features::run(a),
        Command::ModelInfo(a) => model_info::run(a),
        Command::InitWeights(a) => init_weights::run(a),
        Command::Match(a) => matching::run(a),
        Command::Merge(a) => merge::run(a),
        Command::Show(a) => show::run(a),
        Command::Train(a) => train::run(a),
        Command::Demo(a) => demo::run(a),
    }
}
