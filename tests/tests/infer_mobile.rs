//! The mobile network's f32 engine: it equals the training graph's eval-mode forward, its fast
//! and reference kernels give the same bits, its plan keeps every live tensor apart (a residual
//! layer's input through its add included), and it refuses what it cannot run.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::mobile::{forward, forward_traced, MobileF32Model, MobilePlan};
use homnet_core::infer::Kernels;
use homnet_core::model::NetConfig;

mod support;
use support::{bits, graph_forward, mobile_input as input, random_model, small_mobile as small};

#[test]
fn the_mobile_engine_equals_the_training_graph_in_eval_mode() {
    for cfg in [small(), NetConfig::mobile()] {
        let (mut net, store, bytes) = random_model(&cfg, 11);
        let m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
        let plan = MobilePlan::new(&cfg).unwrap();
        // Start unaligned and dirty: the pass aligns and overwrites what it reads.
        let mut arena = vec![0xAAu8; plan.arena_bytes + 3];
        for seed in 0..2 {
            let x = input(&cfg, seed);
            let want = graph_forward(&mut net, &store, &x);
            let mut got = vec![f32::NAN; cfg.outputs];
            forward(&m, &plan, &x, &mut arena[3..], &mut got, Kernels::Reference).unwrap();
            let mut fast = vec![f32::NAN; cfg.outputs];
            forward(&m, &plan, &x, &mut arena[1..], &mut fast, Kernels::Fast).unwrap();
            assert_eq!(bits(&fast), bits(&got), "fast and reference kernels");
            let scale = want.iter().fold(0.0f32, |a, b| a.max(b.abs())).max(1e-3);
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-5 * scale.max(1.0), "{g} vs {w} (scale {scale}, {cfg:?})");
            }
        }
    }
}

#[test]
fn every_layer_is_shown_to_the_tap_in_order() {
    let cfg = small();
    let (_, _, bytes) = random_model(&cfg, 2);
    let m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let plan = MobilePlan::new(&cfg).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut seen = Vec::new();
    let mut out = vec![0.0; 8];
    forward_traced(&m, &plan, &input(&cfg, 0), &mut arena, &mut out, Kernels::Fast, &mut |name, shape, v| {
        assert_eq!(v.len(), shape.iter().product::<usize>(), "{name}");
        seen.push((name.to_string(), shape));
    })
    .unwrap();
    let names: Vec<&str> = seen.iter().map(|s| s.0.as_str()).collect();
    assert_eq!(names, ["out1", "dw2", "out2", "dw3", "out3", "dw4", "out4", "dw5", "out5", "fc1", "fc2"]);
    assert_eq!(seen[0].1, [16, 16, 8]);
    assert_eq!(seen[4].1, [8, 8, 16]);
}

#[test]
fn the_plan_keeps_live_tensors_apart_and_residual_inputs_alive() {
    for cfg in [small(), NetConfig::mobile()] {
        let plan = MobilePlan::new(&cfg).unwrap();
        assert!(plan.live_regions_are_disjoint(), "{:?}", plan.regions);
        for (i, l) in cfg.mobile_layers().enumerate() {
            if !l.residual {
                continue;
            }
            // The layer's input (the previous layer's output) is live until this layer's
            // output is written, so the first fit cannot have put the output on it.
            let input = plan.region(&format!("out{i}")).unwrap();
            let output = plan.region(&format!("out{}", i + 1)).unwrap();
            assert!(input.last_layer >= output.first_layer, "{input:?} {output:?}");
            assert!(input.offset + input.bytes <= output.offset || output.offset + output.bytes <= input.offset);
        }
        // A plan with the residual liveness dropped is caught by the check.
        let mut broken = plan.clone();
        let n = broken.regions.len();
        for r in broken.regions[..n - 1].iter_mut() {
            r.offset = 0;
        }
        assert!(!broken.live_regions_are_disjoint());
    }
}

#[test]
fn the_mobile_engine_refuses_what_it_cannot_run() {
    let cfg = small();
    let (_, _, bytes) = random_model(&cfg, 4);
    let file = SafeTensors::parse(&bytes).unwrap();
    let m = MobileF32Model::from_weights_file(&file).unwrap();
    let plan = MobilePlan::new(&cfg).unwrap();
    let mut out = vec![0.0; 8];
    let x = input(&cfg, 0);
    let mut small_arena = vec![0u8; plan.arena_bytes - 1];
    assert!(forward(&m, &plan, &x, &mut small_arena, &mut out, Kernels::Fast)
        .unwrap_err()
        .to_string()
        .contains("arena"));
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut nan = x.clone();
    nan[7] = f32::NAN;
    assert!(forward(&m, &plan, &nan, &mut arena, &mut out, Kernels::Fast).is_err());
    assert!(forward(&m, &plan, &x[1..], &mut arena, &mut out, Kernels::Fast).is_err());
    let other = MobilePlan::new(&NetConfig { fc: 16, ..cfg }).unwrap();
    assert!(forward(&m, &other, &x, &mut arena, &mut out, Kernels::Fast).is_err());
    // The plain network is not a mobile one, and the other way round.
    assert!(MobilePlan::new(&NetConfig::compact()).is_err());
    assert!(homnet_core::infer::f32::F32Model::from_weights_file(&file).is_err());
}
