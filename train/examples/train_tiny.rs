//! Train a tiny HomographyNet for a few iterations from Rust, with the same trainer `homnet
//! train` runs: pairs from the bundled CC0 images, checkpoints, a metrics log, validation, and
//! the final weights file (which `homnet eval`, `estimate` and `quantize` read).
//!
//! ```sh
//! cargo run --release --example train_tiny              # 400 iterations, a few seconds
//! cargo run --release --example train_tiny -- 300 out/   # iterations, output folder
//! ```

use homnet_core::geometry::mean_corner_error;
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_train::data::augment::Augment;
use homnet_train::data::{load_dir, PairGenerator, Preset};
use homnet_train::trainer::{OptimizerKind, TrainConfig, Trainer};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let iterations: u64 = args.first().map(|s| s.parse()).transpose()?.unwrap_or(400);
    let out = match args.get(1) {
        Some(dir) => PathBuf::from(dir),
        None => {
            // The default folder is ours: start it afresh (metrics.jsonl is appended to).
            let dir = std::env::temp_dir().join("homnet-train-tiny");
            let _ = std::fs::remove_dir_all(&dir);
            dir
        }
    };

    // A 32 px network: four 3x3 convs (16, 16, 32, 32 filters), a 2x2 pool after the second and
    // the fourth, FC 64.
    let net = NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 32,
        convs: Widths::of(&[16, 16, 32, 32]),
        pool_after: Widths::of(&[2, 4]),
        fc: 64,
        outputs: 8,
        dropout: 0.0,
    };
    // Pairs cut as the paper cuts them, scaled down: 80x60 images, 32 px patches, rho 8.
    let data = Preset { name: "tiny", width: 80, height: 60, patch: 32, rho: 8.0, pairs: 0 };
    let cfg = TrainConfig {
        net,
        data,
        batch: 16,
        optimizer: OptimizerKind::ADAM_DEFAULT,
        lr: 1e-3,
        lr_step: iterations.max(1),
        iterations,
        checkpoint_every: 100,
        keep_checkpoints: 1,
        val_every: 50,
        val_pairs: 64,
        ..TrainConfig::paper()
    };
    let images_dir = homnet_train::bundled::find("data/cc0")?;
    let (images, _) = load_dir(&[images_dir], data.width, data.height)?;
    let images = Arc::new(images);
    println!("{} images, {} parameters, writing {}", images.len(), cfg.net.parameter_count(), out.display());

    // The trivial baseline on pairs of the same kind: all offsets 0.
    let sample = PairGenerator::new(images.clone(), data, 1, Augment::default())?.batch(0, 256)?;
    let identity =
        sample.iter().map(|p| mean_corner_error(&p.offsets.map(f64::from), &[0.0; 8])).sum::<Result<f64, _>>()?;
    println!("the identity scores {:.2} px on 256 such pairs", identity / 256.0);

    let mut trainer = Trainer::new(cfg, images.clone(), Some(images), &out, false)?;
    let stop = AtomicBool::new(false);
    let outcome = trainer.run(&stop, &BTreeMap::new(), &mut |it, loss, lr, val| {
        if let Some(v) = val {
            println!("iteration {it:4}: loss {loss:8.3}, lr {lr}, validation MACE {v:.2} px");
        }
    })?;
    let weights = outcome.weights.ok_or("the run was interrupted")?;
    println!("done after {} iterations: {}", outcome.iteration, weights.display());
    Ok(())
}
