//! The inference engine on random but well-formed models and inputs: a small architecture and
//! weights drawn from the fuzz input, quantised, then both engines run. No panic, no
//! out-of-bounds; the int8 kernels agree exactly; outputs are finite.
#![no_main]

use homnet_core::model::config::Widths;
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::{forward as f32_forward, F32Model, FLayer};
use homnet_core::infer::int8::{forward, Int8Model, Kernels};
use homnet_core::infer::plan::conv_geometry;
use homnet_core::infer::{Plan, Precision};
use homnet_core::kernels::nhwc::padded;
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use homnet_core::Rng;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let b = |i: usize| data[i % data.len()] as usize;
    let layers = 1 + b(0) % 4;
    let convs: Vec<usize> = (0..layers).map(|i| 1 + b(1 + i) % 12).collect();
    let pools: Vec<usize> = (1..=layers).filter(|i| b(5 + i) % 2 == 1).collect();
    let input = 8 << (b(6) % 2);
    let (convs, pool_after) = (Widths::of(&convs), Widths::of(&pools));
    let cfg = NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input,
        convs,
        pool_after,
        fc: 1 + b(7) % 20,
        outputs: 8,
        dropout: 0.0,
    };
    if cfg.validate().is_err() {
        return;
    }
    let mut rng = Rng::new(u64::from_le_bytes(data[..8].try_into().unwrap()));
    let scale = [1e-3f32, 0.1, 1.0, 30.0][b(3) % 4];
    let mut layer = |rows: usize, k: usize| {
        let k_pad = padded(k);
        let mut weights = vec![0.0; rows * k_pad];
        for r in 0..rows {
            for i in 0..k {
                weights[r * k_pad + i] = rng.range(-scale, scale);
            }
        }
        FLayer { rows, k, k_pad, weights, bias: (0..rows).map(|_| rng.range(-scale, scale)).collect() }
    };
    let convs = conv_geometry(&cfg).iter().map(|g| layer(g.cout, g.k)).collect();
    let fc1 = layer(cfg.fc, cfg.flat_features());
    let fc2 = layer(8, cfg.fc);
    let fm = F32Model::new(cfg.clone(), convs, fc1, fc2);
    let x: Vec<f32> = (0..2 * input * input).map(|i| (b(i + 9) as f32 / 127.5) - 1.0).collect();
    let Ok(maxima) = calibrate(&fm, std::slice::from_ref(&x)) else { return };
    let Ok(bytes) = quantize(&fm, &maxima, &[]) else { return };
    let file = SafeTensors::parse(&bytes).unwrap();
    let qm = Int8Model::from_file(&file).unwrap();
    let plan = Plan::new(&cfg, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let (mut a, mut r) = ([0.0f32; 8], [0.0f32; 8]);
    forward(&qm, &plan, &x, &mut arena, &mut a, Kernels::Fast).unwrap();
    forward(&qm, &plan, &x, &mut arena, &mut r, Kernels::Reference).unwrap();
    assert_eq!(a.map(f32::to_bits), r.map(f32::to_bits));
    assert!(a.iter().all(|v| v.is_finite()));
    let pf = Plan::new(&cfg, Precision::F32).unwrap();
    let mut arena = vec![0u8; pf.arena_bytes];
    f32_forward(&fm, &pf, &x, &mut arena, &mut a, None, Kernels::Fast).unwrap();
    f32_forward(&fm, &pf, &x, &mut arena, &mut r, None, Kernels::Reference).unwrap();
    assert_eq!(a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), r.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
});
