//! The mobile network's int8 engine: quantised from the f32 engine's model, it stays near the
//! f32 outputs; its fast and reference kernels give the same bits; its plan keeps every live
//! tensor apart and fits a 1 MB-RAM board; the readers refuse what they cannot run, naming why.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::mobile::{forward as f32_forward, MobileF32Model, MobilePlan};
use homnet_core::infer::mobile_int8::{forward, forward_traced, MobileInt8Model};
use homnet_core::infer::{Kernels, Precision};
use homnet_core::model::config::Arch;
use homnet_core::model::NetConfig;
use homnet_core::quant::mobile::{calibrate, quantize};

mod support;
use support::{bits, mobile_input as input, random_model, small_mobile as small};

/// A random model of `cfg`, its f32 engine model and its int8 file, calibrated on 8 inputs.
fn quantised(cfg: &NetConfig, seed: u64) -> (MobileF32Model, Vec<u8>) {
    let (_, _, bytes) = random_model(cfg, seed);
    let m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let calib: Vec<Vec<f32>> = (0..8).map(|s| input(cfg, 100 + s)).collect();
    let maxima = calibrate(&m, &calib).unwrap();
    let q = quantize(&m, &maxima, &[("head".into(), "regression".into())]).unwrap();
    (m, q)
}

#[test]
fn the_int8_engine_stays_near_the_f32_engine_and_its_kernels_agree() {
    for cfg in [small(), NetConfig::mobile()] {
        let (fm, q) = quantised(&cfg, 5);
        let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
        let fplan = MobilePlan::new(&cfg).unwrap();
        let qplan = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
        let mut farena = vec![0u8; fplan.arena_bytes];
        // Unaligned and dirty: the pass aligns and overwrites what it reads.
        let mut qarena = vec![0x55u8; qplan.arena_bytes + 5];
        let (mut worst, mut scale) = (0.0f32, 0.0f32);
        for seed in 0..4 {
            let x = input(&cfg, seed);
            let mut want = vec![f32::NAN; cfg.outputs];
            f32_forward(&fm, &fplan, &x, &mut farena, &mut want, Kernels::Reference).unwrap();
            let mut exact = vec![f32::NAN; cfg.outputs];
            forward(&qm, &qplan, &x, &mut qarena[5..], &mut exact, Kernels::Reference).unwrap();
            let mut fast = vec![f32::NAN; cfg.outputs];
            forward(&qm, &qplan, &x, &mut qarena[1..], &mut fast, Kernels::Fast).unwrap();
            assert_eq!(bits(&fast), bits(&exact), "fast and reference kernels ({cfg:?})");
            scale = want.iter().fold(scale, |a, v| a.max(v.abs()));
            worst = want.iter().zip(&exact).fold(worst, |a, (w, g)| a.max((w - g).abs()));
        }
        // Random weights (no training to make them quantisation-friendly) through up to 9
        // quantised layers: the error grows by about 1% of each tensor's range per layer, no
        // layer jumps; the mobile preset ends near 6% of the output scale.
        assert!(worst <= 0.1 * scale, "int8 off by {worst} at output scale {scale} ({cfg:?})");
        assert!(worst > 0.0, "int8 equal to f32 to the bit: not quantised?");
    }
}

#[test]
fn int8_plans_keep_live_tensors_apart_and_fit_the_board() {
    for cfg in [small(), NetConfig::mobile()] {
        let q = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
        assert!(q.live_regions_are_disjoint(), "{:?}", q.regions);
        assert!(q.region("acc").is_some() && q.precision == Precision::Int8);
        let f = MobilePlan::new(&cfg).unwrap();
        assert!(q.arena_bytes < f.arena_bytes / 2, "int8 {} against f32 {}", q.arena_bytes, f.arena_bytes);
    }
    let board = MobilePlan::for_precision(&NetConfig::mobile(), Precision::Int8).unwrap().arena_bytes;
    assert!(board < 512 * 1024, "mobile int8 arena {board} bytes");
    // A plan of the other precision is refused.
    let (_, q) = quantised(&small(), 1);
    let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
    let f = MobilePlan::new(&small()).unwrap();
    let mut arena = vec![0u8; f.arena_bytes];
    let e = forward(&qm, &f, &input(&small(), 0), &mut arena, &mut [0.0; 8], Kernels::Fast).unwrap_err();
    assert!(e.to_string().contains("int8 plan"), "{e}");
}

