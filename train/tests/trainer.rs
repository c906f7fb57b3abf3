//! The trainer: 2n iterations straight equal n + resume + n bit for bit; checkpoints are kept
//! to the configured number; a NaN loss stops with an error naming the iteration and leaves the
//! last checkpoint intact; a changed configuration refuses to resume.

use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_train::checkpoint;
use homnet_train::data::{load_dir, Preset};
use homnet_train::trainer::{Head, TrainConfig, Trainer};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn tiny() -> TrainConfig {
    TrainConfig {
        net: NetConfig {
            arch: homnet_core::model::config::Arch::Plain,
            input: 32,
            convs: Widths::of(&[4, 8]),
            pool_after: Widths::of(&[1]),
            fc: 16,
            outputs: 8,
            dropout: 0.5,
        },
        head: Head::Regression,
        data: Preset { name: "tiny", width: 64, height: 56, patch: 32, rho: 6.0, pairs: 0 },
        batch: 6,
        iterations: 6,
        checkpoint_every: 2,
        keep_checkpoints: 2,
        val_every: 3,
        val_pairs: 12,
        lr: 0.01,
        ..TrainConfig::paper()
    }
}

fn images() -> Arc<Vec<homnet_train::data::GrayImage>> {
    images_at(64, 56)
}

/// The bundled CC0 images resized to w x h.
fn images_at(w: usize, h: usize) -> Arc<Vec<homnet_train::data::GrayImage>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    Arc::new(load_dir(&[dir], w, h).unwrap().0)
}

/// The weights file of a `tiny()` run trained to its end in `dir` (no validation).
fn tiny_weights(imgs: &Arc<Vec<homnet_train::data::GrayImage>>, dir: &Path) -> std::path::PathBuf {
    let mut t = Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, dir, false).unwrap();
    t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, _, _, _| {}).unwrap().weights.unwrap()
}

fn weights_of(t: &Trainer) -> Vec<(String, Vec<u32>)> {
    let mut out: Vec<(String, Vec<u32>)> =
        t.store().iter().map(|(_, n, v)| (n.to_string(), v.data().iter().map(|x| x.to_bits()).collect())).collect();
    for (name, bn) in t.net().batch_norms() {
        out.push((name, bn.running.mean.iter().chain(&bn.running.var).map(|x| x.to_bits()).collect()));
    }
    out
}

