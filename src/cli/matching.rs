//! `rdd-colmap match`: pairs, dual-softmax matching and COLMAP's geometric
//! verification of the RDD features in a COLMAP database.
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rdd_colmap::match_pipeline::{
    match_database, MatchOption, MatchOptions, MatchPipelineError, MatchProgress, MatcherSettings, DEFAULT_CACHE_BUDGET_BYTES,
};
use rdd_colmap::matching::SemiDenseOptions;
use rdd_colmap::pairs::{LoopClosure, PairStrategy, RerankOptions, RetrievalOptions, SequentialOptions};
use rdd_colmap::sharding::ShardSpec;

use super::spatial::SpatialArgs;
use super::verification::VerificationArgs;

/// Exit code of a database that cannot be matched (see the help text).
const EXIT_UNSUITABLE_DATABASE: u8 = 3;

/// Neighbours a loop-closure query retrieves unless --num-neighbors says (hloc: 5).
const LOOP_CLOSURE_NEIGHBORS: usize = 5;

#[derive(clap::Args)]
#[command(after_help = "\
Pairs already in the database are skipped (an interrupted run resumes where it stopped) unless --overwrite.

Exit codes:
  0  every selected pair is matched (and verified) in the database
  1  the run failed: SQLite or I/O error, locked database, unreadable or malformed pairs file, invalid option value
  2  the command line is malformed
  3  the database cannot be matched: it does not exist, has no RDD features, or holds other descriptors (SIFT)")]
pub struct Args {
    /// The COLMAP database with RDD features (from `rdd-colmap extract`).
    #[arg(long, visible_alias = "database_path", value_name = "PATH")]
    database: PathBuf,
    /// Pair selection: exhaustive up to --exhaustive-if-fewer images and retrieval above (auto),
    /// all pairs, neighbours in name order, the most similar images by VLAD, or the nearest
    /// images by position prior (EXIF GPS, as COLMAP's spatial_matcher).
    #[arg(long, value_enum, default_value_t = Pairs::Auto)]
    pairs: Pairs,
    /// Sequential: frames ahead each frame is paired with.
    #[arg(long, value_name = "K", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    overlap: u64,
    /// Sequential: loop closure by retrieval for every M-th frame.
    #[arg(long, value_name = "M", value_parser = clap::value_parser!(u64).range(1..))]
    loop_closure_every: Option<u64>,
    /// Retrieval neighbours per image [default: 20; 5 for loop closure].
    #[arg(long, value_name = "K", value_parser = clap::value_parser!(u64).range(1..))]
    num_neighbors: Option<u64>,
    /// Retrieval: the most similar images by VLAD re-ranked by local matches, this many per image.
    #[arg(long, value_name = "M", default_value_t = RerankOptions::default().shortlist)]
    rerank_shortlist: usize,
    /// Retrieval: the strongest keypoints of an image its re-ranking compares.
    #[arg(long, value_name = "N", default_value_t = RerankOptions::default().keypoints as u64, value_parser = clap::value_parser!(u64).range(1..))]
    rerank_keypoints: u64,
    /// Retrieval: keep VLAD's ranking, without re-ranking.
    #[arg(long)]
    no_rerank: bool,
    /// Auto: match exhaustively up to this many images.
    #[arg(long, value_name = "N", default_value_t = 30)]
    exhaustive_if_fewer: usize,
    /// Match the pairs of this file instead (one `name1 name2` a line, hloc's format).
    #[arg(long, value_name = "FILE")]
    pairs_file: Option<PathBuf>,
    /// Smallest dual-softmax probability of a match [default: the features' model's own,
    /// measured on the Strecha sets for the built-in model; the reference's 0.01 for checkpoints].
    #[arg(long)]
    min_confidence: Option<f32>,
    /// Factor on the descriptor similarities before the softmaxes [default: 20].
    #[arg(long)]
    inv_temperature: Option<f32>,
    #[command(flatten)]
    spatial: SpatialArgs,
    #[command(flatten)]
    verification: VerificationArgs,
    /// RDD*'s semi-dense matching: the dense points of `extract --dense` matched too, kept
    /// where the epipolar geometry of the keypoints' matches agrees.
    #[arg(long)]
    semi_dense: bool,
    /// Write matches only, no two-view geometries (leave verification to COLMAP).
    #[arg(long)]
    no_verify: bool,
    /// Redo pairs the database already has.
    #[arg(long)]
    overwrite: bool,
    /// No progress bar and no summary; errors only.
    #[arg(long)]
    quiet: bool,
    /// Write the matches into this database instead, reading --database only (which many
    /// processes may then share); `rdd-colmap merge` joins the two.
    #[arg(long, value_name = "PATH")]
    output: Option<PathBuf>,
    /// Match only shard K of N (K from 0) of the selected pairs, into --output; `auto` takes K
    /// and N from a Slurm job array, `auto/N` takes K from a Kubernetes indexed Job or Slurm.
    #[arg(long, value_name = "K/N|auto|auto/N", requires = "output")]
    shard: Option<ShardSpec>,
    /// Memory for cached image features, in MiB.
    #[arg(long, value_name = "MIB", default_value_t = DEFAULT_CACHE_BUDGET_BYTES >> 20)]
    cache_mb: usize,
}

