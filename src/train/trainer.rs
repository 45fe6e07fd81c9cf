//! The training loop: batches of homography pairs, the network on both
//! views, the loss of the [`Stage`] (stage 1: `L_D = L_focal +
//! L_matchability` on the descriptor branch; stage 2: `L_K` on the keypoint
//! branch, the descriptor branch frozen; both: `L_D + L_K`), AdamW with the
//! paper's step decay, periodic checkpoints, a CSV loss log and resume.
//!
//! Files of a run with `--output M.safetensors`:
//! - `M.safetensors`: the model (state_dict names, the config embedded under
//!   [`CONFIG_METADATA_KEY`], the step under [`STEP_METADATA_KEY`], the stage
//!   under [`STAGE_METADATA_KEY`]); `--weights` loads it;
//! - `M.train-state.safetensors`: AdamW's moments and step;
//! - `M.loss.csv`: one row per step.
//!
//! Resume restores the weights, the moments, the step and the stage; the
//! data of step `k` (pairs and stage 2's random points) is a pure function of
//! the seed and `k` ([`PairGenerator::batch`]), so a resumed run sees the
//! batches an uninterrupted one would have seen.
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use candle_core::{Device, Tensor, Var};

use super::adamw::{AdamW, ParamsAdamW};
use super::data::{collect_images, PairGenerator, TrainingPair};
use super::error::TrainError;
use super::prefetch::Prefetcher;
use super::scene_pairs::ScenePairs;
use super::stage::Stage;
use super::step_loss::{step_gradient, PairLoss, PairLosses, StepLoss};
use crate::model::architecture::{Architecture, BackboneArch};
use crate::model::checkpoint::{save_safetensors, Checkpoint, CONFIG_METADATA_KEY};
use crate::model::config::{self, RddConfig};
use crate::model::weights::{RandomWeights, TrackedWeights};
use crate::model::{Compute, Rdd};

/// Metadata key of the training step in checkpoints and optimizer states.
pub const STEP_METADATA_KEY: &str = "rdd_train_step";
/// Metadata key of the training stage (`1`, `2`, `both`) in checkpoints.
pub const STAGE_METADATA_KEY: &str = "rdd_train_stage";

/// The paper's schedule: the base rate, halved every `every` steps once `start` is reached.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepDecay {
    pub base: f64,
    pub start: usize,
    pub every: usize,
    pub gamma: f64,
}

impl Default for StepDecay {
    /// Base 1e-4, x0.5 every 2000 steps after 20000 (section 3.4).
    fn default() -> Self {
        Self { base: 1e-4, start: 20_000, every: 2_000, gamma: 0.5 }
    }
}

impl StepDecay {
    /// Learning rate of (0-based) step `step`.
    pub fn rate(&self, step: usize) -> f64 {
        if step < self.start {
            return self.base;
        }
        let decays = (step - self.start) / self.every.max(1) + 1;
        self.base * self.gamma.powi(decays as i32)
    }
}

/// What a run does.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub images: Vec<PathBuf>,
    /// Real scenes (`images/` and COLMAP's `sparse/images.txt` each) whose
    /// pairs make `scene_share` of each batch (stages with a descriptor loss).
    pub scenes: Vec<PathBuf>,
    pub scene_share: f64,
    pub output: PathBuf,
    /// Total steps (a resumed run continues up to this count).
    pub steps: usize,
    pub batch: usize,
    pub resolution: usize,
    pub seed: u64,
    pub resume: bool,
    /// Architecture YAML (the reference's sizes of the named backbone);
    /// `None`: [`small_model`].
    pub model_config: Option<PathBuf>,
    /// ConvNeXt stage widths and depths in place of the architecture's
    /// (which must be a ConvNeXt): the backbone sizes of an architecture
    /// sweep, which the reference's YAML cannot state (it names a backbone
    /// of fixed sizes). `None`: the architecture's own. A resumed run keeps
    /// its checkpoint's.
    pub convnext: Option<ConvNeXtSizes>,
    pub checkpoint_every: usize,
    pub schedule: StepDecay,
    pub weight_decay: f64,
    /// Where the network trains.
    pub device: Device,
    /// How the network computes: its CPU kernels with their backward
    /// passes, or candle's autograd of the tensor-ops twins.
    pub compute: Compute,
}

