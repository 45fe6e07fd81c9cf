//! A run stopped after a checkpoint and resumed with `--resume` ends with
//! exactly the weights of an uninterrupted run (weights, AdamW moments, step
//! and data order are all restored), and its loss log has one row per step.
use crate::support::requirements;

use std::path::{Path, PathBuf};

use rdd_colmap::train::trainer::{sibling, StepDecay, TrainOptions, Trainer};
use requirements::Need;

fn options(output: &Path, steps: usize, resume: bool) -> TrainOptions {
    let photos = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(photos.is_dir(), "{} is missing", photos.display());
    TrainOptions {
        steps,
        batch: 1,
        resolution: 64,
        seed: 4,
        resume,
        checkpoint_every: 2,
        schedule: StepDecay { base: 1e-3, start: 2, every: 1, gamma: 0.5 },
        ..TrainOptions::new(vec![photos], output.to_path_buf())
    }
}

#[test]
fn resumed_run_equals_an_uninterrupted_one() {
    if !requirements::met(&[Need::Shared]) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight.safetensors");
    Trainer::new(options(&straight, 4, false)).unwrap().run(|_| {}).unwrap();

    let resumed = dir.path().join("resumed.safetensors");
    Trainer::new(options(&resumed, 2, false)).unwrap().run(|_| {}).unwrap();
    let mut second = Trainer::new(options(&resumed, 4, true)).unwrap();
    assert_eq!(second.step_count(), 2);
    second.run(|_| {}).unwrap();

    let a = Trainer::new(options(&straight, 4, true)).unwrap().params.tensors();
    let b = Trainer::new(options(&resumed, 4, true)).unwrap().params.tensors();
    assert_eq!(a.len(), b.len());
    for (name, ta) in &a {
        let diff = (ta - &b[name]).unwrap().abs().unwrap().flatten_all().unwrap().max(0).unwrap().to_scalar::<f32>().unwrap();
        assert!(diff == 0.0, "{name} differs by {diff}");
    }
    let log = std::fs::read_to_string(sibling(&resumed, "loss.csv")).unwrap();
    let steps: Vec<&str> = log.lines().skip(1).map(|l| l.split(',').next().unwrap()).collect();
    assert_eq!(steps, ["1", "2", "3", "4"]);
}
