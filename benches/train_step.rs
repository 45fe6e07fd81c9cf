//! Seconds per training step of the default small RDD on the shared
//! training photos, with the CPU kernels (differentiable deformable
//! sampling) and with the candle-ops twin (one step: it is slow).
//! `RAYON_NUM_THREADS=2 cargo bench --bench train_step [-- RESOLUTION BATCH]`
use std::path::PathBuf;
use std::time::Instant;

use rdd_colmap::model::kernels::use_candle_ops_on_cpu;
use rdd_colmap::train::trainer::{StepDecay, TrainOptions, Trainer};

fn seconds(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (resolution, batch) = (args.first().copied().unwrap_or(256), args.get(1).copied().unwrap_or(2));
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/images");
    let dir = tempfile::tempdir()?;
    let options = TrainOptions {
        images: vec![shared.join("sacre_coeur"), shared.join("sceaux_castle")],
        output: dir.path().join("m.safetensors"),
        steps: 1,
        batch,
        resolution,
        seed: 0,
        resume: false,
        model_config: None,
        checkpoint_every: 1000,
        schedule: StepDecay::default(),
        weight_decay: 0.01,
    };
    println!("threads: {}, resolution {resolution}, batch {batch}", rayon::current_num_threads());
    for (name, candle_ops, steps) in [("CPU kernels", false, 3), ("candle ops", true, 1)] {
        let mut trainer = Trainer::new(options.clone())?;
        use_candle_ops_on_cpu(candle_ops);
        let forward = seconds(|| drop(trainer.batch_loss(0)));
        let step = (0..steps).map(|i| seconds(|| drop(trainer.update_on(i)))).fold(f64::INFINITY, f64::min);
        println!("{name}: forward {forward:.2} s, step (forward + backward + AdamW) {step:.2} s");
    }
    Ok(())
}
