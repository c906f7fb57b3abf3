//! Faults as they really happen: the trainer killed with SIGKILL at random moments, and a disk
//! that fills up while a checkpoint is written. Resuming always works from the last complete
//! checkpoint, and the result equals the uninterrupted run's bits.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn bundled() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0").display().to_string()
}

fn train_args(out: &Path, iterations: u64) -> Vec<String> {
    let mut a: Vec<String> = [
        "train",
        "--preset",
        "compact",
        "--batch",
        "2",
        "--val-every",
        "0",
        "--checkpoint-every",
        "3",
        "--keep",
        "2",
        "--threads",
        "1",
        "--lr",
        "0.0002",
        "--iterations",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.push(iterations.to_string());
    a.extend(["--images".to_string(), bundled(), "--out".to_string(), out.display().to_string()]);
    a
}

fn weights(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("model.safetensors")).unwrap()
}

/// The tensor bytes of a weights file (the metadata holds paths and may differ).
fn tensor_bytes(file: &[u8]) -> Vec<u8> {
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    file[8 + n..].to_vec()
}

#[test]
fn sigkill_at_random_moments_then_resume_gives_the_same_bits() {
    let exe = env!("CARGO_BIN_EXE_homnet");
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight");
    let st = Command::new(exe).args(train_args(&straight, 12)).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());

    let killed = dir.path().join("killed");
    let mut rng = homnet_core::Rng::new(11);
    let mut kills = 0;
    for attempt in 0..12 {
        let mut args = train_args(&killed, 12);
        if attempt > 0 {
            args.push("--resume".into());
        }
        let mut child = Command::new(exe).args(&args).stderr(Stdio::null()).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(150 + rng.below(600)));
        match child.try_wait().unwrap() {
            Some(st) => {
                assert!(st.success(), "attempt {attempt} failed: {st:?}");
                break;
            }
            None => {
                child.kill().unwrap(); // SIGKILL: no chance to clean up
                child.wait().unwrap();
                kills += 1;
            }
        }
        // Whatever the moment of the kill, no torn checkpoint is ever visible.
        for c in homnet_train::checkpoint::list_checkpoints(&killed).unwrap() {
            homnet_train::checkpoint::read_tensors(&c, homnet_train::checkpoint::CHECKPOINT_FORMAT)
                .unwrap_or_else(|e| panic!("torn checkpoint after a kill: {e}"));
        }
    }
    if !killed.join("model.safetensors").exists() {
        let st =
            Command::new(exe).args(train_args(&killed, 12)).arg("--resume").stderr(Stdio::null()).status().unwrap();
        assert!(st.success());
    }
    assert!(kills >= 1, "the run was never interrupted; the test proved nothing");
    assert_eq!(tensor_bytes(&weights(&straight)), tensor_bytes(&weights(&killed)), "{kills} kills changed the result");
    // The log holds each iteration once, with the straight run's losses (lines of iterations
    // after a kill's last checkpoint were dropped at the resume, and ran again).
    let log = |d: &Path| -> Vec<(u64, String)> {
        std::fs::read_to_string(d.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                (v["iteration"].as_u64().unwrap(), v["loss"].to_string())
            })
            .collect()
    };
    assert_eq!(log(&killed), log(&straight), "{kills} kills: the metrics logs differ");
    assert_eq!(log(&straight).len(), 12);
}

/// A disk that fills up while a checkpoint is written (simulated with a file-size limit, the
/// way `ulimit -f` makes writes fail with EFBIG): the run stops with an error naming the file,
/// the previous checkpoint stays intact, and a later resume completes with the same bits.
#[test]
fn full_disk_while_checkpointing_keeps_the_previous_checkpoint() {
    let exe = env!("CARGO_BIN_EXE_homnet");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let st = Command::new(exe).args(train_args(&out, 3)).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());
    let before: Vec<PathBuf> = homnet_train::checkpoint::list_checkpoints(&out).unwrap();
    let saved = std::fs::read(before.last().unwrap()).unwrap();
    // Limit files to 4 MB (a checkpoint of the compact net is about 11 MB); SIGXFSZ ignored so
    // the write fails with EFBIG instead of killing the process.
    let args: Vec<String> = train_args(&out, 9).into_iter().chain(["--resume".to_string()]).collect();
    let script = "ulimit -f 4096; trap '' XFSZ; exec \"$0\" \"$@\"".to_string();
    let run = Command::new("bash").arg("-c").arg(script).arg(exe).args(&args).output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "the run should fail when the disk is full");
    assert!(stderr.contains("checkpoint-000000006") || stderr.contains(".tmp"), "{stderr}");
    let after = homnet_train::checkpoint::list_checkpoints(&out).unwrap();
    assert_eq!(after, before, "a failed write must not leave or remove checkpoints");
    assert_eq!(std::fs::read(after.last().unwrap()).unwrap(), saved, "the previous checkpoint changed");
    assert!(
        std::fs::read_dir(&out).unwrap().all(|e| !e.unwrap().file_name().to_string_lossy().contains(".tmp")),
        "temporary file left behind"
    );
    // Space again: the resume completes, and equals a straight run.
    let st = Command::new(exe).args(&args).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());
    let straight = dir.path().join("straight");
    let st = Command::new(exe).args(train_args(&straight, 9)).stderr(Stdio::null()).status().unwrap();
    assert!(st.success());
    assert_eq!(tensor_bytes(&weights(&out)), tensor_bytes(&weights(&straight)));
}

#[test]
fn an_output_directory_that_cannot_be_made_is_a_clear_error() {
    // (Tests run as root here, so permission bits would not stop a write: the output path runs
    // through a regular file instead, which no user can create a directory under.)
    let exe = env!("CARGO_BIN_EXE_homnet");
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("not-a-dir");
    std::fs::write(&blocker, b"x").unwrap();
    let out = blocker.join("run");
    let run = Command::new(exe).args(train_args(&out, 3)).output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "the run should fail");
    assert!(stderr.contains("not-a-dir"), "the error should name the path: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}