/// The mobile preset trains, resumes bit for bit (every batch norm's statistics included, the
/// depthwise ones too), writes its architecture into the weights' config, and the forward
/// engines refuse it with a reason instead of running it as a plain network.
#[test]
fn a_mobile_network_trains_resumes_runs_on_its_engines_and_quantizes() {
    use homnet_core::model::config::Arch;
    let mobile = || TrainConfig {
        net: NetConfig {
            arch: Arch::Mobile,
            input: 32,
            convs: Widths::of(&[4, 8, 8]),
            pool_after: Widths::of(&[1, 2]),
            fc: 16,
            outputs: 8,
            dropout: 0.0,
        },
        ..tiny()
    };
    let imgs = images();
    let (stop, meta) = (AtomicBool::new(false), BTreeMap::new());
    let straight_dir = tempfile::tempdir().unwrap();
    let mut straight = Trainer::new(mobile(), imgs.clone(), Some(imgs.clone()), straight_dir.path(), false).unwrap();
    let out = straight.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert!(out.last_loss.is_finite() && out.last_val_mace.is_some_and(|m| m.is_finite()));
    let split_dir = tempfile::tempdir().unwrap();
    let mut first =
        Trainer::new(TrainConfig { iterations: 3, ..mobile() }, imgs.clone(), None, split_dir.path(), false).unwrap();
    first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    drop(first);
    let mut second = Trainer::new(mobile(), imgs.clone(), Some(imgs), split_dir.path(), true).unwrap();
    second.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    let names: Vec<String> = weights_of(&straight).into_iter().map(|(n, _)| n).collect();
    assert!(names.iter().any(|n| n == "dwbn3") && names.iter().any(|n| n == "dw2.weight"), "{names:?}");
    assert_eq!(weights_of(&straight), weights_of(&second), "n + resume + n differs from 2n");
    let weights = out.weights.unwrap();
    let file = checkpoint::read_tensors(&weights, checkpoint::WEIGHTS_FORMAT).unwrap();
    assert!(file.metadata["config"].contains("\"arch\":\"mobile\""), "{}", file.metadata["config"]);
    assert_eq!(checkpoint::parse_config(Path::new("x"), &file.metadata["config"]).unwrap(), mobile().net);
    assert!(file.tensors.contains_key("dwbn2.running_var"));
    // The mobile f32 engine runs the file: finite offsets for a batch of two pairs.
    let model = homnet_train::predict::load_model(&weights).unwrap();
    assert!(matches!(model.engine, homnet_train::predict::Engine::Mobile(_)));
    let x = homnet_core::Tensor::new(
        &[2, 2, 32, 32],
        (0..2 * 2 * 32 * 32).map(|i| ((i % 37) as f32 / 37.0) - 0.5).collect(),
    )
    .unwrap();
    let offsets = model.predict(x).unwrap();
    assert_eq!(offsets.len(), 2);
    assert!(offsets.iter().flatten().all(|v| v.is_finite()), "{offsets:?}");
    // quantize takes it: the int8 file runs on the mobile int8 engine, near the f32 offsets.
    let q = tempfile::tempdir().unwrap();
    let int8 = q.path().join("q.int8.safetensors");
    let cc0 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    let report = homnet_train::quantize::quantize_file(&weights, &[cc0], 16, 0, &[], true, &int8).unwrap();
    assert_eq!(report.maxima.len(), 3 + 1, "one maximum per layer output and FC1");
    // The file says whether equalisation ran and which channels it scaled.
    let file = std::fs::read(&int8).unwrap();
    let rule = homnet_core::format::safetensors::SafeTensors::parse(&file)
        .unwrap()
        .meta("channel_equalisation")
        .unwrap()
        .to_string();
    assert!(
        rule.starts_with("on") && report.equalised.iter().all(|s| rule.contains(&format!("channel {} /", s.channel))),
        "{rule}"
    );
    let plain = q.path().join("plain.int8.safetensors");
    homnet_train::quantize::quantize_file(&weights, &[q.path().join("missing")], 16, 0, &[], false, &plain)
        .unwrap_err();
    let cc0 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    homnet_train::quantize::quantize_file(&weights, std::slice::from_ref(&cc0), 16, 0, &[], false, &plain).unwrap();
    let file = std::fs::read(&plain).unwrap();
    assert_eq!(
        homnet_core::format::safetensors::SafeTensors::parse(&file).unwrap().meta("channel_equalisation"),
        Some("off")
    );
    let qm = homnet_train::predict::load_model(&int8).unwrap();
    assert!(matches!(qm.engine, homnet_train::predict::Engine::MobileInt8(_)) && qm.is_int8());
    let x = homnet_core::Tensor::new(
        &[2, 2, 32, 32],
        (0..2 * 2 * 32 * 32).map(|i| ((i % 37) as f32 / 37.0) - 0.5).collect(),
    )
    .unwrap();
    let q_offsets = qm.predict(x).unwrap();
    let scale = offsets.iter().flatten().fold(1e-3f32, |m, v| m.max(v.abs()));
    for (a, b) in q_offsets.iter().flatten().zip(offsets.iter().flatten()) {
        assert!((a - b).abs() <= 0.1 * scale, "int8 {q_offsets:?} against f32 {offsets:?}");
    }
    let bytes = std::fs::read(&weights).unwrap();
    let e = homnet_core::infer::f32::F32Layers::storage_floats_for(&bytes).expect_err("the in-place loader took it");
    assert!(format!("{e}").contains("mobile architecture"), "{e}");
}

