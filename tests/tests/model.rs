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

    // Mobile: the layer walk, the counts against the built graph, the compute it is made for.
    let mobile = NetConfig::by_name("mobile").unwrap();
    let mut store = ParamStore::new();
    let net = HomographyNet::new(mobile, &mut store, &mut Rng::new(0)).unwrap();
    assert_eq!(store.numel(), mobile.parameter_count());
    let layers: Vec<_> = mobile.mobile_layers().collect();
    assert_eq!(layers.len(), 9);
    assert!(layers[0].stem && layers[0].cin == 2 && layers[0].stride == 2 && layers[0].side_out == 64);
    let residual: Vec<usize> = layers.iter().enumerate().filter(|(_, l)| l.residual).map(|(i, _)| i + 1).collect();
    assert_eq!(residual, [4, 6, 8]);
    assert_eq!(layers[8].side_out, mobile.final_side());
    assert_eq!(mobile.final_side(), 4);
    assert_eq!(net.batch_norms().len(), 17, "a stem and eight layers of two batch norms");
    let macs = mobile.forward_flops() / 2.0;
    assert!((macs / 1e6 - 26.3).abs() < 0.5, "mobile: {macs} multiply-adds");
    assert!(store.numel() < 750_000 && compact.forward_flops() > 5.0 * mobile.forward_flops(), "{}", store.numel());
    println!("mobile: {} parameters, {:.1} M multiply-adds", store.numel(), macs / 1e6);
}

/// The mobile preset's graph on the tape: output shape, the names an audit reads, a residual
/// layer's add, and every parameter's gradient (three entries of each) against central finite
/// differences of the loss through the tape itself, eval-mode batch norm so the loss is a
/// function of each weight alone.
#[test]
fn the_mobile_graph_runs_and_its_gradients_match_finite_differences() {
    use homnet_core::model::config::{Arch, Widths};
    let cfg = NetConfig {
        arch: Arch::Mobile,
        input: 16,
        convs: Widths::of(&[4, 4, 6]),
        pool_after: Widths::of(&[1, 3]),
        fc: 5,
        outputs: 8,
        dropout: 0.0,
    };
    cfg.validate().unwrap();
    let mut store = ParamStore::new();
    let mut rng = Rng::new(7);
    let mut net = HomographyNet::new(cfg, &mut store, &mut rng).unwrap();
    assert_eq!(store.numel(), cfg.parameter_count());
    // Batch norms away from their initial values (beta 0 on a constant input sits a ReLU
    // exactly on its kink) with statistics of their own.
    let bn_params: Vec<_> = store.iter().filter(|(_, n, _)| n.contains("bn")).map(|(id, _, _)| id).collect();
    for id in bn_params {
        store.get_mut(id).data_mut().iter_mut().for_each(|v| *v += rng.range(-0.5, 0.5));
    }
    for (_, bn) in net.batch_norms_mut() {
        bn.running.mean.iter_mut().for_each(|m| *m = rng.range(-0.3, 0.3));
        bn.running.var.iter_mut().for_each(|v| *v = rng.range(0.5, 1.5));
    }
    let x = Tensor::from_fn(&[2, 2, 16, 16], |_| rng.range(-1.0, 1.0)).unwrap();
    let t = Tensor::from_fn(&[2, 8], |_| rng.range(-1.0, 1.0)).unwrap();
    let loss_of = |store: &ParamStore, net: &mut HomographyNet, names: &mut Vec<String>| {
        let mut tape = Tape::new(store);
        let xv = tape.input(x.clone()).unwrap();
        let y = net.forward_observed(&mut tape, xv, false, &Rng::new(0), &mut |n, _| names.push(n)).unwrap();
        let l = tape.mse(y, t.clone()).unwrap();
        (tape.scalar(l).unwrap() as f64, tape.backward(l).unwrap())
    };
    let mut names = Vec::new();
    let (_, g) = loss_of(&store, &mut net, &mut names);
    for want in ["conv1", "dw2", "dwbn2", "dwrelu2", "conv2", "bn2", "relu2", "dw3", "conv3", "fc2"] {
        assert!(names.iter().any(|n| n == want), "{want} missing from {names:?}");
    }
    assert!(!names.iter().any(|n| n == "res3"), "layer 3 changes width and stride: no residual");
    let ids: Vec<_> = store.iter().map(|(id, name, _)| (id, name.to_string())).collect();
    for (id, name) in ids {
        let analytic = g.param(id).unwrap().data().to_vec();
        for k in [0, analytic.len() / 2, analytic.len() - 1] {
            let mut fd = |h: f32| {
                let orig = store.get(id).data()[k];
                store.get_mut(id).data_mut()[k] = orig + h;
                let up = loss_of(&store, &mut net, &mut Vec::new()).0;
                store.get_mut(id).data_mut()[k] = orig - h;
                let down = loss_of(&store, &mut net, &mut Vec::new()).0;
                store.get_mut(id).data_mut()[k] = orig;
                (up - down) / (2.0 * h as f64)
            };
            let a = analytic[k] as f64;
            // A step that moves a ReLU across its kink bends the difference: the closest of
            // four shrinking steps must agree (they converge on the gradient as the step shrinks).
            let numeric = [3e-3f32, 1e-3, 3e-4, 1e-4].map(&mut fd);
            let best = numeric.iter().map(|n| (a - n).abs()).fold(f64::MAX, f64::min);
            assert!(best <= 1e-2 * a.abs() + 5e-3, "{name}[{k}]: {a} vs {numeric:?}");
        }
    }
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

#[test]
fn the_architecture_reads_from_the_config_and_defaults_to_plain() {
    use homnet_core::model::config::{parse_net_config, Arch};
    let body = r#""input":128,"convs":[16,32,64,64,128,128,256,256,256],"pool_after":[1,3,5,7,9],"fc":128,"outputs":8,"dropout":0.5"#;
    let mobile = parse_net_config(&format!("{{\"arch\":\"mobile\",{body}}}")).unwrap();
    assert_eq!(mobile, NetConfig::mobile());
    assert_eq!(parse_net_config(&format!("{{{body}}}")).unwrap().arch, Arch::Plain);
    let e = parse_net_config(&format!("{{\"arch\":\"resnet\",{body}}}")).unwrap_err().to_string();
    assert!(e.contains("neither plain nor mobile"), "{e}");
    let e = parse_net_config(&format!("{{\"arch\":\"mobile\",\"arch\":\"plain\",{body}}}")).unwrap_err().to_string();
    assert!(e.contains("twice"), "{e}");
}