impl TrainOptions {
    /// A fresh run on `images` into `output` with the CLI's defaults: 1000
    /// steps of 2 pairs of 256 px crops, seed 0, the paper's learning-rate
    /// schedule and weight decay, a checkpoint every 50 steps, on the CPU
    /// kernels; no scenes.
    pub fn new(images: Vec<PathBuf>, output: PathBuf) -> Self {
        Self {
            images,
            scenes: Vec::new(),
            scene_share: 0.5,
            output,
            steps: 1000,
            batch: 2,
            resolution: 256,
            seed: 0,
            resume: false,
            model_config: None,
            convnext: None,
            checkpoint_every: 50,
            schedule: StepDecay::default(),
            weight_decay: 0.01,
            device: Device::Cpu,
            compute: Compute::default(),
        }
    }
}

/// A ConvNeXt's four stage widths and depths.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvNeXtSizes {
    pub dims: [usize; 4],
    pub depths: [usize; 4],
}

/// Which stage a run trains and where a fresh run starts from.
#[derive(Debug, Clone, Default)]
pub struct StageOptions {
    /// `None`: stage 1 for a fresh run, the checkpoint's stage for a resumed one.
    pub stage: Option<Stage>,
    /// Starting weights of a fresh run (a checkpoint `Rdd::load` reads, e.g. a
    /// stage-1 output); the optimizer starts fresh. Ignored when resuming.
    pub init: Option<PathBuf>,
}

/// The default architecture: the parity fixtures' `v2_mini` sizes (ConvNeXt
/// dims [32, 64, 128, 256], depths [1, 1, 2, 1], d_model 64, 5 levels, 2
/// encoder layers of 8 heads and 4 points, ffn 128, legacy detector
/// [8, 16, 32, 64]): small enough to train on a 2-core CPU.
pub fn small_model() -> Result<(Architecture, RddConfig), TrainError> {
    let json = serde_json::json!({
        "top_k": 4096,
        "descriptor": {"backbone": "convnext_tiny", "d_model": 64, "num_encoder_layers": 2, "nheads": 8,
                       "dim_feedforward": 128, "num_feature_levels": 5, "enc_n_points": 4, "activation": "gelu"},
        "detector": {"type": "legacy", "block_dims": [8, 16, 32, 64]}
    });
    let resolved = config::resolve(None, Some(&json)).map_err(|e| TrainError::Config(e.to_string()))?;
    let mut arch = Architecture::from_config(&resolved.config).map_err(|e| TrainError::Config(e.to_string()))?;
    arch.backbone = BackboneArch::ConvNeXt { dims: [32, 64, 128, 256], depths: [1, 1, 2, 1] };
    Ok((arch, resolved.config))
}

/// Buffers the reference keeps in the state_dict but does not train.
fn is_buffer(name: &str) -> bool {
    name.ends_with("running_mean") || name.ends_with("running_var") || name.ends_with("num_batches_tracked")
}

/// The network's tensors: trainable ones as `Var`s (the stage's branches),
/// the rest (buffers, the frozen branch) fixed: candle builds no graph through them.
pub struct Parameters {
    pub trainable: BTreeMap<String, Var>,
    pub fixed: BTreeMap<String, Tensor>,
}

impl Parameters {
    fn from_tensors(tensors: BTreeMap<String, Tensor>, stage: Stage) -> Result<Self, TrainError> {
        let mut trainable = BTreeMap::new();
        let mut fixed = BTreeMap::new();
        for (name, t) in tensors {
            if stage.trains(&name) && !is_buffer(&name) {
                trainable.insert(name, Var::from_tensor(&t)?);
            } else {
                fixed.insert(name, t);
            }
        }
        Ok(Self { trainable, fixed })
    }

