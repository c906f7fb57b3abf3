use homnet_core::model::NetConfig;
use homnet_train::data::{load_dir, Preset};
use homnet_train::trainer::{OptimizerKind, TrainConfig, Trainer};
use std::sync::Arc;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let rho: f32 = args[1].parse().unwrap();
    let iters: u64 = args[2].parse().unwrap();
    let dirs = vec!["/work/shared/data/bsds500/train".into(), "/work/shared/data/bsds500/val".into()];
    let imgs = Arc::new(load_dir(&dirs, 120, 90).unwrap().0);
    let cfg = TrainConfig {
        net: NetConfig {
            input: 48,
            convs: vec![16, 16, 32, 32],
            pool_after: vec![1, 2, 3],
            fc: 64,
            outputs: 8,
            dropout: 0.0,
        },
        data: Preset { name: "s", width: 120, height: 90, patch: 48, rho, pairs: 0 },
        batch: 32,
        iterations: iters,
        optimizer: OptimizerKind::ADAM_DEFAULT,
        lr: 1e-3,
        val_every: 0,
        checkpoint_every: 100000,
        ..TrainConfig::paper()
    };
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(cfg, imgs, None, dir.path(), false).unwrap();
    let mut acc = 0.0;
    for i in 1..=iters {
        acc += t.step().unwrap();
        if i % 100 == 0 {
            println!("rho {rho} it {i} loss {:.4}", acc / 100.0);
            acc = 0.0;
        }
    }
}
