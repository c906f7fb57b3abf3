//! The audit trace: the engines' per-layer taps change nothing and agree between the fast and
//! reference kernels layer by layer; `homnet trace` on the bundled model writes every layer of
//! every engine, its table holds the engines to their tolerances, and bad files are errors
//! naming the file.

use homnet_core::format::safetensors::{Dtype, SafeTensors};
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::trace::{Point, Tap, Values};
use homnet_core::infer::{f32 as engine_f32, int8, Kernels, Plan, Precision};
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use homnet_train::predict::estimate::Fit;
use homnet_train::trace::{summary_table, trace, write_trace, TraceRequest};
use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

type Taps = Vec<(Point, Vec<u32>)>;

/// Every tap's values as bit patterns (f32 bits or int8 codes).
fn bits(taps: &mut Taps) -> impl FnMut(Tap<'_>) + '_ {
    |t: Tap<'_>| {
        let v = match t.values {
            Values::F32(v) => v.iter().map(|x| x.to_bits()).collect(),
            Values::Int8 { codes, scale } => codes.iter().map(|&q| q as u8 as u32).chain([scale.to_bits()]).collect(),
        };
        taps.push((t.point, v))
    }
}

#[test]
fn taps_change_nothing_and_each_layer_matches_the_reference() {
    let cfg = NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 32,
        convs: Widths::of(&[8, 16, 16, 32]),
        pool_after: Widths::of(&[1, 3]),
        fc: 24,
        outputs: 8,
        dropout: 0.0,
    };
    let bytes = homnet_train::bench::random_weights(&cfg, 3).unwrap();
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let inputs = homnet_train::bench::synthetic_inputs(32, 4, 5);
    let q = quantize(&fm, &calibrate(&fm, &inputs).unwrap(), &[]).unwrap();
    let qf = SafeTensors::parse(&q).unwrap();
    let qm = Int8Model::from_file(&qf).unwrap();
    let (pf, pq) = (Plan::new(&cfg, Precision::F32).unwrap(), Plan::new(&cfg, Precision::Int8).unwrap());
    let (mut af, mut aq) = (vec![0u8; pf.arena_bytes], vec![0u8; pq.arena_bytes]);
    let want_points: Vec<Point> =
        [Point::Input].into_iter().chain((0..4).map(Point::Conv)).chain([Point::Fc1, Point::Fc2]).collect();
    for x in &inputs {
        let (mut plain, mut traced) = ([0.0f32; 8], [0.0f32; 8]);
        let mut per_kernels: Vec<Taps> = Vec::new();
        for kernels in [Kernels::Fast, Kernels::Reference] {
            let mut taps = Vec::new();
            int8::forward(&qm, &pq, x, &mut aq, &mut plain, kernels).unwrap();
            int8::forward_traced(&qm, &pq, x, &mut aq, &mut traced, kernels, &mut bits(&mut taps)).unwrap();
            assert_eq!(plain.map(f32::to_bits), traced.map(f32::to_bits), "the int8 trace changed the result");
            assert_eq!(taps.iter().map(|t| t.0).collect::<Vec<_>>(), want_points);
            per_kernels.push(taps);
        }
        assert_eq!(per_kernels[0], per_kernels[1], "int8: a fast kernel differs from the reference at some layer");
        let mut taps = Vec::new();
        engine_f32::forward(&fm, &pf, x, &mut af, &mut plain, None, Kernels::Fast).unwrap();
        engine_f32::forward_traced(&fm, &pf, x, &mut af, &mut traced, Kernels::Fast, &mut bits(&mut taps)).unwrap();
        assert_eq!(plain.map(f32::to_bits), traced.map(f32::to_bits), "the f32 trace changed the result");
        let mut reference = Vec::new();
        engine_f32::forward_traced(&fm, &pf, x, &mut af, &mut traced, Kernels::Reference, &mut bits(&mut reference))
            .unwrap();
        assert_eq!(taps, reference, "f32 exact mode: a fast kernel differs from the reference at some layer");
        // Shapes: conv1 pools (32 -> 16), conv3 pools (16 -> 8).
        let len = |p: Point| taps.iter().find(|t| t.0 == p).unwrap().1.len();
        assert_eq!(len(Point::Conv(0)), 16 * 16 * 8);
        assert_eq!(len(Point::Conv(3)), 8 * 8 * 32);
        assert_eq!(len(Point::Fc2), 8);
    }
}

