//! Training on the CPU kernels: the forward-only kernels step aside for any
//! input that needs a gradient, and the deformable sampling kernel has its
//! own backward pass, so every trainable tensor still gets a gradient (its
//! own binary: the kernel switch is process-wide).
use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::train::trainer::{StepDecay, TrainOptions, Trainer};

#[test]
fn every_trainable_tensor_gets_a_gradient_with_the_cpu_kernels_on() {
    let photos = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images/sacre_coeur");
    assert!(photos.is_dir(), "{} is missing", photos.display());
    let dir = tempfile::tempdir().unwrap();
    let options = TrainOptions {
        images: vec![photos],
        output: dir.path().join("m.safetensors"),
        steps: 1,
        batch: 1,
        resolution: 64,
        seed: 2,
        resume: false,
        model_config: None,
        checkpoint_every: 1,
        schedule: StepDecay::default(),
        weight_decay: 0.01,
    };
    let trainer = Trainer::new(options).unwrap();
    use_candle_ops_on_cpu(false);
    let loss = trainer.batch_loss(0).unwrap().total().unwrap();
    let grads = loss.backward().unwrap();
    let missing: Vec<&String> = trainer
        .params
        .trainable
        .iter()
        .filter(|(_, var)| !grads.get(var.as_tensor()).is_some_and(|g| g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap() > 0.0))
        .map(|(name, _)| name)
        .collect();
    assert!(trainer.params.trainable.len() > 50);
    assert!(missing.is_empty(), "no gradient for {} tensors: {missing:?}", missing.len());
}