    /// All tensors by name (a state_dict).
    pub fn tensors(&self) -> BTreeMap<String, Tensor> {
        let mut all = self.fixed.clone();
        all.extend(self.trainable.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())));
        all
    }

    /// The network on the current values. Rebuilt every step: some layers
    /// fold tensors at construction (BatchNorm into the convolution), so a
    /// network built once would not see the updates.
    pub fn network(&self, arch: &Architecture, device: &Device, compute: Compute) -> Result<Rdd, TrainError> {
        Ok(Rdd::new(&TrackedWeights::new(self.tensors()).var_builder(device), arch.clone(), compute)?)
    }
}

/// One step's losses; the terms a stage does not compute are NaN.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossRecord {
    /// 1-based: the number of updates done after this step.
    pub step: usize,
    pub loss: f64,
    pub descriptor: f64,
    pub matchability: f64,
    /// `L_K` and its three terms (unweighted).
    pub keypoint: f64,
    pub reprojection: f64,
    pub reliability: f64,
    pub peaky: f64,
    /// Reprojection matches per pair.
    pub keypoint_matches: f64,
    pub learning_rate: f64,
    pub seconds: f64,
}

/// `M.safetensors` -> `M.<suffix>`.
pub fn sibling(output: &Path, suffix: &str) -> PathBuf {
    let stem = output.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    output.with_file_name(format!("{stem}.{suffix}"))
}

/// A training run in progress.
pub struct Trainer {
    pub options: TrainOptions,
    pub stage: Stage,
    pub arch: Architecture,
    pub config: RddConfig,
    pub params: Parameters,
    optimizer: AdamW,
    generator: Arc<PairGenerator>,
    prefetcher: Prefetcher,
}

impl Trainer {
    /// A stage-1 run ([`Trainer::with_stage`] with the default [`StageOptions`]).
    pub fn new(options: TrainOptions) -> Result<Self, TrainError> {
        Self::with_stage(options, StageOptions::default())
    }

    /// Decode the images; resume from `options.output` (and its optimizer
    /// state) when `options.resume` and it exists, else start from
    /// `stages.init` or seeded random weights (stage 2 needs a model to start from).
    pub fn with_stage(options: TrainOptions, stages: StageOptions) -> Result<Self, TrainError> {
        let resuming = options.resume && options.output.exists();
        let stage = if resuming { resumed_stage(&options.output, stages.stage)? } else { stages.stage.unwrap_or_default() };
        if !options.scenes.is_empty() && !stage.has_descriptor_loss() {
            return Err(TrainError::ScenesWithoutDescriptorLoss);
        }
        let files = collect_images(&options.images)?;
        let mut generator = PairGenerator::from_files(&files, options.resolution)?;
        if !options.scenes.is_empty() {
            generator = generator.with_scenes(ScenePairs::from_scenes(&options.scenes, options.resolution)?, options.scene_share);
        }
        let generator = Arc::new(generator);
        let prefetcher = Prefetcher::new(Arc::clone(&generator), options.seed, options.batch);
        let adamw = ParamsAdamW { lr: options.schedule.base, weight_decay: options.weight_decay, ..Default::default() };
        let mut optimizer = AdamW::new(adamw);
        let (arch, config, tensors) = if resuming {
            let (arch, config, tensors) = load_model(&options.output)?;
            let step = read_step(&options.output)?;
            restore_optimizer(&mut optimizer, &sibling(&options.output, "train-state.safetensors"), step)?;
            truncate_loss_log(&sibling(&options.output, "loss.csv"), step)?;
            (arch, config, tensors)
        } else {
            let (arch, config, tensors) = match &stages.init {
                Some(init) => load_model(init)?,
                None if stage == Stage::Keypoint => return Err(TrainError::KeypointStageWithoutModel),
                None => random_model(&options)?,
            };
            let _ = std::fs::remove_file(sibling(&options.output, "loss.csv"));
            (arch, config, tensors)
        };
        let params = Parameters::from_tensors(tensors, stage)?;
        Ok(Self { options, stage, arch, config, params, optimizer, generator, prefetcher })
    }

