//! Seconds per training step (forward of both views, losses, backward,
//! AdamW) of the default small RDD on the shared training photos: on the
//! CPU kernels with their own backward passes, and on candle's op-by-op
//! autograd of the tensor-ops twins, side by side in one run; with both
//! stages' losses (the campaign's `--stage both`, from the built-in
//! model), then with stage 1's alone.
//! `RAYON_NUM_THREADS=2 cargo bench --bench train_step [-- RESOLUTION BATCH]`
//!
//! The last line is `train_step resolution=R batch=B seconds_per_step=S`,
//! stage 1 on the kernels, their median over 5 steps after 2 warm-up
//! steps; candle's path is timed over 3 steps after 1 (a step costs it
//! several times more).
use std::path::PathBuf;
use std::time::Instant;

use rdd_colmap::model::Compute;
use rdd_colmap::train::stage::Stage;
use rdd_colmap::train::trainer::{StageOptions, TrainOptions, Trainer};

fn seconds(f: impl FnOnce()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64()
}

/// The median seconds of `timed` steps after `warm_up` steps, each on the
/// batch of its own index.
fn median_step(trainer: &mut Trainer, warm_up: usize, timed: usize) -> anyhow::Result<f64> {
    for i in 0..warm_up {
        trainer.update_on(i)?;
    }
    let mut times = Vec::with_capacity(timed);
    for i in warm_up..warm_up + timed {
        let t = Instant::now();
        trainer.update_on(i)?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[timed / 2])
}

fn main() -> anyhow::Result<()> {
    rdd_colmap::process::configure();
    let args: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let (resolution, batch) = (args.first().copied().unwrap_or(256), args.get(1).copied().unwrap_or(4));
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let shared = root.join("../shared/images");
    let dir = tempfile::tempdir()?;
    let options = |compute| TrainOptions {
        steps: 1,
        batch,
        resolution,
        checkpoint_every: 1000,
        compute,
        ..TrainOptions::new(vec![shared.join("sacre_coeur"), shared.join("sceaux_castle")], dir.path().join("m.safetensors"))
    };
    println!("threads: {}, resolution {resolution}, batch {batch}", rayon::current_num_threads());
    // Stage 2 starts from a model: the built-in one.
    let both = StageOptions { stage: Some(Stage::Both), init: Some(root.join("models/rdd-small.safetensors")) };
    // The kernels' runs first: the peak RSS of each is then its own.
    let mut per_step = Vec::new();
    for (name, compute, warm_up, timed) in [("CPU kernels", Compute::default(), 2, 5), ("candle autograd", Compute::candle_ops(), 1, 3)] {
        for (stage_name, stages) in [("both stages", &both), ("stage 1", &StageOptions::default())] {
            let mut trainer = Trainer::with_stage(options(compute), stages.clone())?;
            let forward = seconds(|| drop(trainer.batch_loss(0)));
            let step = median_step(&mut trainer, warm_up, timed)?;
            let rss = rdd_colmap::process::peak_rss_bytes().map_or("unknown".into(), |b| format!("{:.2} GB", b as f64 / 1e9));
            println!("{stage_name}, {name}: forward {forward:.2} s, median step {step:.2} s (peak RSS so far {rss})");
            per_step.push(step);
        }
    }
    println!("candle autograd / CPU kernels: both stages {:.1}x, stage 1 {:.1}x", per_step[2] / per_step[0], per_step[3] / per_step[1]);
    println!("train_step resolution={resolution} batch={batch} seconds_per_step={:.3}", per_step[1]);
    Ok(())
}
