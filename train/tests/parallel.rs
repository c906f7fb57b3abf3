//! Data-parallel training with ranks as threads (`collective::threads::ThreadWorld`, the same
//! order of summation as the MPI ranks): batch norm over shares equals batch norm over the whole
//! batch; N ranks at batch B follow one process at batch B; two runs agree bit for bit, a resumed
//! run agrees with a straight one, and a rank started with another setting is refused naming it.

use homnet_core::autodiff::{ParamStore, Tape};
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_core::{Rng, Tensor};
use homnet_train::collective::threads::ThreadWorld;
use homnet_train::collective::{Collective, RankShares};
use homnet_train::data::{load_dir, Preset};
use homnet_train::trainer::{TrainConfig, Trainer};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn tiny(ranks: usize) -> TrainConfig {
    TrainConfig {
        net: NetConfig {
            arch: homnet_core::model::config::Arch::Plain,
            input: 32,
            convs: Widths::of(&[4, 8]),
            pool_after: Widths::of(&[1]),
            fc: 16,
            outputs: 8,
            dropout: 0.0,
        },
        data: Preset { name: "tiny", width: 64, height: 56, patch: 32, rho: 6.0, pairs: 0 },
        batch: 8,
        iterations: 6,
        checkpoint_every: 3,
        keep_checkpoints: 2,
        val_every: 0,
        lr: 0.01,
        ranks,
        ..TrainConfig::paper()
    }
}

fn images() -> Arc<Vec<homnet_train::data::GrayImage>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    Arc::new(load_dir(&[dir], 64, 56).unwrap().0)
}

/// Every parameter's bits and the running statistics.
fn state(t: &Trainer) -> Vec<Vec<u32>> {
    let mut out: Vec<Vec<u32>> =
        t.store().iter().map(|(_, _, v)| v.data().iter().map(|x| x.to_bits()).collect()).collect();
    for b in &t.net().blocks {
        out.push(b.bn.running.mean.iter().chain(&b.bn.running.var).map(|x| x.to_bits()).collect());
    }
    out
}

