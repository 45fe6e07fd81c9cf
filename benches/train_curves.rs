//! The loss curves of the same training run (the built-in model, both
//! stages, seed 17) on the CPU kernels and on candle's op-by-op autograd:
//! the two paths compute the same gradients up to rounding, so their
//! curves should agree within the noise of the batches.
//! `RAYON_NUM_THREADS=2 cargo bench --bench train_curves [-- STEPS RESOLUTION BATCH]`
//! prints `step,path,loss,descriptor,keypoint` for every step, then each
//! path's mean loss over the last quarter of the steps.
use std::path::PathBuf;

use rdd_colmap::model::Compute;
use rdd_colmap::train::stage::Stage;
use rdd_colmap::train::trainer::{StageOptions, StepDecay, TrainOptions, Trainer};

fn main() -> anyhow::Result<()> {
    rdd_colmap::process::configure();
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (steps, resolution, batch) =
        (args.first().copied().unwrap_or(200), args.get(1).copied().unwrap_or(128), args.get(2).copied().unwrap_or(1));
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let shared = root.join("../shared/images");
    let dir = tempfile::tempdir()?;
    println!("step,path,loss,descriptor,keypoint");
    let mut tails = Vec::new();
    for (name, compute) in [("cpu-kernels", Compute::default()), ("candle-autograd", Compute::candle_ops())] {
        let options = TrainOptions {
            steps,
            batch,
            resolution,
            seed: 17,
            checkpoint_every: steps + 1,
            schedule: StepDecay { base: 3e-4, ..StepDecay::default() },
            compute,
            ..TrainOptions::new(
                vec![shared.join("sacre_coeur"), shared.join("sceaux_castle")],
                dir.path().join(format!("{name}.safetensors")),
            )
        };
        let stages = StageOptions { stage: Some(Stage::Both), init: Some(root.join("models/rdd-small.safetensors")) };
        let mut trainer = Trainer::with_stage(options, stages)?;
        let mut losses = Vec::with_capacity(steps);
        for _ in 0..steps {
            let r = trainer.step()?;
            println!("{},{name},{:.6},{:.6},{:.6}", r.step, r.loss, r.descriptor, r.keypoint);
            losses.push(r.loss);
        }
        let tail = &losses[steps - steps.div_ceil(4)..];
        tails.push((name, tail.iter().sum::<f64>() / tail.len() as f64));
    }
    for (name, mean) in tails {
        println!("# {name}: mean loss over the last {} steps {mean:.4}", steps.div_ceil(4));
    }
    Ok(())
}