    /// Updates done so far.
    pub fn step_count(&self) -> usize {
        self.optimizer.steps()
    }

    pub fn photos(&self) -> usize {
        self.generator.photos()
    }

    /// Image pairs of the real scenes (0 without scenes).
    pub fn scene_pairs(&self) -> usize {
        self.generator.scene_pairs()
    }

    /// The stage's losses of the batch of step `index` on the current weights (with their graphs).
    pub fn batch_loss(&self, index: usize) -> Result<StepLoss, TrainError> {
        let network = self.params.network(&self.arch, &self.options.device, self.options.compute)?;
        let pairs = self.generator.batch(self.options.seed, index as u64, self.options.batch)?;
        Ok(StepLoss::mean(&self.loss_on(&pairs, index, &network)?)?)
    }

    /// The stage's losses of `pairs`, the batch of step `index`, pair by pair.
    fn loss_on(&self, pairs: &[TrainingPair], index: usize, network: &Rdd) -> Result<Vec<PairLoss>, TrainError> {
        let losses =
            PairLosses { network, stage: self.stage, compute: self.options.compute, device: &self.options.device, seed: self.options.seed };
        Ok(losses.of_batch(pairs, index)?)
    }

    /// One update on the next batch; its losses are appended to the log.
    pub fn step(&mut self) -> Result<LossRecord, TrainError> {
        self.update_on(self.optimizer.steps())
    }

    /// One update on the batch of step `index` (any step's: repeating one
    /// index overfits a fixed batch, the check that the training works).
    pub fn update_on(&mut self, index: usize) -> Result<LossRecord, TrainError> {
        let start = Instant::now();
        let learning_rate = self.options.schedule.rate(self.optimizer.steps());
        self.optimizer.params.lr = learning_rate;
        let pairs = self.prefetcher.take(index)?;
        let network = self.params.network(&self.arch, &self.options.device, self.options.compute)?;
        let losses = self.loss_on(&pairs, index, &network)?;
        let grads = step_gradient(&losses, &self.params.trainable)?;
        self.optimizer.step(&self.params.trainable, &grads)?;
        let loss = StepLoss::mean(&losses)?;
        let total = loss.total()?;
        let of = |t: Option<&Tensor>| t.map_or(Ok(f64::NAN), scalar);
        let (d, k) = (loss.descriptor.as_ref(), loss.keypoint.as_ref());
        let record = LossRecord {
            step: self.optimizer.steps(),
            loss: scalar(&total)?,
            descriptor: of(d.map(|d| &d.descriptor))?,
            matchability: of(d.and_then(|d| d.matchability.as_ref()))?,
            keypoint: of(k.map(|k| k.total()).transpose()?.as_ref())?,
            reprojection: of(k.map(|k| &k.reprojection))?,
            reliability: of(k.map(|k| &k.reliability))?,
            peaky: of(k.map(|k| &k.peaky))?,
            keypoint_matches: k.map_or(f64::NAN, |k| k.matches),
            learning_rate,
            seconds: start.elapsed().as_secs_f64(),
        };
        append_loss_log(&sibling(&self.options.output, "loss.csv"), &record)?;
        Ok(record)
    }

    /// Train up to `options.steps`, checkpointing every `checkpoint_every`
    /// steps and at the end; `on_step` sees every record.
    pub fn run(&mut self, mut on_step: impl FnMut(&LossRecord)) -> Result<(), TrainError> {
        while self.step_count() < self.options.steps {
            let record = self.step()?;
            on_step(&record);
            let every = self.options.checkpoint_every.max(1);
            if record.step % every == 0 || record.step == self.options.steps {
                self.save()?;
            }
        }
        Ok(())
    }

