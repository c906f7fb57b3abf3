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