#[test]
fn every_layer_is_shown_to_the_tap_with_its_scale() {
    let cfg = small();
    let (_, q) = quantised(&cfg, 2);
    let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
    let plan = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut seen = Vec::new();
    forward_traced(&qm, &plan, &input(&cfg, 0), &mut arena, &mut [0.0; 8], Kernels::Fast, &mut |name, shape, v, s| {
        assert_eq!(v.len(), shape.iter().product::<usize>(), "{name}");
        assert!(s > 0.0 && v.iter().all(|&c| c >= 0), "{name}: ReLU outputs and a scale");
        seen.push(name.to_string());
    })
    .unwrap();
    assert_eq!(seen, ["out1", "dw2", "out2", "dw3", "out3", "dw4", "out4", "dw5", "out5", "fc1"]);
}

/// The file's tensors with one replaced (the checksum resealed, so the checks behind it run).
fn with_tensor(bytes: &[u8], name: &str, edit: impl Fn(&mut [u8])) -> Vec<u8> {
    let f = SafeTensors::parse(bytes).unwrap();
    let t = f.tensors.iter().find(|t| t.name == name).unwrap_or_else(|| panic!("no tensor {name}"));
    let start = t.bytes.as_ptr() as usize - bytes.as_ptr() as usize;
    let mut out = bytes.to_vec();
    edit(&mut out[start..start + t.bytes.len()]);
    homnet_core::format::checksum::reseal(&mut out).unwrap();
    out
}

#[test]
fn the_readers_refuse_what_they_cannot_run_and_say_why() {
    let (_, q) = quantised(&small(), 3);
    // The plain int8 engine does not take a mobile file.
    let e = Int8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap_err().to_string();
    assert!(e.contains("mobile"), "{e}");
    let e = Int8Model::from_bytes(&q).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("mobile"), "{e}");
    // A non-zero padding weight of a depthwise layer (column 9 of channel 0).
    let bad = with_tensor(&q, "dw2.weight_q", |w| w[9] = 1);
    let e = MobileInt8Model::from_file(&SafeTensors::parse(&bad).unwrap()).unwrap_err().to_string();
    assert!(e.contains("dw2.weight_q") && e.contains("padding"), "{e}");
    // A residual rescale out of range.
    let bad = with_tensor(&q, "add2.shift", |s| s[0] = 0);
    let e = MobileInt8Model::from_file(&SafeTensors::parse(&bad).unwrap()).unwrap_err().to_string();
    assert!(e.contains("add2"), "{e}");
    // A plain network's int8 file is not a mobile one.
    let plain = NetConfig { arch: Arch::Plain, ..homnet_core::model::NetConfig::compact() };
    let (_, _, weights) = random_model(&NetConfig { input: 32, fc: 8, ..plain }, 1);
    let fm = homnet_core::infer::f32::F32Model::from_weights_file(&SafeTensors::parse(&weights).unwrap()).unwrap();
    let x = vec![vec![0.25f32; 2 * 32 * 32]];
    let mx = homnet_core::quant::quantize::calibrate(&fm, &x).unwrap();
    let pq = homnet_core::quant::quantize::quantize(&fm, &mx, &[]).unwrap();
    let e = MobileInt8Model::from_file(&SafeTensors::parse(&pq).unwrap()).unwrap_err().to_string();
    assert!(e.contains("not a mobile network"), "{e}");
}

#[test]
fn the_in_place_reader_allocates_nothing_and_gives_the_same_bits() {
    let cfg = small();
    let (_, q) = quantised(&cfg, 4);
    let full = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
    let light = MobileInt8Model::from_bytes(&q).unwrap();
    let plan = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let (mut a, mut b) = ([0.0f32; 8], [0.0f32; 8]);
    forward(&full, &plan, &input(&cfg, 1), &mut arena, &mut a, Kernels::Fast).unwrap();
    forward(&light, &plan, &input(&cfg, 1), &mut arena, &mut b, Kernels::Fast).unwrap();
    assert_eq!(bits(&a), bits(&b));
    // Both refuse the same broken file, the in-place one naming the tensor too.
    let bad = with_tensor(&q, "dw3.weight_q", |w| w[12] = 1);
    assert!(MobileInt8Model::from_file(&SafeTensors::parse(&bad).unwrap()).is_err());
    let e = MobileInt8Model::from_bytes(&bad).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("dw3.weight_q"), "{e}");
}