#[test]
fn resume_is_bit_for_bit_and_checkpoints_rotate() {
    let imgs = images();
    let stop = AtomicBool::new(false);
    let meta = BTreeMap::new();
    let straight_dir = tempfile::tempdir().unwrap();
    let mut straight = Trainer::new(tiny(), imgs.clone(), Some(imgs.clone()), straight_dir.path(), false).unwrap();
    let out = straight.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert_eq!(out.iteration, 6);
    assert!(out.last_loss.is_finite() && out.last_val_mace.is_some_and(|m| m.is_finite()));
    let names: Vec<String> = checkpoint::list_checkpoints(straight_dir.path())
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into())
        .collect();
    assert_eq!(names, ["checkpoint-000000004.safetensors", "checkpoint-000000006.safetensors"]);
    let log = std::fs::read_to_string(straight_dir.path().join("metrics.jsonl")).unwrap();
    assert_eq!(log.lines().count(), 6);
    assert!(log.lines().nth(2).unwrap().contains("val_mace"));
    assert!(straight_dir.path().join("config.json").exists() && out.weights.as_ref().unwrap().exists());
    // The training curve is drawn at the end.
    let png = image::open(straight_dir.path().join("training.png")).unwrap();
    assert_eq!((png.width(), png.height()), (1000, 700));

    // Half, then a new process-like trainer resuming from the checkpoint, then the rest.
    let split_dir = tempfile::tempdir().unwrap();
    let mut first = Trainer::new(
        TrainConfig { iterations: 3, ..tiny() },
        imgs.clone(),
        Some(imgs.clone()),
        split_dir.path(),
        false,
    )
    .unwrap();
    first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    drop(first);
    // As if the process had gone on past its last checkpoint and been killed: a log line of
    // iteration 4, which the resume drops (iteration 4 runs again).
    let log_path = split_dir.path().join("metrics.jsonl");
    let mut text = std::fs::read_to_string(&log_path).unwrap();
    text.push_str("{\"iteration\":4,\"loss\":1.5}\n");
    std::fs::write(&log_path, text).unwrap();
    let mut second = Trainer::new(tiny(), imgs.clone(), Some(imgs.clone()), split_dir.path(), true).unwrap();
    assert_eq!((second.iteration(), second.log_lines_dropped()), (3, 1));
    second.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert_eq!(weights_of(&straight), weights_of(&second), "n + resume + n differs from 2n");
    let losses = |t: &str| -> Vec<(u64, String)> {
        t.lines()
            .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
            .map(|v| (v["iteration"].as_u64().unwrap(), v["loss"].to_string()))
            .collect()
    };
    assert_eq!(losses(&std::fs::read_to_string(&log_path).unwrap()), losses(&log), "the resumed run's log");

    // The final weights file reads back into the same numbers.
    let file = checkpoint::read_tensors(out.weights.as_ref().unwrap(), checkpoint::WEIGHTS_FORMAT).unwrap();
    assert_eq!(file.metadata["iterations"], "6");
    assert_eq!(checkpoint::parse_config(Path::new("x"), &file.metadata["config"]).unwrap(), tiny().net);
    for (_, name, t) in straight.store().iter() {
        assert_eq!(file.tensors[name].data(), t.data(), "{name}");
    }

    // A stop request saves a checkpoint and returns.
    let stop_now = AtomicBool::new(true);
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(tiny(), imgs.clone(), None, dir.path(), false).unwrap();
    let o = t.run(&stop_now, &meta, &mut |_, _, _, _| {}).unwrap();
    assert!(o.interrupted && o.weights.is_none());
    assert_eq!(checkpoint::list_checkpoints(dir.path()).unwrap().len(), 1);

    // A different configuration refuses to resume from it.
    let e = match Trainer::new(TrainConfig { lr: 0.02, ..tiny() }, imgs, None, split_dir.path(), true) {
        Ok(_) => panic!("resumed with another configuration"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("different configuration"), "{e}");
}

#[test]
fn nan_loss_stops_naming_the_iteration_and_keeps_the_checkpoint() {
    let imgs = images();
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig {
        lr: 1e30,
        lr_step: 1_000_000,
        iterations: 50,
        checkpoint_every: 1,
        keep_checkpoints: 50,
        val_every: 0,
        ..tiny()
    };
    let mut t = Trainer::new(cfg, imgs, None, dir.path(), false).unwrap();
    let e = t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, _, _, _| {}).unwrap_err().to_string();
    assert!(e.contains("iteration") && (e.contains("NaN") || e.contains("inf") || e.contains("non-finite")), "{e}");
    let cps = checkpoint::list_checkpoints(dir.path()).unwrap();
    assert!(!cps.is_empty(), "a checkpoint before the failure");
    // The last checkpoint is whole and loadable.
    checkpoint::read_tensors(cps.last().unwrap(), checkpoint::CHECKPOINT_FORMAT).unwrap();
    println!("{e}; {} checkpoints kept", cps.len());
}

#[test]
fn bad_configurations_are_refused() {
    let imgs = images();
    let dir = tempfile::tempdir().unwrap();
    for (cfg, want) in [
        (TrainConfig { head: Head::Classification { bins: 21 }, ..tiny() }, "outputs"),
        (TrainConfig { batch: 0, ..tiny() }, "at least 1"),
        (TrainConfig { lr: -1.0, ..tiny() }, "learning rate"),
        (TrainConfig { net: NetConfig { input: 64, ..tiny().net }, ..tiny() }, "patch size"),
    ] {
        let e = match Trainer::new(cfg, imgs.clone(), None, dir.path(), false) {
            Ok(_) => panic!("accepted a bad configuration"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(want), "{e}");
    }
    // The classification head trains too.
    let cls = TrainConfig {
        head: Head::Classification { bins: 21 },
        net: NetConfig { outputs: 168, ..tiny().net },
        iterations: 2,
        val_every: 1,
        ..tiny()
    };
    let mut t = Trainer::new(cls, imgs.clone(), Some(imgs), dir.path(), false).unwrap();
    let o = t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, _, _, _| {}).unwrap();
    assert!(o.last_loss.is_finite() && o.last_val_mace.is_some());
}

