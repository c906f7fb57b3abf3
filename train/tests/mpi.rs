//! `mpirun --oversubscribe -np 2 homnet train` on a tiny network (feature `mpi`; needs Open
//! MPI's `mpirun`): two runs give the same model file, a resumed run equals a straight one (also
//! after a rank was killed), two ranks follow one process at the same batch, and a rank started
//! with another setting stops the job naming the rank and the setting.
#![cfg(feature = "mpi")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ARGS: &[&str] = &[
    "--preset",
    "compact",
    "--convs",
    "4,4,4,4,4,4,8,8",
    "--fc",
    "16",
    "--batch",
    "8",
    "--val-every",
    "0",
    "--dropout",
    "0",
    "--threads",
    "1",
    "--checkpoint-every",
    "3",
    "--keep",
    "2",
];

fn images() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0")
}

fn homnet_args(out: &Path, iterations: u64, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = vec!["train".into(), "--images".into(), images().display().to_string()];
    v.extend(ARGS.iter().map(|s| s.to_string()));
    v.extend(["--iterations".into(), iterations.to_string(), "--out".into(), out.display().to_string()]);
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn mpirun() -> Command {
    let mut c = Command::new("mpirun");
    // Test machines and containers often run as root; Open MPI refuses that unless told.
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c.args(["--oversubscribe", "-np", "2"]);
    c
}

fn run(mut c: Command) -> Output {
    c.output().expect("mpirun (Open MPI's openmpi-bin) must be installed for the mpi feature's tests")
}

fn train2(out: &Path, iterations: u64, extra: &[&str]) -> Output {
    let mut c = mpirun();
    c.arg(env!("CARGO_BIN_EXE_homnet")).args(homnet_args(out, iterations, extra));
    let o = run(c);
    assert!(o.status.success(), "mpirun failed: {}", String::from_utf8_lossy(&o.stderr));
    o
}

fn tensors(path: &Path) -> Vec<(String, Vec<u32>)> {
    let f = homnet_train::checkpoint::read_tensors(path, homnet_train::checkpoint::WEIGHTS_FORMAT).unwrap();
    f.tensors.into_iter().map(|(k, t)| (k, t.data().iter().map(|v| v.to_bits()).collect())).collect()
}

fn losses(dir: &Path) -> Vec<f64> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["loss"].as_f64().unwrap())
        .collect()
}

#[test]
fn two_ranks_repeat_resume_and_follow_one_process() {
    let t = tempfile::tempdir().unwrap();
    let (a, b, r, one) = (t.path().join("a"), t.path().join("b"), t.path().join("r"), t.path().join("one"));
    let o = train2(&a, 6, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("2 ranks; exchanged"), "rank 0 reports the exchange: {err}");
    assert_eq!(err.matches("images loaded").count(), 1, "only rank 0 logs: {err}");
    train2(&b, 6, &[]);
    assert_eq!(
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(b.join("model.safetensors")).unwrap()
    );
    train2(&r, 3, &[]);
    train2(&r, 6, &["--resume"]);
    assert_eq!(tensors(&a.join("model.safetensors")), tensors(&r.join("model.safetensors")), "3 + resume 3 != 6");
    // One process (no mpirun) at the same batch of 8: the same pairs, whole-batch statistics.
    let mut c = Command::new(env!("CARGO_BIN_EXE_homnet"));
    c.args(homnet_args(&one, 6, &[]));
    assert!(run(c).status.success());
    let (lo, la) = (losses(&one), losses(&a));
    assert!(!lo.is_empty() && lo.len() == la.len(), "loss logs of {} and {} entries", lo.len(), la.len());
    for (p, q) in lo.iter().zip(la) {
        assert!((p - q).abs() <= 1e-4 * p.abs(), "one process {p}, two ranks {q}");
    }
    // A resume with another number of ranks is refused (the sums, hence the bits, would differ).
    let mut c = Command::new(env!("CARGO_BIN_EXE_homnet"));
    c.args(homnet_args(&a, 9, &["--resume"]));
    let o = run(c);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("different configuration"));
}

#[test]
fn a_rank_with_another_setting_stops_the_job_naming_it() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("x");
    // MPMD: rank 0 with one learning rate, rank 1 with another.
    let mut c = Command::new("mpirun");
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1").env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1").arg("--oversubscribe");
    c.args(["-np", "1", env!("CARGO_BIN_EXE_homnet")]).args(homnet_args(&out, 6, &["--lr", "0.001"]));
    c.args([":", "-np", "1", env!("CARGO_BIN_EXE_homnet")]).args(homnet_args(&out, 6, &["--lr", "0.002"]));
    let o = run(c);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("rank 1 of 2: error") && err.contains("setting 'lr' is 0.002 here and 0.001 on rank 0"),
        "{err}"
    );
}

/// Rank 1 is killed mid-run: mpirun stops the job naming rank 1; `--resume` continues from rank
/// 0's last checkpoint and ends with the straight run's model.
#[test]
fn a_killed_rank_stops_the_job_and_resume_finishes_it() {
    let t = tempfile::tempdir().unwrap();
    let (straight, killed) = (t.path().join("straight"), t.path().join("killed"));
    let n = 600;
    train2(&straight, n, &[]);
    let mut c = mpirun();
    c.arg(env!("CARGO_BIN_EXE_homnet")).args(homnet_args(&killed, n, &[]));
    c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let child = c.spawn().unwrap();
    // Wait for a checkpoint past 30, then kill the rank-1 process of this job.
    let marker = killed.display().to_string();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let victim = loop {
        assert!(std::time::Instant::now() < deadline, "no checkpoint past 30 in time");
        let ready = homnet_train::checkpoint::list_checkpoints(&killed)
            .unwrap_or_default()
            .iter()
            .any(|p| p.file_name().unwrap().to_string_lossy().as_ref() > "checkpoint-000000030");
        if ready {
            if let Some(pid) = rank_process(1, &marker) {
                break pid;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    Command::new("kill").args(["-9", &victim.to_string()]).status().unwrap();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the job went on after rank 1 died: {err}");
    assert!(err.contains("rank 1"), "mpirun's message names rank 1: {err}");
    let done = homnet_train::checkpoint::list_checkpoints(&killed).unwrap();
    assert!(!done.is_empty() && !killed.join("model.safetensors").exists(), "{done:?}");
    train2(&killed, n, &["--resume"]);
    assert_eq!(tensors(&straight.join("model.safetensors")), tensors(&killed.join("model.safetensors")));
}

/// The pid of the process with OMPI_COMM_WORLD_RANK=`rank` whose command line names `marker`.
fn rank_process(rank: usize, marker: &str) -> Option<u32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let cmd = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        if !String::from_utf8_lossy(&cmd).contains(marker) {
            continue;
        }
        let env = std::fs::read(e.path().join("environ")).unwrap_or_default();
        let want = format!("OMPI_COMM_WORLD_RANK={rank}");
        if env.split(|&b| b == 0).any(|kv| kv == want.as_bytes()) {
            return Some(pid);
        }
    }
    None
}