#[derive(Clone, Copy, ValueEnum)]
enum Pairs {
    Auto,
    Exhaustive,
    Sequential,
    Retrieval,
    Spatial,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let options = MatchOptions {
        strategy: strategy(&args),
        matcher: MatcherSettings { inv_temperature: args.inv_temperature, threshold: args.min_confidence },
        semi_dense: args.semi_dense.then(SemiDenseOptions::default),
        verification: if args.no_verify { None } else { MatchOptions::default().verification.map(|v| args.verification.apply(v)) },
        overwrite: args.overwrite,
        cache_budget_bytes: args.cache_mb.max(1) << 20,
        output: args.output.clone(),
        shard: args.shard.map(super::shard::resolve).transpose()?,
    };
    let bar = ProgressReport::new(args.quiet);
    match match_database(&args.database, &options, &bar) {
        Ok(summary) => {
            bar.0.finish_and_clear();
            if !args.quiet {
                println!("{summary}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) if e.is_unsuitable_database() => {
            bar.0.finish_and_clear();
            eprintln!("error: {}", in_flag_spelling(e));
            Ok(ExitCode::from(EXIT_UNSUITABLE_DATABASE))
        }
        Err(e) => {
            bar.0.finish_and_clear();
            Err(in_flag_spelling(e).context(format!("matching {}", args.database.display())))
        }
    }
}

/// The library's error, with the options it names spelled as flags.
fn in_flag_spelling(e: MatchPipelineError) -> anyhow::Error {
    match e {
        MatchPipelineError::NoDensePoints(path) => anyhow::anyhow!(
            "COLMAP database {} has no RDD* dense points: extract with `rdd-colmap extract --dense N` for semi-dense matching",
            path.display()
        ),
        MatchPipelineError::OutputOfAnotherJob { output, held } => {
            anyhow::anyhow!("{} holds {held}: give a new --output (or remove it) to match this job", output.display())
        }
        MatchPipelineError::InvalidOption { option, reason } => {
            let flag = match option {
                MatchOption::Threshold => "--min-confidence",
                MatchOption::InvTemperature => "--inv-temperature",
                MatchOption::Shard => "--shard",
                MatchOption::Verification => "of the two-view verification",
            };
            anyhow::anyhow!("invalid option {flag}: {reason}")
        }
        other => anyhow::Error::new(other),
    }
}

fn strategy(args: &Args) -> PairStrategy {
    let neighbors = |default: usize| args.num_neighbors.map_or(default, |k| k as usize);
    let rerank = (!args.no_rerank).then_some(RerankOptions { shortlist: args.rerank_shortlist, keypoints: args.rerank_keypoints as usize });
    let retrieval = RetrievalOptions { num_neighbors: neighbors(20), rerank };
    if let Some(path) = &args.pairs_file {
        return PairStrategy::File(path.clone());
    }
    match args.pairs {
        Pairs::Auto => PairStrategy::Auto { exhaustive_if_fewer: args.exhaustive_if_fewer, retrieval },
        Pairs::Exhaustive => PairStrategy::Exhaustive,
        Pairs::Retrieval => PairStrategy::Retrieval(retrieval),
        Pairs::Spatial => PairStrategy::Spatial(args.spatial.options()),
        Pairs::Sequential => PairStrategy::Sequential(SequentialOptions {
            overlap: args.overlap as usize,
            loop_closure: args
                .loop_closure_every
                .map(|m| LoopClosure { interval: m as usize, num_neighbors: neighbors(LOOP_CLOSURE_NEIGHBORS) }),
            ..Default::default()
        }),
    }
}

/// A progress bar on stderr with pairs/s and ETA; hidden with --quiet or
/// when stderr is not a terminal.
struct ProgressReport(ProgressBar);

impl ProgressReport {
    fn new(quiet: bool) -> Self {
        let target = if quiet || !std::io::stderr().is_terminal() { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() };
        let bar = ProgressBar::with_draw_target(None, target);
        let style = ProgressStyle::with_template("{bar:40} {pos}/{len} pairs  {per_sec}  ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        ProgressReport(bar)
    }
}

impl MatchProgress for ProgressReport {
    fn start(&self, pairs: usize) {
        self.0.set_length(pairs as u64);
    }
    fn advance(&self) {
        self.0.inc(1);
    }
}