/// `eval` on a model trained by the trainer: the protocol's resize and offset scaling, and the
/// identity baseline computed independently.
#[test]
fn eval_scores_a_model_with_the_papers_protocol() {
    use homnet_train::data::dataset::{read_dataset, write_dataset};
    use homnet_train::data::{augment::Augment, PairGenerator};
    use homnet_train::eval;
    let imgs = images();
    let dir = tempfile::tempdir().unwrap();
    let mut t =
        Trainer::new(TrainConfig { iterations: 2, val_every: 0, ..tiny() }, imgs, None, dir.path(), false).unwrap();
    let out = t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, _, _, _| {}).unwrap();
    // A test set at twice the training scale (64 px patches, rho 12), like paper-test vs paper-train.
    let test_preset = Preset { name: "tiny-test", width: 128, height: 112, patch: 64, rho: 12.0, pairs: 0 };
    let big = Arc::new(load_dir(&[Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0")], 128, 112).unwrap().0);
    let gen = PairGenerator::new(big, test_preset, 9, Augment::default()).unwrap();
    let path = dir.path().join("test.safetensors");
    write_dataset(&path, &gen, 70, &BTreeMap::new(), &|_| {}).unwrap();
    let ds = read_dataset(&path).unwrap();
    let mut model = homnet_train::predict::load_model(out.weights.as_ref().unwrap()).unwrap();
    assert_eq!(model.rho, 6.0);
    let net = eval::network(&mut model, &ds, 0, &|_| {}).unwrap();
    let id = eval::identity(&ds).unwrap();
    assert_eq!((net.errors.len(), net.name.as_str()), (70, "model"), "rows are named by their model file");
    let corner_mean = |i: usize, pred: &[f32; 8]| -> f64 {
        let l = ds.offsets_of(i);
        (0..4).map(|c| ((l[2 * c] - pred[2 * c]) as f64).hypot((l[2 * c + 1] - pred[2 * c + 1]) as f64)).sum::<f64>()
            / 4.0
    };
    let direct: f64 = (0..70).map(|i| corner_mean(i, &[0.0; 8])).sum::<f64>() / 70.0;
    assert!((id.mace - direct).abs() < 1e-9, "{} vs {direct}", id.mace);
    assert!(net.mace.is_finite() && net.median <= net.p90);
    // The scale, checked on a network whose answer is known: FC2's weights zeroed and its bias
    // set, so it predicts `b` pixels at its 32 px input (target scale 1, inside the clamp at
    // rho 6) whatever the pair, hence 2 b on the 64 px test pairs. A dropped or doubled x2
    // moves the score far from the one computed here.
    let b = [1.5f32, -2.0, 0.5, 2.5, -1.0, 1.0, -2.5, 0.25];
    match &mut model.engine {
        homnet_train::predict::Engine::F32(m) => {
            m.fc2.weights.fill(0.0);
            m.fc2.bias.copy_from_slice(&b);
        }
        _ => panic!("an f32 weights file of the plain network"),
    }
    let constant = eval::network(&mut model, &ds, 0, &|_| {}).unwrap();
    let scaled: [f32; 8] = std::array::from_fn(|k| 2.0 * b[k]);
    let want: f64 = (0..70).map(|i| corner_mean(i, &scaled)).sum::<f64>() / 70.0;
    assert!((constant.mace - want).abs() < 1e-4, "MACE {} but a network predicting 2b scores {want}", constant.mace);
    for wrong in [1.0f32, 4.0] {
        let off: [f32; 8] = std::array::from_fn(|k| wrong * b[k]);
        let other: f64 = (0..70).map(|i| corner_mean(i, &off)).sum::<f64>() / 70.0;
        assert!((other - want).abs() > 0.1, "the test could not tell scale {wrong} from 2 ({other} vs {want})");
    }
    // A weights file that is not one is refused with a clear error.
    let e = match homnet_train::predict::load_model(&path) {
        Ok(_) => panic!("a data set loaded as a model"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains(homnet_train::checkpoint::WEIGHTS_FORMAT), "{e}");
}

/// Adam's state (both moments and the step counter behind the bias correction) survives a
/// resume: 2n straight equals n + resume + n, and Adam really trains differently from SGD. An
/// SGD checkpoint does not resume an Adam run.
#[test]
fn adam_resumes_bit_for_bit() {
    use homnet_train::trainer::OptimizerKind;
    let imgs = images();
    let stop = AtomicBool::new(false);
    let meta = BTreeMap::new();
    let adam = || TrainConfig { optimizer: OptimizerKind::ADAM_DEFAULT, lr: 1e-3, val_every: 0, ..tiny() };
    let straight_dir = tempfile::tempdir().unwrap();
    let mut straight = Trainer::new(adam(), imgs.clone(), None, straight_dir.path(), false).unwrap();
    straight.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    let ckpt = checkpoint::list_checkpoints(straight_dir.path()).unwrap().pop().unwrap();
    let file = checkpoint::read_tensors(&ckpt, checkpoint::CHECKPOINT_FORMAT).unwrap();
    assert_eq!(file.metadata["optimizer_steps"], "6");
    assert!(file.tensors.contains_key("adam_v/fc1.weight") && !file.tensors.contains_key("velocity/fc1.weight"));

    let split_dir = tempfile::tempdir().unwrap();
    let mut first =
        Trainer::new(TrainConfig { iterations: 3, ..adam() }, imgs.clone(), None, split_dir.path(), false).unwrap();
    first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    drop(first);
    let mut second = Trainer::new(adam(), imgs.clone(), None, split_dir.path(), true).unwrap();
    second.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert_eq!(weights_of(&straight), weights_of(&second), "Adam: n + resume + n differs from 2n");

    let sgd_dir = tempfile::tempdir().unwrap();
    let mut sgd =
        Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, sgd_dir.path(), false).unwrap();
    sgd.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert_ne!(weights_of(&straight), weights_of(&sgd));
    let e = match Trainer::new(adam(), imgs, None, sgd_dir.path(), true) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("an SGD checkpoint resumed an Adam run"),
    };
    assert!(e.contains("adam_m/") || e.contains("different configuration"), "{e}");
}

/// `init_from`: a run starts from another run's weights; a different head keeps only its own
/// output layer fresh; a file for another network is refused.
#[test]
fn init_from_copies_matching_tensors() {
    let imgs = images();
    let stop = AtomicBool::new(false);
    let meta = BTreeMap::new();
    let first_dir = tempfile::tempdir().unwrap();
    let mut first =
        Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, first_dir.path(), false).unwrap();
    let out = first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    let weights = out.weights.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = TrainConfig { init_from: Some(weights.clone()), val_every: 0, ..tiny() };
    let mut second = Trainer::new(cfg, imgs.clone(), None, dir.path(), false).unwrap();
    assert_eq!(weights_of(&first), weights_of(&second), "every tensor copied");
    // A resume (no --init-from: the weights come from the checkpoint) keeps where the run began
    // in config.json.
    let stop_now = AtomicBool::new(true);
    second.run(&stop_now, &meta, &mut |_, _, _, _| {}).unwrap();
    let start = |d: &Path| -> serde_json::Value {
        serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(d.join("config.json")).unwrap()).unwrap()
            ["init_from"]
            .clone()
    };
    let began = start(dir.path());
    assert!(began.as_str().is_some_and(|s| s.contains("crc32")), "{began}");
    drop(Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, dir.path(), true).unwrap());
    assert_eq!(start(dir.path()), began);
    let cls = TrainConfig {
        net: NetConfig { outputs: 8 * 21, ..tiny().net },
        head: Head::Classification { bins: 21 },
        init_from: Some(weights.clone()),
        val_every: 0,
        ..tiny()
    };
    let third = Trainer::new(cls, imgs.clone(), None, tempfile::tempdir().unwrap().path(), false).unwrap();
    let (a, c) = (weights_of(&first), weights_of(&third));
    for (x, y) in a.iter().zip(&c) {
        assert_eq!(x.0, y.0);
        if x.0.starts_with("fc2") {
            assert_ne!(x.1, y.1, "{} should stay fresh", x.0);
        } else {
            assert_eq!(x.1, y.1, "{} should be copied", x.0);
        }
    }
    let other = TrainConfig {
        net: NetConfig { convs: Widths::of(&[3, 8]), ..tiny().net },
        init_from: Some(weights),
        val_every: 0,
        ..tiny()
    };
    let r = Trainer::new(other, imgs, None, tempfile::tempdir().unwrap().path(), false);
    assert!(r.is_err_and(|e| e.to_string().contains("cannot initialise 'conv1.weight'")));
}

