//! Channel equalisation before int8 quantisation (`quant::equalise`): outlier channels of a
//! mobile network's layer outputs come under their tensor's limit, the rewritten network gives
//! the original's output bits in f32, and its int8 file tracks f32 better than the original's.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::mobile::{forward, MobileF32Model, MobilePlan};
use homnet_core::infer::mobile_int8::{forward as int8_forward, MobileInt8Model};
use homnet_core::infer::{Kernels, Precision};
use homnet_core::quant::equalise::{chains, channel_maxima, equalise, quantile90, OUTLIER_FACTOR};
use homnet_core::quant::mobile::{calibrate, quantize};

mod support;
use support::{bits, mobile_input as input, random_model, small_mobile as small};

/// The small mobile network with three outlier channels (rows and biases scaled up 40x so the
/// channel stays positive and large): channel 3 of the stem (the first chain, with a residual
/// layer), channel 1 of the second chain's first layer, channel 0 of the last layer (read by FC1).
fn network() -> MobileF32Model {
    let (_, _, bytes) = random_model(&small(), 7);
    let mut m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let n = m.layers.len();
    let (second, _) = chains(&m)[1];
    for (layer, c) in [(0, 3), (second, 1), (n - 1, 0)] {
        let conv = &mut m.layers[layer].conv;
        let kp = conv.k_pad;
        conv.weights[c * kp..(c + 1) * kp].iter_mut().for_each(|w| *w *= 40.0);
        conv.bias[c] = conv.bias[c].abs() * 40.0 + 20.0;
    }
    m
}

fn run(m: &MobileF32Model, x: &[f32]) -> Vec<f32> {
    let plan = MobilePlan::new(&m.config).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut out = vec![0.0; m.config.outputs];
    forward(m, &plan, x, &mut arena, &mut out, Kernels::Reference).unwrap();
    out
}

#[test]
fn outlier_channels_come_under_the_limit_and_the_f32_output_bits_do_not_change() {
    let m = network();
    let cfg = m.config;
    let xs: Vec<Vec<f32>> = (0..6).map(|s| input(&cfg, 40 + s)).collect();
    let before = channel_maxima(&m, &xs).unwrap();
    let (e, scaled) = equalise(&m, &before).unwrap();
    let after = channel_maxima(&e, &xs).unwrap();
    let ch = chains(&m);
    assert_eq!(ch, vec![(0, 1), (2, 4)], "small_mobile's residual layers are 2, 4 and 5");
    let n = m.layers.len();
    for (first, c) in [(1, 3), (3, 1), (3, 0)] {
        assert!(
            scaled.iter().any(|s| s.first == first && s.channel == c),
            "chain from {first}, channel {c}: {scaled:?}"
        );
    }
    for s in &scaled {
        assert!(s.factor >= s.ratio && s.factor < 2.0 * s.ratio && s.factor.log2().fract() == 0.0, "{s:?}");
        assert!(s.last == if s.first == 1 { 2 } else { n }, "{s:?}");
    }
    for (t, (b, a)) in before.iter().zip(&after).enumerate() {
        let limit = OUTLIER_FACTOR * quantile90(b);
        for (c, v) in a.iter().enumerate() {
            assert!(*v <= limit, "layer {} channel {c}: {v} over {limit} (was {})", t + 1, b[c]);
        }
    }
    assert!(after[0][3] <= before[0][3] / 8.0 && after[n - 1][0] <= before[n - 1][0] / 8.0, "{scaled:?}");
    for x in &xs {
        assert_eq!(bits(&run(&m, x)), bits(&run(&e, x)));
    }
}

#[test]
fn the_equalised_int8_file_tracks_f32_closer() {
    let m = network();
    let cfg = m.config;
    let calib: Vec<Vec<f32>> = (0..8).map(|s| input(&cfg, 100 + s)).collect();
    let (e, _) = equalise(&m, &channel_maxima(&m, &calib).unwrap()).unwrap();
    let plan = MobilePlan::for_precision(&cfg, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut error = |model: &MobileF32Model| {
        let q = quantize(model, &calibrate(model, &calib).unwrap(), &[]).unwrap();
        let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
        let mut worst = 0.0f32;
        for seed in 0..6 {
            let x = input(&cfg, seed);
            let want = run(&m, &x);
            let mut got = vec![f32::NAN; cfg.outputs];
            int8_forward(&qm, &plan, &x, &mut arena, &mut got, Kernels::Fast).unwrap();
            worst = want.iter().zip(&got).fold(worst, |a, (w, g)| a.max((w - g).abs()));
        }
        worst
    };
    let plain = error(&m);
    let equalised = error(&e);
    assert!(equalised < 0.7 * plain, "int8 error {equalised} equalised against {plain} without");
}

#[test]
fn a_network_without_outliers_is_unchanged_and_bad_maxima_are_refused() {
    let (_, _, bytes) = random_model(&small(), 7);
    let m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let flat: Vec<Vec<f32>> = m.layers.iter().map(|l| vec![1.0; l.shape.cout]).collect();
    let (e, scaled) = equalise(&m, &flat).unwrap();
    assert!(scaled.is_empty());
    assert_eq!(e, m);
    let mut nan = flat.clone();
    nan[0][0] = f32::NAN;
    assert!(equalise(&m, &nan).unwrap_err().to_string().contains("finite"));
    assert!(equalise(&m, &flat[1..]).unwrap_err().to_string().contains("do not match"));
    assert!(channel_maxima(&m, &[]).is_err());
}
