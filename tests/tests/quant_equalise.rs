//! Channel equalisation before int8 quantisation (`quant::equalise`): outlier channels of a
//! mobile network's layer outputs come under their tensor's limit (but for the chain FC1 reads),
//! the rewritten network gives the original's output bits in f32, and in its int8 file the
//! other channels of those tensors get finer codes.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::mobile::{forward, forward_traced, MobileF32Model, MobilePlan};
use homnet_core::infer::mobile_int8::{forward_traced as int8_traced, MobileInt8Model};
use homnet_core::infer::{Kernels, Precision};
use homnet_core::quant::equalise::{chains, channel_maxima, equalise, quantile90, OUTLIER_FACTOR};
use homnet_core::quant::mobile::{calibrate, quantize};

mod support;
use support::{bits, mobile_input as input, random_model, small_mobile as small};

/// The small mobile network with outlier channels (rows and biases scaled up 40x so the channel
/// stays positive and large): channel 3 of the stem, which the residual layer after it carries
/// on (the first chain), and with `last` channel 0 of the last layer (the chain FC1 reads). One
/// per tensor: with 8 channels, a second would be the tensor's 0.9 quantile.
fn network(last: bool) -> MobileF32Model {
    let (_, _, bytes) = random_model(&small(), 7);
    let mut m = MobileF32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let n = m.layers.len();
    let outliers: &[(usize, usize)] = if last { &[(0, 3), (n - 1, 0)] } else { &[(0, 3)] };
    for &(layer, c) in outliers {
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
    let m = network(true);
    let cfg = m.config;
    let xs: Vec<Vec<f32>> = (0..6).map(|s| input(&cfg, 40 + s)).collect();
    let before = channel_maxima(&m, &xs).unwrap();
    let (e, scaled) = equalise(&m, &before).unwrap();
    let after = channel_maxima(&e, &xs).unwrap();
    let ch = chains(&m);
    assert_eq!(ch, vec![(0, 1), (2, 4)], "small_mobile's residual layers are 2, 4 and 5");
    let n = m.layers.len();
    assert!(scaled.iter().any(|s| s.channel == 3), "{scaled:?}");
    for s in &scaled {
        assert!(s.factor >= s.ratio && s.factor < 2.0 * s.ratio && s.factor.log2().fract() == 0.0, "{s:?}");
        assert!((s.first, s.last) == (1, 2), "only the first chain (FC1 reads the second): {s:?}");
    }
    for (t, (b, a)) in before.iter().zip(&after).enumerate().take(2) {
        let limit = OUTLIER_FACTOR * quantile90(b);
        for (c, v) in a.iter().enumerate() {
            assert!(*v <= limit, "layer {} channel {c}: {v} over {limit} (was {})", t + 1, b[c]);
        }
    }
    assert!(after[0][3] <= before[0][3] / 8.0 && after[1][3] <= before[1][3] / 8.0, "{scaled:?}");
    assert!(before[n - 1][0] > 4.0 * quantile90(&before[n - 1]), "the last layer's outlier: {:?}", before[n - 1]);
    assert_eq!(after[n - 1], before[n - 1], "the chain FC1 reads is left alone");
    for x in &xs {
        assert_eq!(bits(&run(&m, x)), bits(&run(&e, x)));
    }
}

/// Each output tensor of `model`'s int8 file, dequantised, over `x`: (name, values).
fn int8_tensors(model: &MobileF32Model, calib: &[Vec<f32>], x: &[f32]) -> Vec<(String, Vec<f32>)> {
    let q = quantize(model, &calibrate(model, calib).unwrap(), &[]).unwrap();
    let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q).unwrap()).unwrap();
    let plan = MobilePlan::for_precision(&model.config, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut seen = Vec::new();
    let mut out = vec![0.0; model.config.outputs];
    int8_traced(&qm, &plan, x, &mut arena, &mut out, Kernels::Fast, &mut |name, _, v, s| {
        seen.push((name.to_string(), v.iter().map(|&c| c as f32 * s).collect()));
    })
    .unwrap();
    seen
}

/// The f32 engine's output tensors over `x`: (name, values).
fn f32_tensors(model: &MobileF32Model, x: &[f32]) -> Vec<(String, Vec<f32>)> {
    let plan = MobilePlan::new(&model.config).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut seen = Vec::new();
    let mut out = vec![0.0; model.config.outputs];
    forward_traced(model, &plan, x, &mut arena, &mut out, Kernels::Reference, &mut |name, _, v| {
        seen.push((name.to_string(), v.to_vec()));
    })
    .unwrap();
    seen
}

#[test]
fn equalised_tensors_give_the_other_channels_finer_codes() {
    // The outlier, channel 3 of out1 and out2 (8 channels each), sets each tensor's scale
    // without equalisation; divided down, the other seven channels' int8 values come closer to
    // their f32 ones.
    let m = network(false);
    let cfg = m.config;
    let calib: Vec<Vec<f32>> = (0..8).map(|s| input(&cfg, 100 + s)).collect();
    let (e, scaled) = equalise(&m, &channel_maxima(&m, &calib).unwrap()).unwrap();
    assert!(scaled.iter().any(|s| s.channel == 3 && s.factor >= 8.0), "{scaled:?}");
    for seed in 0..3 {
        let x = input(&cfg, seed);
        let want = f32_tensors(&m, &x);
        let (plain, equalised) = (int8_tensors(&m, &calib, &x), int8_tensors(&e, &calib, &x));
        for name in ["out1", "out2"] {
            let get = |t: &[(String, Vec<f32>)]| t.iter().find(|(n, _)| n == name).unwrap().1.clone();
            let (w, a, b) = (get(&want), get(&plain), get(&equalised));
            // Mean absolute error over the channels other than 3 (8 channels per pixel).
            let err = |g: &[f32]| {
                let (mut sum, mut count) = (0.0f64, 0usize);
                for (i, (w, g)) in w.iter().zip(g).enumerate() {
                    if i % 8 != 3 {
                        sum += (w - g).abs() as f64;
                        count += 1;
                    }
                }
                sum / count as f64
            };
            let (ea, eb) = (err(&a), err(&b));
            assert!(eb < 0.5 * ea, "{name}, input {seed}: other channels' int8 error {eb} equalised against {ea}");
        }
    }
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