/// The forward pass in eval mode on a fixed input.
fn eval_outputs(t: &Trainer, x: &homnet_core::Tensor) -> Vec<f32> {
    let mut tape = homnet_core::autodiff::Tape::new(t.store());
    let xv = tape.input(x.clone()).unwrap();
    let mut net = t.net().clone();
    let out = net.forward(&mut tape, xv, false, &homnet_core::rng::Rng::new(0)).unwrap();
    tape.value(out).unwrap().data().to_vec()
}

/// `init_from` into a wider network (`--convs`, `--fc`): the wider network computes what the
/// file's computes (old units see zeros from the new ones), its new units are not all alike, and
/// it trains; a narrower network is refused naming the first tensor that does not fit.
#[test]
fn init_from_a_narrower_network_keeps_its_outputs() {
    let imgs = images();
    let stop = AtomicBool::new(false);
    let meta = BTreeMap::new();
    let first_dir = tempfile::tempdir().unwrap();
    let mut first =
        Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, first_dir.path(), false).unwrap();
    let weights = first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap().weights.unwrap();
    let wide_net = NetConfig { convs: Widths::of(&[6, 12]), fc: 40, ..tiny().net };
    let wide = || TrainConfig { net: wide_net, init_from: Some(weights.clone()), val_every: 0, ..tiny() };
    let dir = tempfile::tempdir().unwrap();
    let mut second = Trainer::new(wide(), imgs.clone(), None, dir.path(), false).unwrap();
    let mut rng = homnet_core::rng::Rng::new(3);
    let x =
        homnet_core::Tensor::new(&[3, 2, 32, 32], (0..3 * 2 * 32 * 32).map(|_| rng.uniform() * 2.0 - 1.0).collect())
            .unwrap();
    let (a, b) = (eval_outputs(&first, &x), eval_outputs(&second, &x));
    assert_eq!(a.len(), b.len());
    for (p, q) in a.iter().zip(&b) {
        assert!((p - q).abs() <= 1e-5 * (1.0 + p.abs()), "wider network: {p} against {q}");
    }
    // The new FC1 rows are fresh (not zero, not copies of each other); FC2's new columns start at 0.
    let get = |t: &Trainer, name: &str| t.store().iter().find(|(_, n, _)| *n == name).unwrap().2.clone();
    let fc1 = get(&second, "fc1.weight");
    let row = |r: usize| &fc1.data()[r * fc1.shape()[1]..(r + 1) * fc1.shape()[1]];
    assert!(row(20).iter().any(|&v| v != 0.0) && row(20) != row(21));
    let fc2 = get(&second, "fc2.weight");
    assert!(fc2.data().chunks(40).all(|r| r[16..].iter().all(|&v| v == 0.0)));
    // It trains, and the new units move.
    second.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    let fc2 = get(&second, "fc2.weight");
    assert!(fc2.data().chunks(40).any(|r| r[16..].iter().any(|&v| v != 0.0)), "the new units never learnt");
    let narrow =
        TrainConfig { net: NetConfig { fc: 8, ..tiny().net }, init_from: Some(weights), val_every: 0, ..tiny() };
    let r = Trainer::new(narrow, imgs, None, tempfile::tempdir().unwrap().path(), false);
    assert!(r.is_err_and(|e| e.to_string().contains("cannot initialise 'fc1.weight'")));
}

