//! Same seed, same bits, whatever the thread count: 3 training steps of a small HomographyNet
//! (BN, dropout, pooling, FC, SGD with momentum) in a 1-thread and a 2-thread pool give
//! bit-identical weights, running statistics and losses; on a second network whose convs 2-4
//! take the Winograd routes where the CPU has them (AVX-512F) too; and the same bits with the
//! tape's batch-norm + ReLU backward fusion on and off. (Equivalent to
//! RAYON_NUM_THREADS=1 vs =2: every parallel loop runs in the installed pool.)

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::model::config::Widths;
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::nn::Sgd;
use homnet_core::{Rng, Tensor};
use homnet_tests::assert_bits_eq;

fn small_config() -> NetConfig {
    NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 16,
        convs: Widths::of(&[8, 8, 16, 16]),
        pool_after: Widths::of(&[2, 4]),
        fc: 32,
        outputs: 8,
        dropout: 0.5,
    }
}

/// 64-pixel input and 16-channel convs: conv2 (64-px rows), conv3 and conv4 (32) are Winograd
/// shapes (forward, input and weight gradients).
fn winograd_config() -> NetConfig {
    NetConfig { input: 64, convs: Widths::of(&[16, 16, 16, 16]), ..small_config() }
}

/// Returns the weights, running statistics and the losses after `steps` steps at `batch`.
fn train(threads: usize, steps: usize, batch: usize) -> (ParamStore, Vec<f32>, Vec<f32>) {
    train_config(small_config(), threads, steps, batch)
}

fn train_config(cfg: NetConfig, threads: usize, steps: usize, batch: usize) -> (ParamStore, Vec<f32>, Vec<f32>) {
    train_fused(cfg, threads, steps, batch, true)
}

/// `fuse`: the tape runs each ReLU's backward inside its batch norm's (`Tape::set_fusion`).
fn train_fused(
    cfg: NetConfig,
    threads: usize,
    steps: usize,
    batch: usize,
    fuse: bool,
) -> (ParamStore, Vec<f32>, Vec<f32>) {
    let side = cfg.input;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut rng = Rng::new(1234);
        let mut store = ParamStore::new();
        let mut net = HomographyNet::new(cfg, &mut store, &mut rng).unwrap();
        let mut sgd = Sgd::new(&store, 0.9, 1e-4).unwrap();
        let mut losses = Vec::new();
        for step in 0..steps {
            let mut data = rng.split(1000 + step as u64);
            let x = Tensor::from_fn(&[batch, 2, side, side], |_| data.uniform()).unwrap();
            let t = Tensor::from_fn(&[batch, 8], |_| data.range(-1.0, 1.0)).unwrap();
            let grads = {
                let mut tape = Tape::new(&store);
                tape.set_fusion(fuse);
                let xv = tape.input(x).unwrap();
                let y = net.forward(&mut tape, xv, true, &rng.split(step as u64)).unwrap();
                let loss = tape.mse(y, t).unwrap();
                losses.push(tape.scalar(loss).unwrap());
                tape.backward(loss).unwrap()
            };
            sgd.step(&mut store, &grads, 0.005).unwrap();
        }
        let mut stats = Vec::new();
        for b in &net.blocks {
            stats.extend(&b.bn.running.mean);
            stats.extend(&b.bn.running.var);
        }
        (store, stats, losses)
    })
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    // Batch 9 is not a multiple of the backward chunk (4), so chunk edges are exercised.
    let (w1, s1, l1) = train(1, 3, 9);
    let (w2, s2, l2) = train(2, 3, 9);
    assert_bits_eq("losses", &l1, &l2);
    assert_bits_eq("running statistics", &s1, &s2);
    for ((_, name, a), (_, _, b)) in w1.iter().zip(w2.iter()) {
        assert_bits_eq(name, a.data(), b.data());
    }
    // The run really trained: the weights moved.
    let (w0, _, _) = train(1, 0, 9);
    assert!(w0.iter().zip(w1.iter()).any(|((_, _, a), (_, _, b))| a.data() != b.data()));
}

#[test]
fn winograd_routes_give_identical_bits_on_one_and_two_threads() {
    use homnet_core::kernels::nchw::{conv, ConvShape};
    let s = ConvShape::new(5, 16, 64, 64, 16, 3, 3, 1, 1).unwrap();
    let route = if homnet_core::kernels::nchw::winograd::available() { "winograd" } else { "gemm" };
    assert_eq!([conv::route_name(&s, false), conv::route_name(&s, true), conv::weight_grad_route(&s)], [route; 3]);
    let (w1, s1, l1) = train_config(winograd_config(), 1, 2, 5);
    let (w2, s2, l2) = train_config(winograd_config(), 2, 2, 5);
    assert_bits_eq("losses", &l1, &l2);
    assert_bits_eq("running statistics", &s1, &s2);
    for ((_, name, a), (_, _, b)) in w1.iter().zip(w2.iter()) {
        assert_bits_eq(name, a.data(), b.data());
    }
}

/// Batch norm and ReLU backwards run together (the default) or one after the other: the same
/// bits after three training steps, on both test networks.
#[test]
fn fused_and_separate_batchnorm_relu_backwards_give_identical_bits() {
    for cfg in [small_config(), winograd_config()] {
        let (w1, s1, l1) = train_fused(cfg, 2, 3, 5, true);
        let (w2, s2, l2) = train_fused(cfg, 2, 3, 5, false);
        assert_bits_eq("losses", &l1, &l2);
        assert_bits_eq("running statistics", &s1, &s2);
        for ((_, name, a), (_, _, b)) in w1.iter().zip(w2.iter()) {
            assert_bits_eq(name, a.data(), b.data());
        }
    }
}

#[test]
fn batch_one_inference_is_thread_count_independent() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let mut rng = Rng::new(9);
            let mut store = ParamStore::new();
            let mut net = HomographyNet::new(NetConfig::paper(), &mut store, &mut rng).unwrap();
            let x = Tensor::from_fn(&[1, 2, 128, 128], |_| rng.uniform()).unwrap();
            let mut tape = Tape::new(&store);
            let xv = tape.input(x).unwrap();
            let y = net.forward(&mut tape, xv, false, &rng).unwrap();
            tape.value(y).unwrap().data().to_vec()
        })
    };
    assert_bits_eq("paper net, batch 1, eval", &run(1), &run(2));
}
