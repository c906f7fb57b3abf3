//! The `homnet` program end to end: `generate` writes a readable data set from the bundled
//! images; bad arguments fail with a clear message and a non-zero exit.

use std::path::Path;
use std::process::Command;

fn homnet() -> Command {
    Command::new(env!("CARGO_BIN_EXE_homnet"))
}

fn bundled() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0").display().to_string()
}

#[test]
fn generate_writes_a_data_set_that_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("train.safetensors");
    let run = homnet()
        .args(["generate", "--images", &bundled(), "--preset", "paper-train", "--pairs", "40", "--seed", "3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("8 images loaded") && stderr.contains("wrote 40 pairs"), "{stderr}");
    let ds = homnet_train::data::dataset::read_dataset(&out).unwrap();
    assert_eq!((ds.pairs, ds.patch), (40, 128));
    assert_eq!(ds.metadata["sources"], "8");
    assert_eq!(ds.metadata["seed"], "3");
    assert_eq!(ds.metadata["source_hash"].len(), 16);
    // The same command gives the same bytes.
    let again = dir.path().join("again.safetensors");
    let run = homnet()
        .args(["generate", "--images", &bundled(), "--preset", "paper-train", "--pairs", "40", "--seed", "3", "--out"])
        .arg(&again)
        .output()
        .unwrap();
    assert!(run.status.success());
    assert_eq!(std::fs::read(&out).unwrap(), std::fs::read(&again).unwrap());
}

#[test]
fn bad_arguments_fail_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.safetensors");
    let cases: [(&[&str], &str); 4] = [
        (&["generate", "--images", "/nonexistent/dir", "--preset", "paper-test", "--out"], "/nonexistent/dir"),
        (&["generate", "--images", &bundled(), "--preset", "paper-tset", "--out"], "unknown preset"),
        (&["generate", "--images", &bundled(), "--preset", "paper-train", "--out"], "give --pairs"),
        (&["generate", "--images", &bundled(), "--pairs", "0", "--preset", "paper-test", "--out"], "number of pairs"),
    ];
    for (args, want) in cases {
        let run = homnet().args(args).arg(&out).output().unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(want), "{args:?}: {stderr}");
        assert!(!out.exists(), "{args:?} left a file behind");
    }
}

/// A test set of `pairs` pairs with the paper's test protocol from the bundled images, in `dir`.
fn paper_test_set(dir: &Path, pairs: usize) -> std::path::PathBuf {
    let test = dir.join("test.safetensors");
    let run = homnet()
        .args(["generate", "--images", &bundled(), "--preset", "paper-test", "--pairs", &pairs.to_string(), "--out"])
        .arg(&test)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    test
}

/// `eval` with the baselines only: the JSON contract, the bar chart, and ORB + RANSAC far better
/// than the identity on the paper's test protocol.
#[test]
fn eval_scores_the_baselines_and_draws_the_chart() {
    let dir = tempfile::tempdir().unwrap();
    let test = paper_test_set(dir.path(), 24);
    let (json, png) = (dir.path().join("eval.json"), dir.path().join("eval.png"));
    let run = homnet()
        .args(["eval", "--baselines", "identity,orb", "--test"])
        .arg(&test)
        .arg("--json")
        .arg(&json)
        .arg("--plot")
        .arg(&png)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("identity") && stdout.contains("orb"), "{stdout}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["pairs"], 24);
    let methods = v["methods"].as_array().unwrap();
    let mace = |name: &str| methods.iter().find(|m| m["name"] == name).unwrap()["mace"].as_f64().unwrap();
    for m in methods {
        for key in ["name", "mace", "median", "p90", "ms_per_pair"] {
            assert!(!m[key].is_null(), "{key} missing in {m}");
        }
    }
    let (id, orb) = (mace("identity"), mace("orb"));
    assert!(id > 30.0 && id < 70.0, "identity {id}");
    assert!(orb < 0.6 * id, "ORB + RANSAC {orb} px vs identity {id} px");
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");
    let run = homnet().args(["eval", "--baselines", "sift", "--test"]).arg(&test).output().unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("unknown baseline 'sift'"));
}