/// A later cascade stage: trained after an earlier stage's file (its errors measured at start,
/// recorded with the file's checksum), resumable bit for bit, and scored as a cascade; a stage
/// for another network is refused, naming the stage.
#[test]
fn a_later_stage_trains_on_residual_pairs_and_cascades_refuse_mismatched_stages() {
    use homnet_train::predict::cascade::Cascade;
    let imgs = images();
    let stop = AtomicBool::new(false);
    let meta = BTreeMap::new();
    let first_dir = tempfile::tempdir().unwrap();
    let mut first =
        Trainer::new(TrainConfig { val_every: 0, ..tiny() }, imgs.clone(), None, first_dir.path(), false).unwrap();
    let stage1 = first.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap().weights.unwrap();
    let later = || TrainConfig {
        stage_of: vec![stage1.clone()],
        residual_pairs: 40,
        init_from: Some(stage1.clone()),
        val_every: 0,
        ..tiny()
    };
    // --clip-residuals: the same pairs, each label clamped to [-rho, rho] (this stage 1 is barely
    // trained, so some residuals are beyond it); recorded in the config; refused for a stage 1.
    {
        use homnet_train::data::{stage_errors, PairGenerator};
        let cfg = tiny();
        let r = Arc::new(
            stage_errors::residuals_after(std::slice::from_ref(&stage1), imgs.clone(), cfg.data, 5, 40).unwrap(),
        );
        let gen =
            || PairGenerator::new(imgs.clone(), cfg.data, 3, Default::default()).unwrap().with_residuals(r.clone());
        let (plain, clipped) = (gen().batch(0, 24).unwrap(), gen().with_clipped_residuals(true).batch(0, 24).unwrap());
        let rho = cfg.data.rho;
        assert!(plain.iter().flat_map(|p| p.offsets).any(|v| v.abs() > rho), "no residual beyond rho: nothing to clip");
        for (p, c) in plain.iter().zip(&clipped) {
            assert_eq!(p.a, c.a);
            assert_eq!(p.offsets.map(|v| v.clamp(-rho, rho)), c.offsets);
        }
        let clip_dir = tempfile::tempdir().unwrap();
        let t =
            Trainer::new(TrainConfig { clip_residuals: true, ..later() }, imgs.clone(), None, clip_dir.path(), false);
        drop(t.unwrap());
        let config = std::fs::read_to_string(clip_dir.path().join("config.json")).unwrap();
        assert!(config.contains("\"clip_residuals\":true"), "{config}");
        let e =
            Trainer::new(TrainConfig { clip_residuals: true, ..tiny() }, imgs.clone(), None, clip_dir.path(), false);
        assert!(e.is_err_and(|e| e.to_string().contains("--stage-of")));
    }
    let dir = tempfile::tempdir().unwrap();
    let mut straight = Trainer::new(later(), imgs.clone(), None, dir.path(), false).unwrap();
    let out = straight.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    let config = std::fs::read_to_string(dir.path().join("config.json")).unwrap();
    assert!(config.contains("\"stage_of\":\"model.safetensors (crc32:"), "{config}");
    assert!(!config.contains(&*first_dir.path().to_string_lossy()), "an absolute path in {config}");
    // Resume: 3 + 3 iterations equal 6 straight (the residuals are measured again, identically).
    let split = tempfile::tempdir().unwrap();
    let mut a =
        Trainer::new(TrainConfig { iterations: 3, ..later() }, imgs.clone(), None, split.path(), false).unwrap();
    a.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    drop(a);
    let mut b = Trainer::new(later(), imgs.clone(), None, split.path(), true).unwrap();
    b.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap();
    assert_eq!(weights_of(&straight), weights_of(&b), "a later stage: n + resume + n differs from 2n");
    // The two files load as a cascade.
    let stage2 = out.weights.unwrap();
    let c = Cascade::load(&[stage1.clone(), stage2.clone()]).unwrap();
    assert_eq!((c.stages.len(), c.name().as_str()), (2, "model+model"));
    // A stage of another network is refused, naming it.
    let other_dir = tempfile::tempdir().unwrap();
    let other = TrainConfig { net: NetConfig { convs: Widths::of(&[5, 7]), ..tiny().net }, val_every: 0, ..tiny() };
    let mut o = Trainer::new(other, imgs, None, other_dir.path(), false).unwrap();
    let other_w = o.run(&stop, &meta, &mut |_, _, _, _| {}).unwrap().weights.unwrap();
    let e = match Cascade::load(&[stage1, other_w]) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a cascade of two different networks loaded"),
    };
    assert!(e.contains("cascade stage 2") && e.contains("differs from stage 1"), "{e}");
}