    /// Write the model and the optimizer state (each through a temporary file and a rename).
    pub fn save(&self) -> Result<(), TrainError> {
        let step = self.step_count().to_string();
        let out = &self.options.output;
        let failed = |path: &Path, reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
        let state_path = sibling(out, "train-state.safetensors");
        let state_meta = HashMap::from([(STEP_METADATA_KEY.to_string(), step.clone())]);
        write_atomically(&state_path, |tmp| save_safetensors(&self.optimizer.state_tensors(), Some(state_meta), tmp))
            .map_err(|e| failed(&state_path, e))?;
        let config = serde_json::to_string(&self.config).map_err(|e| failed(out, e.to_string()))?;
        let meta = HashMap::from([
            (CONFIG_METADATA_KEY.to_string(), config),
            (STEP_METADATA_KEY.to_string(), step),
            (STAGE_METADATA_KEY.to_string(), self.stage.to_string()),
        ]);
        write_atomically(out, |tmp| save_safetensors(&self.params.tensors(), Some(meta), tmp)).map_err(|e| failed(out, e))
    }
}

fn scalar(t: &Tensor) -> Result<f64, TrainError> {
    Ok(t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}

/// Write through `path.tmp` then rename, so that a kill never leaves half a file.
fn write_atomically<E: std::fmt::Display>(path: &Path, write: impl FnOnce(&Path) -> Result<(), E>) -> Result<(), String> {
    let tmp = sibling(path, "tmp");
    write(&tmp).map_err(|e| e.to_string())?;
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())
}

/// The value under `key` in a safetensors file's metadata.
fn read_metadata(path: &Path, key: &str) -> Result<Option<String>, TrainError> {
    let failed = |reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
    let bytes = std::fs::read(path).map_err(|e| failed(e.to_string()))?;
    let (_, metadata) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| failed(e.to_string()))?;
    Ok(metadata.metadata().as_ref().and_then(|m| m.get(key)).cloned())
}

/// The step recorded in a safetensors file's metadata.
fn read_step(path: &Path) -> Result<usize, TrainError> {
    let failed = |reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
    let value = read_metadata(path, STEP_METADATA_KEY)?
        .ok_or_else(|| failed(format!("no `{STEP_METADATA_KEY}` metadata: not written by `rdd-colmap train`")))?;
    value.parse().map_err(|_| failed(format!("`{STEP_METADATA_KEY}` is `{value}`, not a step count")))
}

/// The stage a resumed run continues: the checkpoint's (stage 1 when it
/// records none, as before stages existed), which `requested` must not contradict.
fn resumed_stage(path: &Path, requested: Option<Stage>) -> Result<Stage, TrainError> {
    let failed = |reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
    let stored = match read_metadata(path, STAGE_METADATA_KEY)? {
        Some(value) => value.parse::<Stage>().map_err(|e| failed(format!("`{STAGE_METADATA_KEY}`: {e}")))?,
        None => Stage::Descriptor,
    };
    match requested {
        Some(r) if r != stored => {
            Err(failed(format!("a stage-{stored} run; stage {r} cannot resume it (start a new output from it instead)")))
        }
        _ => Ok(stored),
    }
}

/// Architecture, config and tensors of a checkpoint.
fn load_model(path: &Path) -> Result<(Architecture, RddConfig, BTreeMap<String, Tensor>), TrainError> {
    let failed = |reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
    let checkpoint = Checkpoint::load(path).map_err(|e| failed(e.to_string()))?;
    let resolved = config::resolve(None, checkpoint.embedded_config.as_ref()).map_err(|e| failed(e.to_string()))?;
    let arch = Architecture::infer(&checkpoint.tensors, &resolved).map_err(|e| failed(e.to_string()))?;
    Ok((arch, resolved.config, checkpoint.tensors))
}

