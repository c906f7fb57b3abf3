//! Helpers shared by the engine tests (`infer.rs`, `infer_mobile.rs`, `infer_mobile_int8.rs`): a random network with
//! BatchNorm away from the identity as a weights file, its training-graph forward, bit patterns.

#![allow(dead_code)] // each test file uses some of these helpers

use homnet_core::autodiff::{ParamStore, Tape};
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::{Rng, Tensor};
use std::collections::BTreeMap;

/// A random network with non-trivial BatchNorm parameters and statistics (every batch norm,
/// the depthwise ones included), and its weights file bytes.
pub fn random_model(cfg: &NetConfig, seed: u64) -> (HomographyNet, ParamStore, Vec<u8>) {
    let mut store = ParamStore::new();
    let mut rng = Rng::new(seed);
    let mut net = HomographyNet::new(*cfg, &mut store, &mut rng).unwrap();
    let ids: Vec<_> = store.iter().map(|(id, name, _)| (id, name.to_string())).collect();
    for (id, name) in ids {
        if name.contains("bn") || name.ends_with(".bias") {
            for v in store.get_mut(id).data_mut() {
                *v = if name.ends_with("weight") { 0.5 + rng.uniform() } else { rng.range(-0.3, 0.3) };
            }
        }
    }
    for (_, bn) in net.batch_norms_mut() {
        for (m, v) in bn.running.mean.iter_mut().zip(bn.running.var.iter_mut()) {
            *m = rng.range(-0.5, 0.5);
            *v = 0.3 + rng.uniform() * 2.0;
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.safetensors");
    let mut meta = BTreeMap::new();
    meta.insert("format".to_string(), homnet_core::format::WEIGHTS.to_string());
    meta.insert("config".to_string(), homnet_train::checkpoint::config_json(cfg));
    homnet_train::checkpoint::write_tensors(&path, &homnet_train::checkpoint::model_tensors(&net, &store), &meta)
        .unwrap();
    (net, store, std::fs::read(&path).unwrap())
}

/// The training graph's eval-mode forward of one pair.
pub fn graph_forward(net: &mut HomographyNet, store: &ParamStore, x: &[f32]) -> Vec<f32> {
    let p = net.config.input;
    let mut tape = Tape::new(store);
    let xv = tape.input(Tensor::new(&[1, 2, p, p], x.to_vec()).unwrap()).unwrap();
    let y = net.forward(&mut tape, xv, false, &Rng::new(0)).unwrap();
    tape.value(y).unwrap().data().to_vec()
}

/// The values' bit patterns (for bit-for-bit comparisons that name the first difference).
pub fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// A small mobile network: stem 8 at stride 2, a residual layer, stride 2 to 16 channels, two
/// residual layers; 8 channels exercise the padded pointwise path, 16 the padded stem columns.
pub fn small_mobile() -> NetConfig {
    NetConfig {
        arch: homnet_core::model::config::Arch::Mobile,
        input: 32,
        convs: homnet_core::model::config::Widths::of(&[8, 8, 16, 16, 16]),
        pool_after: homnet_core::model::config::Widths::of(&[1, 3]),
        fc: 24,
        outputs: 8,
        dropout: 0.0,
    }
}

/// A smooth two-channel input (B a shifted copy of A) for `cfg`, in [-1, 1].
pub fn mobile_input(cfg: &NetConfig, seed: u64) -> Vec<f32> {
    let p = cfg.input;
    let mut rng = Rng::new(seed);
    let (fx, fy, dx) = (rng.range(0.1, 0.6), rng.range(0.1, 0.6), rng.range(-3.0, 3.0));
    (0..2 * p * p)
        .map(|i| {
            let (c, y, x) = (i / (p * p), (i / p) % p, i % p);
            (((x as f32 + c as f32 * dx) * fx).sin() * (y as f32 * fy).cos() * 0.9).clamp(-1.0, 1.0)
        })
        .collect()
}
