//! `rdd-colmap train`: training of an RDD network on random-homography pairs
//! of the photos in `--images` (see `rdd_colmap::train`): stage 1 (the
//! descriptor branch), stage 2 (the keypoint branch on a frozen, trained
//! descriptor branch) or both at once.
use std::path::PathBuf;
use std::process::ExitCode;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use rdd_colmap::train::stage::Stage;
use rdd_colmap::train::trainer::{ConvNeXtSizes, LossRecord, StageOptions, StepDecay, TrainOptions, Trainer};
use rdd_colmap::train::TrainError;

use super::compute::ComputeArgs;

#[derive(clap::Args)]
pub struct Args {
    /// Folders of training photos (.jpg, .jpeg, .png; searched recursively).
    #[arg(long, num_args = 1.., required = true)]
    images: Vec<PathBuf>,
    /// Real scenes to train on as well: folders with `images/` and COLMAP's
    /// text model `sparse/images.txt` (`scripts/prepare_training_data.sh`);
    /// pairs of photos sharing 3D points, supervised by those points.
    #[arg(long, num_args = 1..)]
    scenes: Vec<PathBuf>,
    /// Share of each batch made of real pairs when `--scenes` is given (rounded).
    #[arg(long, default_value_t = 0.5)]
    scene_share: f64,
    /// The model file (.safetensors) written at every checkpoint; also
    /// `<stem>.train-state.safetensors` (optimizer) and `<stem>.loss.csv`.
    #[arg(long, short)]
    output: PathBuf,
    /// Total training steps (a resumed run continues up to this count).
    #[arg(long, default_value_t = 1000)]
    steps: usize,
    /// Image pairs per step.
    #[arg(long, default_value_t = 2)]
    batch: usize,
    /// Side of the square training crops (a multiple of 32).
    #[arg(long, default_value_t = 256)]
    resolution: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Continue from `--output` and its optimizer state if they exist (in
    /// the stage recorded in it).
    #[arg(long)]
    resume: bool,
    /// What to train: `1` the descriptor branch, `2` the keypoint branch
    /// (the descriptor branch frozen; needs `--init`), `both` the two losses
    /// summed in one step. Default: 1, or the resumed run's stage.
    #[arg(long)]
    stage: Option<Stage>,
    /// Starting weights of a new run (e.g. a stage-1 output for stage 2); the
    /// optimizer starts fresh. Not used when `--resume` finds `--output`.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Architecture in the reference's yacs YAML (the named backbone's real
    /// sizes); default: a small RDD (ConvNeXt [32, 64, 128, 256] x [1, 1, 2, 1], d_model 64).
    #[arg(long)]
    model_config: Option<PathBuf>,
    /// ConvNeXt stage widths of a new run's backbone, four comma-separated
    /// (e.g. 48,96,192,384), in place of the architecture's; with
    /// `--convnext-depths`. For comparing model sizes; a resumed run keeps
    /// its checkpoint's.
    #[arg(long, value_parser = four_sizes, requires = "convnext_depths")]
    convnext_dims: Option<[usize; 4]>,
    /// ConvNeXt blocks a stage of a new run's backbone, four
    /// comma-separated (e.g. 1,1,3,1); with `--convnext-dims`.
    #[arg(long, value_parser = four_sizes, requires = "convnext_dims")]
    convnext_depths: Option<[usize; 4]>,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 50)]
    checkpoint_every: usize,
    /// Base learning rate (AdamW).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Step at which the learning rate starts halving (the paper: 20000).
    #[arg(long, default_value_t = 20_000)]
    lr_decay_start: usize,
    /// Steps between halvings after that (the paper: 2000).
    #[arg(long, default_value_t = 2_000)]
    lr_decay_every: usize,
    /// AdamW weight decay.
    #[arg(long, default_value_t = 0.01)]
    weight_decay: f64,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
    #[command(flatten)]
    compute: ComputeArgs,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let options = TrainOptions {
        images: args.images,
        scenes: args.scenes,
        scene_share: args.scene_share.clamp(0.0, 1.0),
        output: args.output,
        steps: args.steps,
        batch: args.batch.max(1),
        resolution: args.resolution,
        seed: args.seed,
        resume: args.resume,
        model_config: args.model_config,
        convnext: args.convnext_dims.zip(args.convnext_depths).map(|(dims, depths)| ConvNeXtSizes { dims, depths }),
        checkpoint_every: args.checkpoint_every,
        schedule: StepDecay { base: args.lr, start: args.lr_decay_start, every: args.lr_decay_every, gamma: 0.5 },
        weight_decay: args.weight_decay,
        device: args.compute.device()?,
        compute: args.compute.compute(),
    };
    let mut trainer = Trainer::with_stage(options, StageOptions { stage: args.stage, init: args.init }).map_err(in_flag_spelling)?;
    let bar = progress_bar(args.quiet, trainer.options.steps as u64, trainer.step_count() as u64);
    let scenes = match trainer.scene_pairs() {
        0 => String::new(),
        pairs => format!(" and {pairs} pairs of real scenes"),
    };
    eprintln!("stage {}: training on {} photos{scenes} from step {}", trainer.stage, trainer.photos(), trainer.step_count());
    let stage = trainer.stage;
    trainer.run(|r| {
        bar.set_position(r.step as u64);
        bar.set_message(loss_message(stage, r));
    })?;
    bar.finish();
    eprintln!("{}: {} steps", trainer.options.output.display(), trainer.step_count());
    Ok(ExitCode::SUCCESS)
}

