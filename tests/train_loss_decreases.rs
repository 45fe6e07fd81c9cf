//! Stage-1 training works end to end: a few updates on one fixed batch of
//! real photos (`../shared/images/sacre_coeur`) with the small default model
//! bring the loss down clearly, and the checkpoint written loads with
//! `Rdd::load` with its config embedded.
use crate::support::requirements;

use std::path::PathBuf;

use candle_core::Device;
use rdd_colmap::model::checkpoint::{Checkpoint, CONFIG_METADATA_KEY};
use rdd_colmap::model::{Compute, Rdd};
use rdd_colmap::train::trainer::{sibling, StepDecay, TrainOptions, Trainer};
use requirements::Need;

const STEPS: usize = 30;

fn photos() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(dir.is_dir(), "{} is missing: the training test needs it", dir.display());
    dir
}

#[test]
fn loss_goes_down_on_a_fixed_batch_and_the_checkpoint_loads() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("model.safetensors");
    let options = TrainOptions {
        steps: STEPS,
        batch: 1,
        resolution: 64,
        seed: 1,
        checkpoint_every: STEPS,
        // A larger rate than the paper's 1e-4 so that 30 steps show the trend.
        schedule: StepDecay { base: 1e-3, ..StepDecay::default() },
        ..TrainOptions::new(vec![photos()], output.clone())
    };
    let mut trainer = Trainer::new(options).unwrap();
    let records: Vec<_> = (0..STEPS).map(|_| trainer.update_on(0).unwrap()).collect();
    let first = records[0].loss;
    let last_few = records[STEPS - 3..].iter().map(|r| r.loss).sum::<f64>() / 3.0;
    let per_step = records.iter().map(|r| r.seconds).sum::<f64>() / STEPS as f64;
    eprintln!("loss {first:.4} -> {last_few:.4} over {STEPS} steps, {per_step:.2} s a step at 64x64");
    assert!(last_few < 0.8 * first, "loss {first} -> {last_few}: {records:?}");
    assert!(records.iter().all(|r| r.loss.is_finite()));

    trainer.save().unwrap();
    let checkpoint = Checkpoint::load(&output).unwrap();
    let embedded = checkpoint.embedded_config.expect("config embedded");
    assert_eq!(embedded["descriptor"]["d_model"], 64, "{CONFIG_METADATA_KEY}: {embedded}");
    let (model, report) = Rdd::load(&output, None, &Device::Cpu, Compute::default()).unwrap();
    assert_eq!(model.arch, trainer.arch);
    assert!(report.parameters > 100_000);
    // The loss log has a header and one row per step.
    let log = std::fs::read_to_string(sibling(&output, "loss.csv")).unwrap();
    assert_eq!(log.lines().count(), STEPS + 1);
}