/// Seeded random weights of `options.model_config`'s architecture (default: [`small_model`]).
fn random_model(options: &TrainOptions) -> Result<(Architecture, RddConfig, BTreeMap<String, Tensor>), TrainError> {
    let (mut arch, config) = match &options.model_config {
        Some(path) => {
            let resolved = config::resolve(Some(path), None).map_err(|e| TrainError::Config(e.to_string()))?;
            let arch = Architecture::from_config(&resolved.config).map_err(|e| TrainError::Config(e.to_string()))?;
            (arch, resolved.config)
        }
        None => small_model()?,
    };
    if let Some(ConvNeXtSizes { dims, depths }) = options.convnext {
        if !matches!(arch.backbone, BackboneArch::ConvNeXt { .. }) {
            return Err(TrainError::Config("ConvNeXt sizes given for a backbone that is not a ConvNeXt".into()));
        }
        arch.backbone = BackboneArch::ConvNeXt { dims, depths };
    }
    let random = RandomWeights::new(options.seed);
    Rdd::new(&random.var_builder(&options.device), arch.clone(), options.compute)?;
    Ok((arch, config, random.tensors()))
}

/// The moments saved with the checkpoint of step `step`; they must be of that step.
fn restore_optimizer(optimizer: &mut AdamW, path: &Path, step: usize) -> Result<(), TrainError> {
    let failed = |reason: String| TrainError::Checkpoint { path: path.to_owned(), reason };
    let state_step = read_step(path)?;
    if state_step != step {
        return Err(failed(format!("optimizer state of step {state_step}, the model is of step {step}")));
    }
    let tensors = candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| failed(e.to_string()))?;
    Ok(optimizer.restore(step, &tensors.into_iter().collect())?)
}

const LOSS_LOG_HEADER: &str = "step,loss,descriptor_loss,matchability_loss,keypoint_loss,reprojection_loss,reliability_loss,peaky_loss,keypoint_matches,learning_rate,seconds";

fn append_loss_log(path: &Path, r: &LossRecord) -> Result<(), TrainError> {
    let failed = |e: std::io::Error| TrainError::LossLog { path: path.to_owned(), reason: e.to_string() };
    let new = !path.exists();
    let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path).map_err(failed)?;
    if new {
        writeln!(file, "{LOSS_LOG_HEADER}").map_err(failed)?;
    }
    let terms = [r.loss, r.descriptor, r.matchability, r.keypoint, r.reprojection, r.reliability, r.peaky];
    let terms: Vec<String> = terms.iter().map(|v| format!("{v:.6}")).collect();
    writeln!(file, "{},{},{:.1},{:e},{:.3}", r.step, terms.join(","), r.keypoint_matches, r.learning_rate, r.seconds).map_err(failed)
}