/// Trains a 2-iteration compact model (tiny batch) into `dir` and returns its weights path.
fn quick_model(dir: &Path, head: &str) -> std::path::PathBuf {
    let out = dir.join(format!("run-{head}"));
    let run = homnet()
        .args(["train", "--preset", "compact", "--head", head, "--iterations", "2", "--batch", "2", "--val-every", "0"])
        .args(["--images", &bundled(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    out.join("model.safetensors")
}

/// `estimate` end to end: the matrix and offsets (text and JSON), the visualisation, a ground
/// truth file, and clear errors for images of different sizes and malformed ground truth.
#[test]
fn estimate_reports_h_offsets_and_draws_the_pair() {
    let dir = tempfile::tempdir().unwrap();
    let a = Path::new(&bundled()).join("camera.png");
    // B: A shifted, written as a PNG of the same size.
    let img = image::open(&a).unwrap().to_luma8();
    let (w, h) = img.dimensions();
    let shifted = image::GrayImage::from_fn(w, h, |x, y| *img.get_pixel(x.saturating_sub(6), y.saturating_sub(4)));
    let b = dir.path().join("b.png");
    shifted.save(&b).unwrap();
    let gt = dir.path().join("H1to2p");
    std::fs::write(&gt, "1 0 6\n0 1 4\n0 0 1\n").unwrap();
    for head in ["regression", "classification"] {
        let model = quick_model(dir.path(), head);
        let viz = dir.path().join(format!("viz-{head}.png"));
        let run = homnet()
            .args(["estimate", "--json", "--model"])
            .arg(&model)
            .arg(&a)
            .arg(&b)
            .arg("--gt")
            .arg(&gt)
            .arg("--viz")
            .arg(&viz)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
        assert_eq!(v["h"].as_array().unwrap().len(), 9);
        assert!((v["h"][8].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(v["offsets"].as_array().unwrap().len(), 8);
        assert!(v["gt_corner_error"].as_f64().unwrap().is_finite());
        assert_eq!(v["confidence"].is_array(), head == "classification", "{v}");
        let png = image::open(&viz).unwrap();
        assert_eq!(png.width(), 2 * w + 12);
        assert!(png.height() > h || head == "regression", "heat maps below the pair for classification");
        // Text output names the matrix and the corners.
        let run = homnet().args(["estimate", "--refine", "2", "--model"]).arg(&model).arg(&a).arg(&b).output().unwrap();
        let text = String::from_utf8_lossy(&run.stdout);
        assert!(run.status.success() && text.contains("H (A -> B") && text.contains("bottom-left"), "{text}");
        let run =
            homnet().args(["estimate", "--symmetries", "8", "--model"]).arg(&model).arg(&a).arg(&b).output().unwrap();
        let text = String::from_utf8_lossy(&run.stdout);
        assert!(run.status.success() && text.contains("H (A -> B"), "{text}");
    }
    let model = dir.path().join("run-regression/model.safetensors");
    let other = Path::new(&bundled()).join("chelsea.png");
    let bad_gt = dir.path().join("bad.txt");
    std::fs::write(&bad_gt, "1 0 0\n0 1 0\n").unwrap();
    let cases: Vec<(Vec<std::ffi::OsString>, &str)> = vec![
        (vec![a.clone().into(), other.clone().into()], "same size"),
        (vec![a.clone().into(), b.clone().into(), "--gt".into(), bad_gt.clone().into()], "expected 9 numbers"),
        (vec![a.clone().into(), b.clone().into(), "--fit".into(), "stretch".into()], "unknown --fit"),
        (vec![a.clone().into(), dir.path().join("missing.png").into()], "missing.png"),
        (vec![a.clone().into(), b.clone().into(), "--symmetries".into(), "6".into()], "1, 2, 4, 8 or 16"),
    ];
    for (args, want) in cases {
        let run = homnet().args(["estimate", "--model"]).arg(&model).args(&args).output().unwrap();
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && stderr.contains(want), "{args:?}: {stderr}");
    }
    let run = homnet()
        .args(["estimate", "--allow-different-sizes", "--model"])
        .arg(&model)
        .arg(&a)
        .arg(&other)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
}

/// `demo` with a given model: the table on stdout, and report.md, the chart and the pictures in
/// --out; the temporary test set is removed.
#[test]
fn demo_writes_its_report() {
    let dir = tempfile::tempdir().unwrap();
    let model = quick_model(dir.path(), "regression");
    let out = dir.path().join("demo");
    let run = homnet().args(["demo", "--pairs", "12", "--model"]).arg(&model).arg("--out").arg(&out).output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    // Rows are named by their model file ("model.safetensors" -> "model").
    for name in ["model ", "orb", "identity"] {
        assert!(stdout.contains(name), "{stdout}");
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(report.contains("| orb |") && report.contains("12 test pairs"), "{report}");
    // The pictures name what drew the green outline (the cascade when one is given).
    assert!(report.contains("by `model` (green)"), "{report}");
    for f in ["mace.png", "pair-1.png", "pair-4.png", "real-pair.png"] {
        assert!(out.join(f).exists(), "{f}");
    }
    assert!(report.contains("## Real pairs: the default estimator") && report.contains("| **mean** |"), "{report}");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 7, "only the report, the chart and 5 pictures");
    let run = homnet().args(["demo", "--model"]).arg(dir.path().join("nope.safetensors")).output().unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("nope.safetensors"));
}

/// `eval --symmetries`: the bundled int8 model averaged over the 8 symmetries of the square
/// gets its own row, close to the single pass on a small set (on 500 pairs it is 6.6% better
/// with 16), and a count the group does not offer is refused naming the flag.
#[test]
fn eval_symmetries_adds_an_averaged_row() {
    let dir = tempfile::tempdir().unwrap();
    let test = paper_test_set(dir.path(), 32);
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/compact-regression.int8.safetensors");
    let json = dir.path().join("eval.json");
    let run = homnet()
        .args(["eval", "--symmetries", "8", "--baselines", "identity", "--model"])
        .arg(&model)
        .arg("--test")
        .arg(&test)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let methods = v["methods"].as_array().unwrap();
    let mace = |name: &str| methods.iter().find(|m| m["name"] == name).unwrap()["mace"].as_f64().unwrap();
    let (one, sym, id) = (mace("compact-regression.int8"), mace("compact-regression.int8+sym8"), mace("identity"));
    assert!(sym < 0.5 * id && sym < 1.1 * one, "averaged {sym} px, one pass {one}, identity {id}");
    let run =
        homnet().args(["eval", "--symmetries", "3", "--baselines", "identity", "--test"]).arg(&test).output().unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("--symmetries") && err.contains("1, 2, 4, 8 or 16"), "{err}");
}

/// `eval` reads a training checkpoint as the model it holds (the optimiser's state ignored): a
/// run's last checkpoint scores exactly what its final weights file scores; a checkpoint whose
/// `train_config` is damaged is refused naming the file (the checksum catches it first).
#[test]
fn eval_reads_a_checkpoint_as_its_model() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let run = homnet()
        .args(["train", "--preset", "compact", "--iterations", "2", "--batch", "2", "--val-every", "0"])
        .args(["--checkpoint-every", "2", "--images", &bundled(), "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let test = paper_test_set(dir.path(), 8);
    let ckpt = out.join("checkpoint-000000002.safetensors");
    let mut scores = Vec::new();
    for model in [out.join("model.safetensors"), ckpt.clone()] {
        let json = dir.path().join("eval.json");
        let run =
            homnet().args(["eval", "--model"]).arg(&model).arg("--test").arg(&test).arg("--json").arg(&json).output();
        let run = run.unwrap();
        assert!(run.status.success(), "{}: {}", model.display(), String::from_utf8_lossy(&run.stderr));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        scores.push(v["methods"][0]["mace"].as_f64().unwrap());
    }
    assert_eq!(scores[0], scores[1], "weights file against checkpoint");
    let mut bytes = std::fs::read(&ckpt).unwrap();
    let at = bytes.windows(4).position(|w| w == b"kind").expect("the head in train_config");
    bytes[at + 1] = b'y';
    let bad = dir.path().join("bad.safetensors");
    std::fs::write(&bad, &bytes).unwrap();
    let run = homnet().args(["eval", "--model"]).arg(&bad).arg("--test").arg(&test).output().unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("bad.safetensors"), "{err}");
}

/// The cosine schedule and the symmetry augmentation: a run with both writes them into its
/// config, follows the warm-up in its metrics, resumes under the same flags (a longer
/// --iterations keeps the curve) and refuses a resume without them; --warmup without --cosine
/// is refused naming the flags.
#[test]
fn cosine_schedule_and_symmetry_augmentation_run_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let train = |iterations: &str, extra: &[&str]| {
        homnet()
            .args(["train", "--preset", "compact", "--batch", "2", "--val-every", "0", "--checkpoint-every", "2"])
            .args(["--optimizer", "adam", "--lr", "1e-3", "--images", &bundled(), "--iterations", iterations])
            .args(extra)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let flags = ["--cosine", "10", "--warmup", "2", "--lr-floor", "0.1", "--symmetry-augment"];
    let run = train("2", &flags);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let config: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["schedule"]["kind"], "cosine");
    assert_eq!(config["schedule"]["length"], 10);
    assert_eq!(config["symmetry_augment"], true);
    let mut with_resume: Vec<&str> = flags.to_vec();
    with_resume.push("--resume");
    let run = train("4", &with_resume);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let lrs: Vec<f64> = std::fs::read_to_string(out.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()?["lr"].as_f64())
        .collect();
    assert_eq!(lrs.len(), 4, "{lrs:?}");
    // Warm-up 5e-4, 1e-3, then the cosine from its peak (1e-3 again) down.
    assert!((lrs[0] - 5e-4).abs() < 1e-9 && (lrs[1] - 1e-3).abs() < 1e-9, "{lrs:?}");
    assert!((lrs[2] - 1e-3).abs() < 1e-9 && lrs[3] < lrs[2] && lrs[3] > 1e-4, "{lrs:?}");
    let run = train("6", &["--resume"]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("different configuration"), "{err}");
    let run = homnet()
        .args(["train", "--preset", "compact", "--iterations", "1", "--warmup", "5", "--images", &bundled(), "--out"])
        .arg(dir.path().join("other"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("--cosine"), "{err}");
}

/// `homnet bench engine` explains its figures: the machine line first, each conv's kernels, and
/// per layer which backward ran where (a ReLU fused into its batch norm's backward says so on
/// both lines; with `HOMNET_NO_FUSION=1` neither does, and the batch norm has its own time).
#[test]
fn bench_engine_names_the_machine_the_kernels_and_the_fused_backwards() {
    let lines = |no_fusion: bool| -> Vec<serde_json::Value> {
        let mut cmd = homnet();
        cmd.args(["bench", "engine", "--preset", "compact", "--batch", "2", "--reps", "1", "--threads", "1"]);
        if no_fusion {
            cmd.env("HOMNET_NO_FUSION", "1");
        }
        let run = cmd.output().unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        String::from_utf8(run.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
    };
    let layer = |v: &[serde_json::Value], name: &str| -> serde_json::Value {
        v.iter().find(|l| l["bench"] == "layer" && l["layer"] == name).unwrap_or_else(|| panic!("no {name}")).clone()
    };
    let fused = lines(false);
    assert_eq!(fused[0]["bench"], "machine");
    let kernels = fused.iter().find(|l| l["bench"] == "train_kernels").unwrap();
    assert_eq!(kernels["conv_forward"].as_array().unwrap().len(), 8);
    for i in 1..=8 {
        let (bn, relu) = (layer(&fused, &format!("bn{i}")), layer(&fused, &format!("relu{i}")));
        assert_eq!(relu["bwd_includes"], format!("bn{i}"), "{relu}");
        assert_eq!(bn["bwd_in"], format!("relu{i}"), "{bn}");
        assert_eq!(bn["bwd_ms"], 0.0, "{bn}");
    }
    let apart = lines(true);
    for i in 1..=8 {
        let (bn, relu) = (layer(&apart, &format!("bn{i}")), layer(&apart, &format!("relu{i}")));
        assert!(relu.get("bwd_includes").is_none() && bn.get("bwd_in").is_none(), "{bn} {relu}");
    }
    assert!(layer(&apart, "bn1")["bwd_ms"].as_f64().unwrap() > 0.0);
}

/// `estimate A B` without a model runs the default real-pair estimator: on a photograph and a
/// moved, darkened copy (truth known) it reports the route, a trusted verdict and a corner
/// error under a pixel; `align` writes the three pictures and the JSON; `eval-pairs` scores the
/// default estimator's rows on a tone-only scene.
#[test]
fn the_default_estimator_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let a_path = root.join("data/cc0/chelsea.png");
    let a = homnet_train::data::load_image(&a_path).unwrap();
    let (b, truth) = homnet_train::data::moved_pairs::moved_copy(&a, 3).unwrap();
    let b_path = dir.path().join("b.png");
    image::GrayImage::from_raw(b.width as u32, b.height as u32, b.to_u8()).unwrap().save(&b_path).unwrap();
    let gt = dir.path().join("H");
    let t = truth.0;
    std::fs::write(
        &gt,
        format!("{} {} {}\n{} {} {}\n{} {} {}\n", t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8]),
    )
    .unwrap();
    let run = homnet()
        .current_dir(&root)
        .arg("estimate")
        .arg(&a_path)
        .arg(&b_path)
        .arg("--json")
        .arg("--gt")
        .arg(&gt)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    assert_eq!(v["method"], "homnet");
    assert!(v["trusted"].as_bool().unwrap(), "{v}");
    assert!(v["gt_corner_error"].as_f64().unwrap() < 1.0, "{v}");
    assert!(v["route"].as_str().unwrap().starts_with("features"), "{v}");
    let out = dir.path().join("aligned");
    let run =
        homnet().current_dir(&root).arg("align").arg(&a_path).arg(&b_path).arg("--out").arg(&out).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    for f in ["warped.png", "overlay.png", "mosaic.png", "estimate.json"] {
        assert!(out.join(f).exists(), "{f}");
    }
    // A tone-only scene: the default estimator's rows and the identity, in the JSON.
    let scenes = dir.path().join("tone");
    let run = homnet().arg("tone-pairs").arg("--images").arg(&a_path).arg("--out").arg(&scenes).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let json = dir.path().join("pairs.json");
    let run = homnet()
        .current_dir(&root)
        .arg("eval-pairs")
        .arg("--dir")
        .arg(&scenes)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let names: Vec<&str> = v["methods"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["homnet", "features", "features+refine", "identity"]);
    let homnet_row = &v["methods"][0];
    assert_eq!(homnet_row["per_pair"].as_array().unwrap().len(), 8);
    assert!(homnet_row["correct_1px"].as_f64().unwrap() >= 0.875, "{homnet_row}");
    // A moved scene (exact truth, six changes): the detectors' rows on request, each pair read.
    let moved = dir.path().join("moved");
    let run = homnet().arg("moved-pairs").arg("--images").arg(&a_path).arg("--out").arg(&moved).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let run = homnet()
        .current_dir(&root)
        .args(["eval-pairs", "--baselines", "detectors", "--dir"])
        .arg(&moved)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let names: Vec<&str> = v["methods"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["homnet", "features", "features+refine", "identity", "orb-real", "dog-real"]);
    let homnet_row = &v["methods"][0];
    assert_eq!(homnet_row["per_pair"].as_array().unwrap().len(), 6);
    assert!(homnet_row["correct_3px"].as_f64().unwrap() >= 0.8, "{homnet_row}");
    assert_eq!(v["methods"][3]["correct_5px"].as_f64().unwrap(), 0.0, "every copy moved");
    // A missing image is an error naming it.
    let run =
        homnet().current_dir(&root).arg("estimate").arg(&a_path).arg(dir.path().join("nope.png")).output().unwrap();
    assert!(!run.status.success() && String::from_utf8_lossy(&run.stderr).contains("nope.png"));
}

/// `homnet bench pairs` times what users call on real pairs: a line per method and round (the
/// order rotating), a summary per method, every line naming the CPU; the batched cascade gives
/// the batch-1 cascade's answers (the same corner error); an unknown method is refused by name.
#[test]
fn bench_pairs_times_each_method_on_every_pair_and_the_batched_cascade_agrees() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let moved = dir.path().join("moved");
    let run = homnet()
        .arg("moved-pairs")
        .arg("--images")
        .arg(root.join("data/cc0/chelsea.png"))
        .arg("--out")
        .arg(&moved)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let run = homnet()
        .current_dir(&root)
        .args(["bench", "pairs", "--rounds", "2", "--batch", "4", "--threads", "1"])
        .args(["--methods", "cascade-int8,cascade-int8-batched,orb", "--dir"])
        .arg(&moved)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let lines: Vec<serde_json::Value> =
        String::from_utf8(run.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines[0]["bench"], "machine");
    assert!(lines.iter().all(|l| l["cpu_id"].as_str().is_some_and(|s| !s.is_empty())));
    let input = lines.iter().find(|l| l["bench"] == "pairs_input").unwrap();
    assert_eq!(input["pairs"], 6);
    let rounds: Vec<&serde_json::Value> = lines.iter().filter(|l| l["bench"] == "pairs").collect();
    let order: Vec<&str> = rounds.iter().map(|l| l["method"].as_str().unwrap()).collect();
    assert_eq!(
        order,
        ["cascade-int8", "cascade-int8-batched", "orb", "cascade-int8-batched", "orb", "cascade-int8"],
        "the order rotates by round"
    );
    for l in &rounds {
        assert_eq!(l["pairs"], 6);
        assert!(l["ms_per_pair"].as_f64().unwrap() > 0.0, "{l}");
        assert!(l["corner_error_px"].as_f64().unwrap().is_finite(), "{l}");
    }
    let err = |m: &str| {
        lines.iter().find(|l| l["bench"] == "pairs_summary" && l["method"] == m).unwrap()["corner_error_px"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(err("cascade-int8"), err("cascade-int8-batched"));
    assert_eq!(rounds.iter().find(|l| l["method"] == "cascade-int8-batched").unwrap()["batch"], 4);
    let run = homnet().args(["bench", "pairs", "--methods", "sift", "--dir"]).arg(&moved).output().unwrap();
    let e = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && e.contains("\"sift\"") && e.contains("cascade-int8-batched"), "{e}");
}

/// `HOMNET_NO_AVX512=1` runs an AVX-512 CPU as an AVX2-only one: the machine line says so and
/// no mobile layer names a VNNI kernel (the figures of `bench infer --presets mobile` are then
/// those of the AVX2 kernels).
#[test]
fn no_avx512_switch_leaves_the_avx2_kernels() {
    let run = homnet()
        .args(["bench", "infer", "--presets", "mobile", "--reps", "1", "--threads", "1"])
        .env("HOMNET_NO_AVX512", "1")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let lines: Vec<serde_json::Value> =
        String::from_utf8(run.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let k = &lines[0]["homnet_kernels"];
    assert_eq!((k["avx512"].as_bool(), k["int8_vnni"].as_bool()), (Some(false), Some(false)), "{k}");
    let mobile = lines.iter().find(|l| l["bench"] == "mobile_kernels").unwrap();
    let text = mobile["int8"].to_string();
    assert!(!text.contains("vnni"), "{text}");
    if k["avx2"].as_bool() == Some(true) {
        assert!(text.contains("avx2"), "{text}");
    }
}

/// `homnet bench infer` holds each pass to this machine's limit, measured in the same run: the
/// direct convs' operations at the measured peak plus the FC weights at the measured read rate
/// (`infer_floor`). The compact preset's counts, by hand: 3x3 convs (side, cin, cout) of
/// (128, 2, 32), (64, 32, 32), (32, 32, 64), (32, 64, 64), (16, 64, 64) twice, (8, 64, 128),
/// (8, 128, 128); FC 8192 -> 128 -> 8. Without VNNI (`HOMNET_NO_AVX512`) no int8 floor is
/// claimed (no int8 peak is measured), the f32 one still is.
#[test]
fn bench_infer_states_the_floor_it_measured() {
    let convs: [(f64, f64, f64); 8] = [
        (128.0, 2.0, 32.0),
        (64.0, 32.0, 32.0),
        (32.0, 32.0, 64.0),
        (32.0, 64.0, 64.0),
        (16.0, 64.0, 64.0),
        (16.0, 64.0, 64.0),
        (8.0, 64.0, 128.0),
        (8.0, 128.0, 128.0),
    ];
    let ops: f64 = convs.iter().map(|(s, ci, co)| 2.0 * s * s * 9.0 * ci * co).sum();
    for no_avx512 in [false, true] {
        let mut cmd = homnet();
        cmd.args(["bench", "infer", "--presets", "compact", "--reps", "1", "--threads", "1"]);
        if no_avx512 {
            cmd.env("HOMNET_NO_AVX512", "1");
        }
        let run = cmd.output().unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let lines: Vec<serde_json::Value> =
            String::from_utf8(run.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        let vnni = lines[0]["homnet_kernels"]["int8_vnni"].as_bool() == Some(true);
        let floors: Vec<&serde_json::Value> = lines.iter().filter(|l| l["bench"] == "infer_floor").collect();
        let f32_line = floors.iter().find(|l| l["precision"] == "f32").expect("an f32 floor");
        let int8_line = floors.iter().find(|l| l["precision"] == "int8");
        assert_eq!(int8_line.is_some(), vnni, "int8 floor only with VNNI: {floors:?}");
        for (line, fc_bytes) in
            [(Some(*f32_line), 4 * (8192 * 128 + 128 * 8)), (int8_line.copied(), 8192 * 128 + 128 * 8)]
        {
            let Some(line) = line else { continue };
            let f = &line["floor"];
            let num = |k: &str| f[k].as_f64().unwrap_or_else(|| panic!("{k} in {f}"));
            assert_eq!(num("conv_ops"), ops, "{f}");
            assert_eq!(f["fc_weight_bytes"].as_u64(), Some(fc_bytes as u64), "{f}");
            assert!(num("peak_gops") > 0.0 && num("read_gb_per_s") > 0.0, "{f}");
            // The printed rates are rounded to 0.01: a slow (shared) machine's low read rate
            // carries that rounding into the time, by up to time x 0.005 / rate.
            let near = |ms: f64, work: f64, rate: f64| (ms - work / rate / 1e6).abs() < 0.02 + ms * 0.006 / rate;
            assert!(near(num("compute_ms"), ops, num("peak_gops")), "{f}");
            assert!(near(num("memory_ms"), fc_bytes as f64, num("read_gb_per_s")), "{f}");
            assert!((num("floor_ms") - num("compute_ms") - num("memory_ms")).abs() < 0.02, "{f}");
            let ms = line["ms"].as_f64().unwrap();
            assert!(
                (num("pass_over_floor") - ms / num("floor_ms")).abs() < 0.05 * num("pass_over_floor") + 0.02,
                "{line}"
            );
        }
    }
}
