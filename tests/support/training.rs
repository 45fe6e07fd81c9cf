//! Shared by the training tests: a one-step run on 64 px crops of a real
//! photo set, and the check that the loss's gradient reaches every trainable tensor.

use std::path::{Path, PathBuf};

use rdd_colmap::train::trainer::{TrainOptions, Trainer};

/// One step, batch 1, 64 px, on `../shared/images/sacre_coeur`, writing into `dir`.
pub fn tiny_run(dir: &Path) -> TrainOptions {
    let photos = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(photos.is_dir(), "{} is missing", photos.display());
    TrainOptions {
        steps: 1,
        batch: 1,
        resolution: 64,
        seed: 2,
        checkpoint_every: 1,
        ..TrainOptions::new(vec![photos], dir.join("m.safetensors"))
    }
}

/// The trainable tensors that the first batch's loss gives no (or a zero) gradient.
pub fn tensors_without_gradient(trainer: &Trainer) -> Vec<String> {
    let loss = trainer.batch_loss(0).unwrap().total().unwrap();
    let grads = loss.backward().unwrap();
    assert!(trainer.params.trainable.len() > 50);
    trainer
        .params
        .trainable
        .iter()
        .filter(|(_, var)| {
            !grads.get(var.as_tensor()).is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0)
        })
        .map(|(name, _)| name.clone())
        .collect()
}
