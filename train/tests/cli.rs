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

/// `eval` with the baselines only: the JSON contract, the bar chart, and ORB + RANSAC far better
/// than the identity on the paper's test protocol.
#[test]
fn eval_scores_the_baselines_and_draws_the_chart() {
    let dir = tempfile::tempdir().unwrap();
    let test = dir.path().join("test.safetensors");
    let run = homnet()
        .args(["generate", "--images", &bundled(), "--preset", "paper-test", "--pairs", "24", "--out"])
        .arg(&test)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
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
