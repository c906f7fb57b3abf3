//! The inference engine on random but well-formed models and inputs: a small architecture and
//! weights drawn from the fuzz input, quantised, then both engines run in every mode. No panic,
//! no out-of-bounds; outputs are finite. int8: the fast path, with each conv layer on the kernel
//! the CPU's choice gives and then on a kernel the input picks from those this CPU runs (dots,
//! Winograd, taps, channels), gives the reference's bits. f32: the exact mode gives the
//! reference's bits; the fast mode (FMA, Winograd, the channel kernel, gemv), with Winograd on
//! and off, stays within 1e-3 of the reference's output scale.
#![no_main]

use homnet_core::model::config::Widths;
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::{forward as f32_forward, F32Model, FLayer};
use homnet_core::infer::int8::{forward, ConvKernel, Int8Model, Kernels};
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
    // Each layer on a kernel the input picks among those this CPU runs for its shape.
    let geo = conv_geometry(&cfg);
    let mut forced = qm.clone();
    for (i, g) in geo.iter().enumerate() {
        let usable: Vec<ConvKernel> = ConvKernel::ALL.into_iter().filter(|k| k.usable(g)).collect();
        let kind = usable[b(40 + i) % usable.len()];
        forced.force_conv(i, kind).unwrap();
    }
    forward(&forced, &plan, &x, &mut arena, &mut a, Kernels::Fast).unwrap();
    assert_eq!(a.map(f32::to_bits), r.map(f32::to_bits), "forced kernels {:?}", forced.conv_kernels());
    let pf = Plan::new(&cfg, Precision::F32).unwrap();
    let mut arena = vec![0u8; pf.arena_bytes];
    f32_forward(&fm, &pf, &x, &mut arena, &mut a, None, Kernels::Fast).unwrap();
    f32_forward(&fm, &pf, &x, &mut arena, &mut r, None, Kernels::Reference).unwrap();
    assert_eq!(a.map(f32::to_bits), r.map(f32::to_bits));
    assert!(r.iter().all(|v| v.is_finite()));
    // The fast mode: another summation order, so a bound rather than bits.
    let out_scale = r.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let mut channels_only = fm.clone();
    channels_only.winograd_convs.iter_mut().for_each(|w| *w = None);
    for m in [&fm, &channels_only] {
        f32_forward(m, &pf, &x, &mut arena, &mut a, None, Kernels::FastFma).unwrap();
        let worst = a.iter().zip(&r).fold(0.0f32, |w, (f, e)| w.max((f - e).abs()));
        assert!(worst <= 1e-3 * out_scale, "fast mode {:?} off by {worst} (scale {out_scale})", m.fast_kernels());
    }
});