/// The library's error, with the options it names spelled as flags.
fn in_flag_spelling(e: TrainError) -> anyhow::Error {
    match e {
        TrainError::Resolution(r) => anyhow::anyhow!("--resolution {r} must be a positive multiple of 32"),
        TrainError::KeypointStageWithoutModel => anyhow::anyhow!(
            "stage 2 trains the keypoint branch on a trained descriptor branch: start it with --init (a stage-1 checkpoint) or --resume a stage-2 run"
        ),
        TrainError::ScenesWithoutDescriptorLoss => anyhow::anyhow!("--stage 2 has no loss on real pairs: --scenes trains --stage 1 and both"),
        other => anyhow::Error::new(other),
    }
}

/// The progress bar's message: the total and the stage's terms.
fn loss_message(stage: Stage, r: &LossRecord) -> String {
    let mut parts = Vec::new();
    if stage.has_descriptor_loss() {
        parts.push(format!("descriptor {:.4}, matchability {:.4}", r.descriptor, r.matchability));
    }
    if stage.has_keypoint_loss() {
        parts.push(format!(
            "reprojection {:.3}, reliability {:.4}, peaky {:.4}, {:.0} matches",
            r.reprojection, r.reliability, r.peaky, r.keypoint_matches
        ));
    }
    format!("loss {:.4} ({})", r.loss, parts.join("; "))
}

fn progress_bar(quiet: bool, steps: u64, done: u64) -> ProgressBar {
    let target = if quiet { ProgressDrawTarget::hidden() } else { ProgressDrawTarget::stderr() };
    let bar = ProgressBar::with_draw_target(Some(steps), target);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps, {rate}, {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .with_key("rate", |state: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{:.2} steps/s", state.per_sec());
            }),
    );
    bar.set_position(done);
    bar.reset_eta();
    bar
}

/// Four comma-separated positive sizes, one a ConvNeXt stage.
fn four_sizes(text: &str) -> Result<[usize; 4], String> {
    let sizes: Vec<usize> =
        text.split(',').map(|part| part.trim().parse().map_err(|e| format!("{part:?}: {e}"))).collect::<Result<_, _>>()?;
    match <[usize; 4]>::try_from(sizes) {
        Ok(four) if four.iter().all(|&n| n > 0) => Ok(four),
        _ => Err("four positive numbers, comma-separated (one a stage)".into()),
    }
}
