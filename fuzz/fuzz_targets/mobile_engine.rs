//! The mobile network's f32 engine on random but well-formed networks and inputs: a small
//! `Arch::Mobile` architecture (stem, depthwise-separable layers, strides and so residual
//! connections drawn from the input), the training graph's random weights at a scale the input
//! picks, BatchNorm away from the identity. The plan keeps every live tensor apart (residual
//! inputs included), the pass never panics or reads out of bounds, the fast mode gives the
//! reference's bits, the outputs are finite and within 1e-4 of the output scale of the training
//! graph's eval-mode forward (so a residual input overwritten before its add is caught). The
//! network quantised on the input: the int8 engine's fast mode gives its reference's bits.
#![no_main]

use homnet_core::autodiff::{ParamStore, Tape};
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::mobile::{forward, MobileF32Model, MobilePlan};
use homnet_core::infer::mobile_int8::{self, MobileInt8Model};
use homnet_core::infer::Precision;
use homnet_core::quant::mobile::{calibrate, quantize};
use homnet_core::infer::Kernels;
use homnet_core::model::config::{Arch, Widths};
use homnet_core::model::NetConfig;
use homnet_core::model::HomographyNet;
use homnet_core::{Rng, Tensor};
use homnet_train::checkpoint::model_tensors;
use libfuzzer_sys::fuzz_target;
use std::collections::BTreeMap;

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let b = |i: usize| data[i % data.len()] as usize;
    let layers = 1 + b(0) % 6;
    let convs: Vec<usize> = (0..layers).map(|i| 1 + b(1 + i) % 40).collect();
    let strided: Vec<usize> = (1..=layers).filter(|i| b(8 + i) % 3 == 0).collect();
    let input = 8 << (b(7) % 3);
    let cfg = NetConfig {
        arch: Arch::Mobile,
        input,
        convs: Widths::of(&convs),
        pool_after: Widths::of(&strided),
        fc: 1 + b(15) % 24,
        outputs: 8,
        dropout: 0.0,
    };
    if cfg.validate().is_err() {
        return;
    }
    let seed = u64::from_le_bytes(data[..8].try_into().unwrap());
    let mut rng = Rng::new(seed);
    let mut store = ParamStore::new();
    let Ok(mut net) = HomographyNet::new(cfg, &mut store, &mut rng) else { return };
    // BatchNorm away from the identity, weights at a scale the input picks.
    let scale = [0.05f32, 0.5, 1.0, 2.0][b(16) % 4];
    let ids: Vec<_> = store.iter().map(|(id, name, _)| (id, name.to_string())).collect();
    for (id, name) in ids {
        for v in store.get_mut(id).data_mut() {
            *v = if name.contains("bn") && name.ends_with("weight") {
                rng.range(0.5, 1.5)
            } else if name.contains("bn") || name.ends_with(".bias") {
                rng.range(-0.3, 0.3)
            } else {
                *v * scale
            };
        }
    }
    for (_, bn) in net.batch_norms_mut() {
        for (m, v) in bn.running.mean.iter_mut().zip(bn.running.var.iter_mut()) {
            *m = rng.range(-0.5, 0.5);
            *v = rng.range(0.3, 2.3);
        }
    }
    let tensors: BTreeMap<String, Vec<f32>> =
        model_tensors(&net, &store).into_iter().map(|(name, _, v)| (name, v.to_vec())).collect();
    let mut tensor = |name: &str, shape: &[usize]| match tensors.get(name) {
        Some(v) if v.len() == shape.iter().product::<usize>() => Ok(v.clone()),
        _ => panic!("the engine asked for {name} {shape:?}, which the training graph does not have"),
    };
    let model = MobileF32Model::from_tensors(cfg, &mut tensor).unwrap();
    let plan = MobilePlan::new(&cfg).unwrap();
    assert!(plan.live_regions_are_disjoint(), "{:?}", plan.regions);
    let mut arena = vec![0u8; plan.arena_bytes];
    let x: Vec<f32> = (0..2 * input * input).map(|i| (b(i + 17) as f32 / 127.5) - 1.0).collect();
    let (mut fast, mut exact) = ([0.0f32; 8], [0.0f32; 8]);
    forward(&model, &plan, &x, &mut arena, &mut exact, Kernels::Reference).unwrap();
    // Stale arena contents must not matter: the fast pass runs over the reference's leftovers.
    forward(&model, &plan, &x, &mut arena, &mut fast, Kernels::Fast).unwrap();
    assert_eq!(fast.map(f32::to_bits), exact.map(f32::to_bits));
    assert!(exact.iter().all(|v| v.is_finite()), "{exact:?}");
    // The training graph's eval-mode forward: the same function up to float rounding.
    let mut tape = Tape::new(&store);
    let xv = tape.input(Tensor::new(&[1, 2, input, input], x.clone()).unwrap()).unwrap();
    let y = net.forward(&mut tape, xv, false, &Rng::new(0)).unwrap();
    let want = tape.value(y).unwrap().data().to_vec();
    let out_scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let worst = exact.iter().zip(&want).fold(0.0f32, |w, (e, g)| w.max((e - g).abs()));
    assert!(worst <= 1e-4 * out_scale, "engine {exact:?} against the graph {want:?}");
    // The int8 engine on the same network, calibrated on this input: the fast mode (the vector
    // dot products, the row-wise depthwise sums, the vector epilogue) gives the reference's bits.
    let mx = calibrate(&model, std::slice::from_ref(&x)).unwrap();
    if let Ok(q) = quantize(&model, &mx, &[]) {
        let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
        let qp = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
        assert!(qp.live_regions_are_disjoint(), "{:?}", qp.regions);
        let mut qa = vec![0u8; qp.arena_bytes];
        let (mut qf, mut qr) = ([0.0f32; 8], [0.0f32; 8]);
        mobile_int8::forward(&qm, &qp, &x, &mut qa, &mut qr, Kernels::Reference).unwrap();
        mobile_int8::forward(&qm, &qp, &x, &mut qa, &mut qf, Kernels::Fast).unwrap();
        assert_eq!(qf.map(f32::to_bits), qr.map(f32::to_bits), "int8 fast and reference");
        assert!(qr.iter().all(|v| v.is_finite()));
    }
    // An arena one byte short is refused.
    let mut short = vec![0u8; plan.arena_bytes - 1];
    assert!(forward(&model, &plan, &x, &mut short, &mut fast, Kernels::Fast).is_err());
});