/// Drop the rows of steps after `step` (logged after the last checkpoint of
/// an interrupted run), and bring a log of an older layout to the current
/// header (columns matched by name, missing ones NaN), so that rows appended
/// on resume line up.
fn truncate_loss_log(path: &Path, step: usize) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let mut lines = text.lines();
    let old: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let columns: Vec<Option<usize>> = LOSS_LOG_HEADER.split(',').map(|name| old.iter().position(|o| *o == name)).collect();
    let mut kept = vec![LOSS_LOG_HEADER.to_string()];
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.first().and_then(|s| s.parse::<usize>().ok()).is_some_and(|s| s <= step) {
            kept.push(columns.iter().map(|c| c.and_then(|c| fields.get(c).copied()).unwrap_or("NaN")).collect::<Vec<_>>().join(","));
        }
    }
    std::fs::write(path, kept.join("\n") + "\n").map_err(|e| TrainError::LossLog { path: path.to_owned(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage_2_refuses_scenes_before_reading_anything() {
        let dir = std::env::temp_dir().join(format!("rdd-stage2-scenes-{}", std::process::id()));
        let options = TrainOptions {
            scenes: vec![dir.join("no-scene")],
            ..TrainOptions::new(vec![dir.join("no-photos")], dir.join("m.safetensors"))
        };
        let stages = StageOptions { stage: Some(Stage::Keypoint), init: None };
        assert!(matches!(Trainer::with_stage(options, stages), Err(TrainError::ScenesWithoutDescriptorLoss)));
    }

    #[test]
    fn step_decay_is_the_papers() {
        let s = StepDecay::default();
        assert_eq!(s.rate(0), 1e-4);
        assert_eq!(s.rate(19_999), 1e-4);
        assert_eq!(s.rate(20_000), 5e-5);
        assert_eq!(s.rate(21_999), 5e-5);
        assert_eq!(s.rate(22_000), 2.5e-5);
    }

    #[test]
    fn siblings_of_the_output() {
        assert_eq!(sibling(Path::new("/a/m.safetensors"), "loss.csv"), PathBuf::from("/a/m.loss.csv"));
    }

    #[test]
    fn the_small_model_has_the_v2_mini_sizes() {
        let (arch, config) = small_model().unwrap();
        assert_eq!(arch.backbone, BackboneArch::ConvNeXt { dims: [32, 64, 128, 256], depths: [1, 1, 2, 1] });
        assert_eq!((arch.d_model, arch.num_levels, config.descriptor.enc_n_points), (64, 5, 4));
    }

    #[test]
    fn convnext_sizes_replace_the_backbones_and_reach_the_weights() {
        let sizes = ConvNeXtSizes { dims: [16, 32, 48, 96], depths: [1, 1, 1, 2] };
        let options = TrainOptions { convnext: Some(sizes), ..TrainOptions::new(Vec::new(), PathBuf::from("m.safetensors")) };
        let (arch, _, tensors) = random_model(&options).unwrap();
        assert_eq!(arch.backbone, BackboneArch::ConvNeXt { dims: sizes.dims, depths: sizes.depths });
        // The loader reads the sizes back from these shapes (architecture::backbone_from_shapes).
        let stage_widths: Vec<usize> = (0..4)
            .map(|s| tensors.iter().find(|(name, _)| name.ends_with(&format!("stages.{s}.0.dwconv.weight"))).unwrap().1.dim(0).unwrap())
            .collect();
        assert_eq!(stage_widths, sizes.dims);
        assert!(
            tensors.keys().any(|name| name.ends_with("stages.3.1.dwconv.weight"))
                && !tensors.keys().any(|name| name.ends_with("stages.2.1.dwconv.weight"))
        );
    }

    #[test]
    fn truncating_the_log_keeps_the_header_and_earlier_steps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.loss.csv");
        for step in 1..=5 {
            let r = LossRecord {
                step,
                loss: 1.0,
                descriptor: 0.5,
                matchability: 0.5,
                keypoint: f64::NAN,
                reprojection: f64::NAN,
                reliability: f64::NAN,
                peaky: f64::NAN,
                keypoint_matches: f64::NAN,
                learning_rate: 1e-4,
                seconds: 0.1,
            };
            append_loss_log(&path, &r).unwrap();
        }
        truncate_loss_log(&path, 3).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 4);
        assert!(text.starts_with(LOSS_LOG_HEADER) && text.lines().last().unwrap().starts_with("3,"));
        let columns = LOSS_LOG_HEADER.split(',').count();
        assert!(text.lines().all(|l| l.split(',').count() == columns));
    }

    #[test]
    fn a_log_of_the_stage1_layout_is_brought_to_the_current_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.loss.csv");
        let old = "step,loss,descriptor_loss,matchability_loss,learning_rate,seconds\n1,2.5,2.0,0.5,1e-4,0.7\n2,2.4,1.9,0.5,1e-4,0.7\n";
        std::fs::write(&path, old).unwrap();
        truncate_loss_log(&path, 1).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, format!("{LOSS_LOG_HEADER}\n1,2.5,2.0,0.5,NaN,NaN,NaN,NaN,NaN,1e-4,0.7\n"));
    }
}