#[test]
fn the_bundled_model_traces_every_layer_of_every_engine() {
    let dir = tempfile::tempdir().unwrap();
    let req = TraceRequest {
        model: repo().join("models/compact-regression.safetensors"),
        int8: Some(repo().join("models/compact-regression.int8.safetensors")),
        a: repo().join("data/cc0/astronaut.png"),
        b: repo().join("data/cc0/coffee.png"),
        fit: Fit::Resize,
    };
    let t = trace(&req).unwrap();
    let out = dir.path().join("trace.safetensors");
    write_trace(&t, &out).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let f = SafeTensors::parse(&bytes).unwrap();
    assert!(f.checked, "the trace is sealed with its checksum");
    assert_eq!(f.meta("format"), Some("homnet-trace/1"));
    assert!(f.meta("a_input").unwrap().contains("astronaut.png (512x512): the whole image resized to 128x128"));
    assert!(f.meta("b_input").unwrap().contains("coffee.png (600x400)"), "{:?}", f.meta("b_input"));
    assert!(f.meta("model").unwrap().contains("crc32:"));
    f.expect("input", Dtype::F32, &[2, 128, 128]).unwrap();
    for n in 1..=8 {
        for node in ["conv", "bn", "relu"] {
            f.tensor(&format!("graph.{node}{n}")).unwrap();
        }
        f.tensor(&format!("f32.conv{n}")).unwrap();
        f.tensor(&format!("int8.conv{n}.codes")).unwrap();
        f.expect(&format!("int8.conv{n}.scale"), Dtype::F32, &[1]).unwrap();
    }
    f.expect("graph.pool1", Dtype::F32, &[1, 32, 64, 64]).unwrap();
    f.expect("f32.conv1", Dtype::F32, &[64, 64, 32]).unwrap();
    f.expect("int8.conv8.codes", Dtype::I8, &[8, 8, 128]).unwrap();
    f.expect("int8.fc2", Dtype::F32, &[1, 1, 8]).unwrap();
    f.expect("graph.fc2", Dtype::F32, &[1, 8]).unwrap();

    assert_eq!(t.rows.len(), 11, "input, 8 conv blocks, fc1, fc2");
    for r in &t.rows[1..] {
        let (scale, graph, int8) = (r.f32_max_abs.unwrap(), r.graph_vs_f32.unwrap(), r.int8_vs_f32.unwrap());
        assert!(scale > 0.1, "{}: max {scale}", r.name);
        // The engine folds BatchNorm and sums in another order: float rounding only.
        assert!(graph <= 1e-5 * scale.max(1.0), "{}: graph vs engine {graph} at scale {scale}", r.name);
        // int8: a few per cent of the layer's range, and well above zero (the codes are coarse).
        assert!(int8 > 1e-4 * scale && int8 < 0.1 * scale, "{}: int8 vs f32 {int8} at scale {scale}", r.name);
    }
    let table = summary_table(&t.rows);
    assert!(table.lines().count() == 13 && table.contains("| conv8 | [8, 8, 128] |"), "{table}");
    // The int8 output tap is what the int8 engine estimates from.
    let int8_fc2 = f.tensor("int8.fc2").unwrap();
    let est = homnet_train::predict::load_model(&req.int8.clone().unwrap()).unwrap();
    let input = f.tensor("input").unwrap();
    let x = homnet_core::Tensor::new(&[1, 2, 128, 128], (0..input.len()).map(|i| input.f32_at(i)).collect()).unwrap();
    let pred = est.predict(x).unwrap();
    for (c, p) in pred[0].iter().enumerate() {
        assert_eq!((int8_fc2.f32_at(c) * est.target_scale).clamp(-est.rho, est.rho).to_bits(), p.to_bits());
    }
}

#[test]
fn bad_models_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(repo().join("models/compact-regression.int8.safetensors")).unwrap();
    let req = |model: PathBuf, int8: Option<PathBuf>| TraceRequest {
        model,
        int8,
        a: repo().join("data/cc0/brick.png"),
        b: repo().join("data/cc0/gravel.png"),
        fit: Fit::CenterCrop,
    };
    // One flipped bit in the weights: the checksum fails.
    let mut flipped = good.clone();
    let at = flipped.len() - 1000;
    flipped[at] ^= 0x10;
    let bad = dir.path().join("flipped.int8.safetensors");
    std::fs::write(&bad, &flipped).unwrap();
    let e = trace(&req(bad.clone(), None)).err().unwrap().to_string();
    assert!(e.contains("flipped.int8.safetensors") && e.contains("checksum"), "{e}");
    // A config no engine knows (an unknown field value), resealed so only the config is wrong.
    let text = String::from_utf8_lossy(&good).into_owned();
    assert!(text.contains("\\\"fc\\\":128"));
    let header_len = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut header = std::str::from_utf8(&good[8..8 + header_len]).unwrap().replace("\\\"fc\\\":128", "\\\"fc\\\":0");
    let digits = header.find("\"checksum\":\"crc32:").unwrap() + "\"checksum\":\"crc32:".len();
    header.replace_range(digits..digits + 8, "00000000");
    let mut odd = (header.len() as u64).to_le_bytes().to_vec();
    odd.extend_from_slice(header.as_bytes());
    odd.extend_from_slice(&good[8 + header_len..]);
    homnet_core::format::checksum::seal(&mut odd).unwrap();
    let unknown = dir.path().join("odd-config.int8.safetensors");
    std::fs::write(&unknown, &odd).unwrap();
    let e = trace(&req(unknown, None)).err().unwrap().to_string();
    assert!(e.contains("odd-config.int8.safetensors"), "{e}");
    // An int8 --model with --int8; two different networks.
    let int8 = repo().join("models/compact-regression.int8.safetensors");
    let e = trace(&req(int8.clone(), Some(int8.clone()))).err().unwrap().to_string();
    assert!(e.contains("already an int8 file"), "{e}");
    // An int8 model alone traces the int8 engine; the centre crop is recorded.
    let t = trace(&req(int8, None)).unwrap();
    assert!(t.rows.iter().all(|r| r.f32_max_abs.is_none() && r.saturated.is_some() || r.name == "fc2"));
    let a_input = &t.metadata.iter().find(|(k, _)| k == "a_input").unwrap().1;
    assert!(a_input.contains("the centred square resized to 128x128"), "{a_input}");
}
