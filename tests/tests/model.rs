//! HomographyNet's presets and heads: sizes, output shapes, the classification bins and their
//! decoding.

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::model::heads::{decode_classification, normalize_input, regression_offset, regression_target, Bins};
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::{Rng, Tensor};

#[test]
fn presets_have_the_documented_size_and_compute() {
    let paper = NetConfig::paper();
    let mut store = ParamStore::new();
    HomographyNet::new(paper, &mut store, &mut Rng::new(0)).unwrap();
    assert_eq!(store.numel(), paper.parameter_count());
    assert!((store.numel() as f64 / 1e6 - 34.2).abs() < 0.05, "paper: {} parameters", store.numel());
    assert!((paper.forward_flops() / 1e9 - 2.52).abs() < 0.01, "paper: {} FLOP", paper.forward_flops());

    let compact = NetConfig::compact();
    let mut store = ParamStore::new();
    HomographyNet::new(compact, &mut store, &mut Rng::new(0)).unwrap();
    assert_eq!(store.numel(), compact.parameter_count());
    assert!(
        store.numel() <= 1_500_000 && compact.forward_flops() <= 0.3e9,
        "{} params, {} FLOP",
        store.numel(),
        compact.forward_flops()
    );
    println!("compact: {} parameters, {:.3} GFLOP", store.numel(), compact.forward_flops() / 1e9);
    let cls = compact.with_classification_head(21);
    assert!(cls.parameter_count() <= 1_500_000);
    assert!(NetConfig::by_name("tiny").is_err());
}

#[test]
fn both_heads_give_the_right_output_shapes() {
    for cfg in [NetConfig::compact(), NetConfig::compact().with_classification_head(21)] {
        let mut store = ParamStore::new();
        let mut rng = Rng::new(1);
        let mut net = HomographyNet::new(cfg, &mut store, &mut rng).unwrap();
        let x = Tensor::from_fn(&[3, 2, 128, 128], |_| normalize_input(rng.uniform())).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input(x).unwrap();
        let y = net.forward(&mut tape, xv, true, &rng).unwrap();
        assert_eq!(tape.value(y).unwrap().shape(), &[3, cfg.outputs]);
        let wrong = tape.input(Tensor::zeros(&[1, 2, 64, 64]).unwrap()).unwrap();
        assert!(net.forward(&mut tape, wrong, false, &rng).is_err());
    }
}

#[test]
fn classification_bins_and_decoding() {
    let bins = Bins::paper(32.0);
    assert_eq!(bins.centre(0), -32.0);
    assert_eq!(bins.centre(10), 0.0);
    assert_eq!(bins.centre(20), 32.0);
    assert!((bins.step() - 3.2).abs() < 1e-6);
    for (offset, label) in
        [(-32.0, 0), (-30.5, 0), (-29.0, 1), (0.0, 10), (1.59, 10), (1.61, 11), (32.0, 20), (40.0, 20)]
    {
        assert_eq!(bins.label(offset).unwrap(), label, "offset {offset}");
    }
    assert!(bins.label(f32::NAN).is_err());
    // Logits that put almost all mass on bin 15 for coordinate 0 and split 50/50 between bins
    // 4 and 6 for coordinate 1.
    let mut logits = vec![-30.0f32; 8 * 21];
    logits[15] = 10.0;
    logits[21 + 4] = 5.0;
    logits[21 + 6] = 5.0;
    let d = decode_classification(&logits, bins).unwrap();
    assert!((d.argmax[0] - bins.centre(15)).abs() < 1e-6);
    assert!((d.expected[0] - bins.centre(15)).abs() < 1e-3);
    assert!((d.expected[1] - bins.centre(5)).abs() < 1e-3, "midway between bins 4 and 6: {}", d.expected[1]);
    assert!((d.corner_confidence[0] - 0.5).abs() < 1e-3, "{:?}", d.corner_confidence);
    assert!(d.corner_confidence[1] < 0.01, "uniform coordinates are not confident");
    assert!(decode_classification(&logits[..100], bins).is_err());
    // Regression scaling round trip.
    assert!((regression_offset(regression_target(-17.5, 32.0), 32.0) + 17.5).abs() < 1e-6);
}
