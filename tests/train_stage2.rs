//! Stage-2 training works end to end on a fixed batch of real photos
//! (`../shared/images/sacre_coeur`, 128 x 128 crops, the small default model):
//! - `--stage both` from random weights lowers the keypoint loss `L_K`;
//! - `--stage 2` starts from a stage-1 checkpoint (`--init`), trains only the
//!   keypoint branch (`detector.*`) and lowers `L_K`, leaves the descriptor
//!   branch bit for bit as it was, records its stage so that `--resume`
//!   continues it, and refuses to start without a model.
use crate::support::requirements;

use std::path::{Path, PathBuf};

use rdd_colmap::train::stage::{Stage, KEYPOINT_PREFIX};
use rdd_colmap::train::trainer::{LossRecord, StageOptions, StepDecay, TrainOptions, Trainer};
use rdd_colmap::train::TrainError;
use requirements::Need;

const STEPS: usize = 12;

fn photos() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(dir.is_dir(), "{} is missing: the training test needs it", dir.display());
    dir
}

fn options(output: &Path, resume: bool) -> TrainOptions {
    TrainOptions {
        steps: STEPS,
        batch: 1,
        resolution: 128,
        seed: 3,
        resume,
        checkpoint_every: STEPS,
        // A larger rate than the paper's 1e-4 so that a few steps show the trend.
        schedule: StepDecay { base: 5e-3, ..StepDecay::default() },
        ..TrainOptions::new(vec![photos()], output.to_owned())
    }
}

/// `STEPS` updates on the batch of step 0; the keypoint loss of the last
/// three against the first.
fn overfit(trainer: &mut Trainer) -> (Vec<LossRecord>, f64, f64) {
    let records: Vec<LossRecord> = (0..STEPS).map(|_| trainer.update_on(0).unwrap()).collect();
    let first = records[0].keypoint;
    let last_few = records[STEPS - 3..].iter().map(|r| r.keypoint).sum::<f64>() / 3.0;
    let per_step = records.iter().map(|r| r.seconds).sum::<f64>() / STEPS as f64;
    eprintln!(
        "stage {}: L_K {first:.4} -> {last_few:.4} over {STEPS} steps ({per_step:.2} s a step at 128x128); first {:?}, last {:?}",
        trainer.stage,
        records[0],
        records[STEPS - 1]
    );
    assert!(records.iter().all(|r| r.loss.is_finite() && r.keypoint.is_finite() && r.keypoint_matches > 0.0), "{records:?}");
    (records, first, last_few)
}

#[test]
fn both_stages_at_once_lower_the_keypoint_loss() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let stages = StageOptions { stage: Some(Stage::Both), init: None };
    let mut trainer = Trainer::with_stage(options(&dir.path().join("both.safetensors"), false), stages).unwrap();
    assert!(trainer.params.trainable.keys().any(|n| n.starts_with(KEYPOINT_PREFIX)));
    assert!(trainer.params.trainable.keys().any(|n| n.starts_with("descriptor.")));
    let (records, first, last_few) = overfit(&mut trainer);
    assert!(last_few < 0.9 * first, "L_K {first} -> {last_few}: {records:?}");
    assert!(records.iter().all(|r| r.descriptor.is_finite() && r.matchability.is_finite()));
}

#[test]
fn stage2_trains_the_keypoint_branch_of_a_stage1_model_and_resumes_as_stage2() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let stage1_path = dir.path().join("stage1.safetensors");
    let stage1 = Trainer::new(TrainOptions { resolution: 64, ..options(&stage1_path, false) }).unwrap();
    stage1.save().unwrap();
    let output = dir.path().join("stage2.safetensors");

    let refused = Trainer::with_stage(options(&output, false), StageOptions { stage: Some(Stage::Keypoint), init: None });
    assert!(matches!(refused, Err(TrainError::KeypointStageWithoutModel)));

    let stages = StageOptions { stage: Some(Stage::Keypoint), init: Some(stage1_path) };
    let mut trainer = Trainer::with_stage(options(&output, false), stages).unwrap();
    assert!(trainer.params.trainable.len() > 10);
    assert!(trainer.params.trainable.keys().all(|n| n.starts_with(KEYPOINT_PREFIX)), "{:?}", trainer.params.trainable.keys());
    let (records, first, last_few) = overfit(&mut trainer);
    assert!(last_few < 0.9 * first, "L_K {first} -> {last_few}: {records:?}");
    assert!(records.iter().all(|r| r.descriptor.is_nan() && r.matchability.is_nan()));

    let before = stage1.params.tensors();
    let after = trainer.params.tensors();
    for (name, t) in before.iter().filter(|(n, _)| !n.starts_with(KEYPOINT_PREFIX)) {
        let diff = (t - &after[name]).unwrap().abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
        assert_eq!(diff, 0.0, "{name} changed in stage 2");
    }

    trainer.save().unwrap();
    let resumed = Trainer::with_stage(options(&output, true), StageOptions::default()).unwrap();
    assert_eq!((resumed.stage, resumed.step_count()), (Stage::Keypoint, STEPS));
    let contradicted = Trainer::with_stage(options(&output, true), StageOptions { stage: Some(Stage::Descriptor), init: None });
    assert!(matches!(contradicted, Err(TrainError::Checkpoint { .. })));
}