/// Runs `cfg` on `ranks` threads into `dir`; returns each rank's losses and final state.
fn run_ranks(cfg: TrainConfig, dir: &Path, resume: bool) -> Vec<(Vec<f32>, Vec<Vec<u32>>)> {
    let imgs = images();
    let world = ThreadWorld::new(cfg.ranks);
    std::thread::scope(|s| {
        let hs: Vec<_> = world
            .into_iter()
            .map(|w| {
                let (cfg, imgs) = (cfg.clone(), imgs.clone());
                s.spawn(move || {
                    let w: Arc<dyn Collective> = Arc::new(w);
                    let mut t = Trainer::new_parallel(cfg, imgs, None, dir, resume, w).unwrap();
                    let mut losses = Vec::new();
                    t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, l, _, _| losses.push(l)).unwrap();
                    (losses, state(&t))
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn single(cfg: TrainConfig, dir: &Path) -> (Vec<f32>, Vec<Vec<u32>>) {
    let mut t = Trainer::new(cfg, images(), None, dir, false).unwrap();
    let mut losses = Vec::new();
    t.run(&AtomicBool::new(false), &BTreeMap::new(), &mut |_, l, _, _| losses.push(l)).unwrap();
    (losses, state(&t))
}

/// Batch norm over a batch split in two shares (threads) gives the whole batch's outputs and
/// statistics, and its gradients summed over the shares give the whole batch's.
#[test]
fn batch_norm_over_shares_is_batch_norm_over_the_batch() {
    let (n, c, hw) = (6, 3, 5 * 5);
    let mut rng = Rng::new(1);
    let x: Vec<f32> = (0..n * c * hw).map(|_| rng.normal() * 2.0 + 0.5).collect();
    let w: Vec<f32> = (0..n * c * hw).map(|_| rng.normal()).collect();
    // loss = mean((bn(x) - w)^2) per share: the shares' losses sum to twice the whole batch's,
    // so their gradients are twice the whole batch's.
    let run = |xs: Vec<f32>, ws: Vec<f32>, rows: usize, shares: Option<&dyn Collective>| {
        let mut store = ParamStore::new();
        let g = store.add("g", Tensor::new(&[c], vec![1.5, 0.5, -1.0]).unwrap()).unwrap();
        let b = store.add("b", Tensor::new(&[c], vec![0.1, 0.2, 0.3]).unwrap()).unwrap();
        let rs = shares.map(RankShares::new);
        let mut tape = match &rs {
            Some(r) => Tape::with_batch_shares(&store, r),
            None => Tape::new(&store),
        };
        let xv = tape.input_requires_grad(Tensor::new(&[rows, c, 5, 5], xs).unwrap()).unwrap();
        let (gv, bv) = (tape.param(g).unwrap(), tape.param(b).unwrap());
        let (y, stats, count) = tape.batchnorm_train(xv, gv, bv, 1e-5).unwrap();
        let loss = tape.mse(y, Tensor::new(&[rows, c, 5, 5], ws).unwrap()).unwrap();
        let yv = tape.value(y).unwrap().data().to_vec();
        let grads = tape.backward(loss).unwrap();
        (yv, stats, count, grads.input(xv).unwrap().data().to_vec(), grads.param(g).unwrap().data().to_vec())
    };
    let whole = run(x.clone(), w.clone(), n, None);
    let world = ThreadWorld::new(2);
    let half = n / 2 * c * hw;
    let parts: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = world
            .iter()
            .map(|wd| {
                let (xs, ws) = (x.clone(), w.clone());
                s.spawn(move || {
                    let r = wd.rank();
                    run(xs[r * half..(r + 1) * half].to_vec(), ws[r * half..(r + 1) * half].to_vec(), n / 2, Some(wd))
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let close = |a: &[f32], b: &[f32], what: &str| {
        assert!(!a.is_empty() && a.len() == b.len(), "{what}: {} and {} values", a.len(), b.len());
        for (p, q) in a.iter().zip(b) {
            assert!((p - q).abs() <= 2e-5 * (1.0 + p.abs()), "{what}: {p} against {q}");
        }
    };
    let (y, dx): (Vec<f32>, Vec<f32>) =
        (parts.iter().flat_map(|p| p.0.clone()).collect(), parts.iter().flat_map(|p| p.3.clone()).collect());
    close(&whole.0, &y, "y");
    let dx: Vec<f32> = dx.iter().map(|v| v / 2.0).collect();
    close(&whole.3, &dx, "dx");
    for p in &parts {
        assert_eq!(p.2, whole.2, "the count is the whole batch's");
        close(&whole.1.mean, &p.1.mean, "mean");
        close(&whole.1.var, &p.1.var, "var");
    }
    let dg: Vec<f32> = (0..c).map(|i| (parts[0].4[i] + parts[1].4[i]) / 2.0).collect();
    close(&whole.4, &dg, "dgamma summed over the shares");
}

/// Two ranks at batch 8 (4 pairs each, batch norm over the whole batch) follow one process at
/// batch 8: the same pairs, the losses within 1e-4 relative over 6 iterations (the sums run in
/// another order, so not bit for bit); both ranks end with the same bits, and a second run
/// gives them again.
#[test]
fn two_ranks_follow_one_process_and_repeat_bit_for_bit() {
    let one = single(tiny(1), tempfile::tempdir().unwrap().path());
    let dir = tempfile::tempdir().unwrap();
    let two = run_ranks(tiny(2), dir.path(), false);
    assert_eq!(two[0], two[1], "the ranks diverged");
    assert!(!one.0.is_empty() && one.0.len() == two[0].0.len(), "loss logs of {} and {}", one.0.len(), two[0].0.len());
    for (a, b) in one.0.iter().zip(&two[0].0) {
        assert!((a - b).abs() <= 1e-4 * a.abs(), "one process {a}, two ranks {b}");
    }
    let again = run_ranks(tiny(2), tempfile::tempdir().unwrap().path(), false);
    assert_eq!(two[0], again[0], "two runs of 2 ranks differ");
    assert!(dir.path().join("model.safetensors").exists(), "rank 0 writes the model");
    // Per-rank batch norm: another computation, still identical on both ranks (the running
    // statistics are averaged after each step).
    let local = run_ranks(TrainConfig { local_bn: true, ..tiny(2) }, tempfile::tempdir().unwrap().path(), false);
    assert_eq!(local[0], local[1]);
    assert_ne!(local[0].1, two[0].1);
}

/// 3 iterations, then a resume to 6 (rank 0 reads its checkpoint and sends the state), equal
/// 6 straight, bit for bit.
#[test]
fn a_resumed_parallel_run_equals_a_straight_one() {
    let straight = run_ranks(tiny(2), tempfile::tempdir().unwrap().path(), false);
    let dir = tempfile::tempdir().unwrap();
    run_ranks(TrainConfig { iterations: 3, ..tiny(2) }, dir.path(), false);
    let resumed = run_ranks(tiny(2), dir.path(), true);
    assert_eq!(straight[1].1, resumed[1].1);
    assert_eq!(straight[0].1, resumed[0].1);
}

/// A rank started with another learning rate is refused, naming the setting; the other rank
/// names it.
#[test]
fn a_rank_with_another_setting_is_refused_naming_it() {
    let imgs = images();
    let dir = tempfile::tempdir().unwrap();
    let world = ThreadWorld::new(2);
    let errs: Vec<String> = std::thread::scope(|s| {
        let hs: Vec<_> = world
            .into_iter()
            .map(|w| {
                let imgs = imgs.clone();
                let dir = dir.path();
                s.spawn(move || {
                    let cfg = TrainConfig { lr: if w.rank() == 1 { 0.02 } else { 0.01 }, ..tiny(2) };
                    match Trainer::new_parallel(cfg, imgs, None, dir, false, Arc::new(w)) {
                        Err(e) => e.to_string(),
                        Ok(_) => "started".into(),
                    }
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert!(errs[1].contains("setting 'lr' is 0.02") && errs[1].contains("0.01 on rank 0"), "{}", errs[1]);
    assert!(errs[0].contains("rank 1 started differently"), "{}", errs[0]);
    // A batch that does not split evenly is refused before anything starts.
    let e = TrainConfig { batch: 7, ..tiny(2) }.validate().unwrap_err().to_string();
    assert!(e.contains("does not split evenly over 2 ranks"), "{e}");
}