/// homnet's weights and checkpoints are plain safetensors: the reference reader (the
/// `safetensors` crate, as PyTorch users load them) reads every tensor and the metadata.
#[test]
fn the_reference_safetensors_reader_reads_homnets_files() {
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(TrainConfig { val_every: 0, ..tiny() }, images(), None, dir.path(), false).unwrap();
    let out = t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, _, _, _| {}).unwrap();
    for path in [out.weights.unwrap(), homnet_train::checkpoint::list_checkpoints(dir.path()).unwrap().pop().unwrap()] {
        let bytes = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let (_, md) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let ours =
            homnet_train::checkpoint::read_tensors(&path, md.metadata().as_ref().unwrap()["format"].as_str()).unwrap();
        assert_eq!(st.len(), ours.tensors.len(), "{}", path.display());
        for (name, view) in st.tensors() {
            let t = &ours.tensors[&name];
            assert_eq!(view.shape(), t.shape(), "{name}");
            let data: Vec<f32> =
                view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
            assert_eq!(data, t.data(), "{name}");
        }
    }
}

/// Distillation (`--teacher`): the regression target is (1 - w) label + w teacher's offsets.
/// Checked through the first step's loss, which for one forward pass is quadratic in w:
/// f(w) = mean((out - L - w (T - L))^2), so f(0) - 2 f(1/2) + f(1) = mean((T - L)^2) / 2, with
/// T the teacher's offsets on the first batch computed here independently. The teacher is
/// recorded by name and checksum; a weight outside (0, 1] and a teacher of another input
/// size are refused.
#[test]
fn distillation_mixes_the_teacher_into_the_target_and_is_recorded() {
    use homnet_train::data::PairGenerator;
    use homnet_train::predict::cascade::Cascade;
    let imgs = images();
    let teacher_dir = tempfile::tempdir().unwrap();
    let teacher = tiny_weights(&imgs, teacher_dir.path());
    let first_loss = |w: Option<f32>| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = match w {
            Some(w) => {
                TrainConfig { teacher: vec![teacher.clone()], distill_weight: w, val_every: 0, seed: 4, ..tiny() }
            }
            None => TrainConfig { val_every: 0, seed: 4, ..tiny() },
        };
        let mut tr = Trainer::new(cfg, imgs.clone(), None, dir.path(), false).unwrap();
        let loss = tr.step().unwrap() as f64;
        (loss, std::fs::read_to_string(dir.path().join("config.json")).unwrap())
    };
    let ((f0, plain), (f_half, _), (f1, config)) = (first_loss(None), first_loss(Some(0.5)), first_loss(Some(1.0)));
    // The teacher's offsets on the first batch, against its labels.
    let cfg = TrainConfig { seed: 4, ..tiny() };
    let pairs =
        PairGenerator::new(imgs.clone(), cfg.data, cfg.seed, cfg.augment.clone()).unwrap().batch(0, cfg.batch).unwrap();
    let c = Cascade::load(std::slice::from_ref(&teacher)).unwrap();
    let (a, b): (Vec<f32>, Vec<f32>) =
        (pairs.iter().flat_map(|p| p.a.clone()).collect(), pairs.iter().flat_map(|p| p.b.clone()).collect());
    let pred = c.predict(&a, &b, pairs.len(), &c.passes(0)).unwrap();
    let gap: f64 = pred
        .iter()
        .zip(&pairs)
        .flat_map(|(t, p)| (0..8).map(move |k| ((t[k] - p.offsets[k]) as f64 / cfg.target_scale as f64).powi(2)))
        .sum::<f64>()
        / (8 * pairs.len()) as f64;
    assert!(gap > 0.1, "the teacher agrees with the labels ({gap}): nothing to tell apart");
    let second = f0 - 2.0 * f_half + f1;
    assert!(
        (second - gap / 2.0).abs() <= 1e-3 * (1.0 + gap),
        "f(0) {f0}, f(1/2) {f_half}, f(1) {f1}: {second} against {}",
        gap / 2.0
    );
    assert!(
        config.contains("\"teacher\":\"model.safetensors (crc32:") && config.contains("\"distill_weight\":1.0"),
        "{config}"
    );
    assert!(!config.contains(&*teacher_dir.path().to_string_lossy()), "an absolute path in {config}");
    assert!(!plain.contains("teacher"), "{plain}");
    // Refused: a weight outside (0, 1]; a teacher of another input size.
    for w in [0.0, 1.5, f32::NAN] {
        let cfg = TrainConfig { teacher: vec![teacher.clone()], distill_weight: w, ..tiny() };
        assert!(cfg.validate().is_err_and(|e| e.to_string().contains("--distill-weight")), "weight {w}");
    }
    let other = TrainConfig {
        net: NetConfig { input: 64, ..tiny().net },
        data: Preset { width: 96, height: 80, patch: 64, ..tiny().data },
        teacher: vec![teacher.clone()],
        ..tiny()
    };
    let e = Trainer::new(other, images_at(96, 80), None, tempfile::tempdir().unwrap().path(), false);
    assert!(e.is_err_and(|e| e.to_string().contains("takes 32 px inputs, the training pairs are 64 px")));
}
