//! Every backward pass against central finite differences computed in f64 through the
//! reference kernels, for inputs and parameters, over random small shapes. Losses are MSE
//! against random targets (or cross-entropy against random labels), so every output's gradient
//! is non-zero; convolutions and batch norm fan every input out to many outputs.

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::kernels::nchw::ConvShape;
use homnet_core::kernels::reference as r;
use homnet_core::{Rng, Tensor};
use homnet_tests::{assert_grad, assert_grad_or_zero, finite_diff, prop_config, rand_vec, to_f64};
use proptest::prelude::*;

const H: f64 = 1e-5;

fn mse64(y: &[f64], t: &[f32]) -> f64 {
    r::mse_loss(y, &to_f64(t))
}

proptest! {
    #![proptest_config(prop_config(24))]

    #[test]
    fn conv2d_gradients(n in 1usize..3, c in 1usize..4, h in 2usize..7, w in 2usize..7, m in 1usize..4,
                        k in 1usize..4, stride in 1usize..3, pad in 0usize..2, seed in any::<u64>()) {
        prop_assume!(pad < k && h + 2 * pad >= k && w + 2 * pad >= k);
        let s = ConvShape::new(n, c, h, w, m, k, k, stride, pad).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, m * s.k());
        let b = rand_vec(&mut rng, m);
        let t = rand_vec(&mut rng, n * m * s.pixels());

        let mut store = ParamStore::new();
        let wid = store.add("w", Tensor::new(&[m, c, k, k], wt.clone()).unwrap()).unwrap();
        let bid = store.add("b", Tensor::new(&[m], b.clone()).unwrap()).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c, h, w], x.clone()).unwrap()).unwrap();
        let (wv, bv) = (tape.param(wid).unwrap(), tape.param(bid).unwrap());
        let y = tape.conv2d(xv, wv, Some(bv), stride, pad).unwrap();
        let loss = tape.mse(y, Tensor::new(&[n, m, s.oh, s.ow], t.clone()).unwrap()).unwrap();
        let g = tape.backward(loss).unwrap();

        let (x64, w64, b64) = (to_f64(&x), to_f64(&wt), to_f64(&b));
        let f = |x: &[f64], w: &[f64], b: &[f64]| {
            let mut y = vec![0.0f64; n * m * s.pixels()];
            r::conv2d_forward(&s, x, w, Some(b), &mut y);
            mse64(&y, &t)
        };
        assert_grad("conv dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| f(v, &w64, &b64)), 1e-3, 1e-6);
        assert_grad("conv dw", g.param(wid).unwrap().data(), &finite_diff(&w64, H, |v| f(&x64, v, &b64)), 1e-3, 1e-6);
        assert_grad("conv db", g.param(bid).unwrap().data(), &finite_diff(&b64, H, |v| f(&x64, &w64, v)), 1e-3, 1e-6);
    }

    #[test]
    fn depthwise_gradients(n in 1usize..3, c in 1usize..4, h in 2usize..8, w in 2usize..8,
                           k in prop::sample::select(vec![1usize, 3]), stride in 1usize..3, pad in 0usize..2, seed in any::<u64>()) {
        prop_assume!(pad < k && h + 2 * pad >= k && w + 2 * pad >= k);
        let s = ConvShape::new(n, c, h, w, c, k, k, stride, pad).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, c * k * k);
        let b = rand_vec(&mut rng, c);
        let t = rand_vec(&mut rng, n * c * s.pixels());

        let mut store = ParamStore::new();
        let wid = store.add("w", Tensor::new(&[c, 1, k, k], wt.clone()).unwrap()).unwrap();
        let bid = store.add("b", Tensor::new(&[c], b.clone()).unwrap()).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c, h, w], x.clone()).unwrap()).unwrap();
        let (wv, bv) = (tape.param(wid).unwrap(), tape.param(bid).unwrap());
        let y = tape.depthwise(xv, wv, Some(bv), stride, pad).unwrap();
        let loss = tape.mse(y, Tensor::new(&[n, c, s.oh, s.ow], t.clone()).unwrap()).unwrap();
        let g = tape.backward(loss).unwrap();

        let (x64, w64, b64) = (to_f64(&x), to_f64(&wt), to_f64(&b));
        let f = |x: &[f64], w: &[f64], b: &[f64]| {
            let mut y = vec![0.0f64; n * c * s.pixels()];
            r::depthwise_forward(&s, x, w, Some(b), &mut y);
            mse64(&y, &t)
        };
        assert_grad("depthwise dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| f(v, &w64, &b64)), 1e-3, 1e-6);
        assert_grad("depthwise dw", g.param(wid).unwrap().data(), &finite_diff(&w64, H, |v| f(&x64, v, &b64)), 1e-3, 1e-6);
        assert_grad("depthwise db", g.param(bid).unwrap().data(), &finite_diff(&b64, H, |v| f(&x64, &w64, v)), 1e-3, 1e-6);
    }

    /// A residual block's skeleton: y = gap(x + depthwise(x)), the input read twice (by the add
    /// and by the convolution), so its gradient is the sum of two paths.
    #[test]
    fn residual_add_and_global_avg_pool_gradients(n in 1usize..3, c in 1usize..4, h in 2usize..7, w in 2usize..7, seed in any::<u64>()) {
        let s = ConvShape::new(n, c, h, w, c, 3, 3, 1, 1).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, c * 9);
        let t = rand_vec(&mut rng, n * c);

        let mut store = ParamStore::new();
        let wid = store.add("w", Tensor::new(&[c, 1, 3, 3], wt.clone()).unwrap()).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c, h, w], x.clone()).unwrap()).unwrap();
        let wv = tape.param(wid).unwrap();
        let d = tape.depthwise(xv, wv, None, 1, 1).unwrap();
        let sum = tape.add(xv, d).unwrap();
        let y = tape.global_avg_pool(sum).unwrap();
        let loss = tape.mse(y, Tensor::new(&[n, c, 1, 1], t.clone()).unwrap()).unwrap();
        let g = tape.backward(loss).unwrap();

        let (x64, w64) = (to_f64(&x), to_f64(&wt));
        let f = |x: &[f64], wk: &[f64]| {
            let mut d = vec![0.0f64; x.len()];
            r::depthwise_forward(&s, x, wk, None, &mut d);
            let sum: Vec<f64> = x.iter().zip(&d).map(|(a, b)| a + b).collect();
            let mut y = vec![0.0f64; n * c];
            r::global_avg_pool_forward(n * c, h * w, &sum, &mut y);
            mse64(&y, &t)
        };
        assert_grad("residual dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| f(v, &w64)), 1e-3, 1e-6);
        assert_grad("residual dw", g.param(wid).unwrap().data(), &finite_diff(&w64, H, |v| f(&x64, v)), 1e-3, 1e-6);
    }

    #[test]
    fn batchnorm_gradients(n in 1usize..4, c in 1usize..4, hw in 2usize..10, training in any::<bool>(), seed in any::<u64>()) {
        prop_assume!(!training || n * hw >= 2);
        let mut rng = Rng::new(seed);
        let x: Vec<f32> = rand_vec(&mut rng, n * c * hw).iter().map(|v| 2.0 * v + 0.3).collect();
        let gamma: Vec<f32> = rand_vec(&mut rng, c).iter().map(|v| v + 1.5).collect();
        let beta = rand_vec(&mut rng, c);
        let t = rand_vec(&mut rng, x.len());
        let run_mean = rand_vec(&mut rng, c);
        let run_var: Vec<f32> = rand_vec(&mut rng, c).iter().map(|v| v.abs() + 0.5).collect();
        let eps = 1e-5f32;

        let mut store = ParamStore::new();
        let gid = store.add("gamma", Tensor::new(&[c], gamma.clone()).unwrap()).unwrap();
        let bid = store.add("beta", Tensor::new(&[c], beta.clone()).unwrap()).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c, hw, 1], x.clone()).unwrap()).unwrap();
        let (gv, bv) = (tape.param(gid).unwrap(), tape.param(bid).unwrap());
        let stats = homnet_core::ops::batchnorm::Stats { mean: run_mean.clone(), var: run_var.clone() };
        let y = if training { tape.batchnorm_train(xv, gv, bv, eps).unwrap().0 } else { tape.batchnorm_eval(xv, gv, bv, &stats, eps).unwrap() };
        let loss = tape.mse(y, Tensor::new(&[n, c, hw, 1], t.clone()).unwrap()).unwrap();
        let g = tape.backward(loss).unwrap();

        let f = |x: &[f64], gm: &[f64], bt: &[f64]| {
            let (mut mean, mut var) = (to_f64(&run_mean), to_f64(&run_var));
            if training {
                r::batch_stats(n, c, hw, x, &mut mean, &mut var);
            }
            let mut y = vec![0.0f64; x.len()];
            r::batchnorm_apply(n, c, hw, x, &mean, &var, gm, bt, eps, &mut y);
            mse64(&y, &t)
        };
        let (x64, g64, b64) = (to_f64(&x), to_f64(&gamma), to_f64(&beta));
        assert_grad("bn dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| f(v, &g64, &b64)), 2e-3, 1e-6);
        assert_grad("bn dgamma", g.param(gid).unwrap().data(), &finite_diff(&g64, H, |v| f(&x64, v, &b64)), 2e-3, 1e-6);
        assert_grad("bn dbeta", g.param(bid).unwrap().data(), &finite_diff(&b64, H, |v| f(&x64, &g64, v)), 2e-3, 1e-6);
    }

    #[test]
    fn relu_maxpool_dropout_flatten_linear_gradients(n in 1usize..3, c in 1usize..3, h in 2usize..7, w in 2usize..7,
                                                     o in 1usize..5, seed in any::<u64>()) {
        // x -> relu -> maxpool -> dropout(0.3) -> flatten -> linear -> mse. Inputs are kept
        // away from ReLU's kink and from pooling ties, where the derivative is undefined.
        let mut rng = Rng::new(seed);
        let len = n * c * h * w;
        let mut order: Vec<usize> = (0..len).collect();
        for i in (1..len).rev() {
            order.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let x: Vec<f32> = order.iter().map(|&k| (k as f32 - len as f32 * 0.3) * 0.05 + 0.025).collect();
        let (ph, pw) = (h / 2, w / 2);
        let feat = c * ph * pw;
        let wt = rand_vec(&mut rng, o * feat);
        let b = rand_vec(&mut rng, o);
        let t = rand_vec(&mut rng, n * o);
        let drop_rng = Rng::new(seed ^ 0x55);

        let mut store = ParamStore::new();
        let wid = store.add("w", Tensor::new(&[o, feat], wt.clone()).unwrap()).unwrap();
        let bid = store.add("b", Tensor::new(&[o], b.clone()).unwrap()).unwrap();
        let mut tape = Tape::new(&store);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c, h, w], x.clone()).unwrap()).unwrap();
        let a = tape.relu(xv).unwrap();
        let p = tape.maxpool2(a).unwrap();
        let d = tape.dropout(p, 0.3, &drop_rng).unwrap();
        let fl = tape.flatten(d).unwrap();
        let (wv, bv) = (tape.param(wid).unwrap(), tape.param(bid).unwrap());
        let y = tape.linear(fl, wv, Some(bv)).unwrap();
        let loss = tape.mse(y, Tensor::new(&[n, o], t.clone()).unwrap()).unwrap();
        let g = tape.backward(loss).unwrap();

        let mut mask = vec![0.0f32; n * feat];
        homnet_core::kernels::nchw::pointwise::dropout_mask(0.3, &drop_rng, &mut mask);
        let f = |x: &[f64], fw: &[f64], fb: &[f64]| {
            let mut a = vec![0.0f64; x.len()];
            r::relu_forward(x, &mut a);
            let mut p = vec![0.0f64; n * feat];
            let mut am = vec![0u8; n * feat];
            r::maxpool2_forward(n * c, h, w, &a, &mut p, &mut am);
            let mut d = vec![0.0f64; p.len()];
            r::dropout_apply(&p, &to_f64(&mask), &mut d);
            let mut y = vec![0.0f64; n * o];
            r::linear_forward(n, feat, o, &d, fw, Some(fb), &mut y);
            mse64(&y, &t)
        };
        let (x64, w64, b64) = (to_f64(&x), to_f64(&wt), to_f64(&b));
        // Dropout may cut every path on tiny shapes: then both gradients must be exactly zero.
        assert_grad_or_zero("chain dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| f(v, &w64, &b64)), 1e-3, 1e-6);
        assert_grad_or_zero("linear dw", g.param(wid).unwrap().data(), &finite_diff(&w64, H, |v| f(&x64, v, &b64)), 1e-3, 1e-6);
        assert_grad("linear db", g.param(bid).unwrap().data(), &finite_diff(&b64, H, |v| f(&x64, &w64, v)), 1e-3, 1e-6);
    }

    #[test]
    fn softmax_cross_entropy_gradients(n in 1usize..4, groups in 1usize..9, classes in 2usize..22, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let z: Vec<f32> = rand_vec(&mut rng, n * groups * classes).iter().map(|v| 3.0 * v).collect();
        let labels: Vec<u32> = (0..n * groups).map(|_| rng.below(classes as u64) as u32).collect();
        let store = ParamStore::new();
        let mut tape = Tape::new(&store);
        let zv = tape.input_requires_grad(Tensor::new(&[n, groups * classes], z.clone()).unwrap()).unwrap();
        let loss = tape.softmax_cross_entropy(zv, labels.clone(), groups, classes).unwrap();
        let g = tape.backward(loss).unwrap();
        let f = |z: &[f64]| {
            let mut probs = vec![0.0f64; z.len()];
            r::softmax_ce(n * groups, classes, z, &labels, &mut probs)
        };
        assert_grad("ce dz", g.input(zv).unwrap().data(), &finite_diff(&to_f64(&z), H, f), 1e-3, 1e-6);
    }
}

/// A small whole network, conv-BN-ReLU-pool-conv-BN-ReLU-flatten-linear, through the model's
/// own layers, every parameter and the input checked at once, with both losses. The convs have
/// no bias: BatchNorm's mean subtraction cancels it exactly, so its true gradient is 0. The
/// tape runs each ReLU's backward inside its batch norm's (fusion, the default) in the first
/// two cases and apart in the third.
#[test]
fn small_network_all_gradients() {
    use homnet_core::nn::{BatchNorm2d, Conv2d, Linear};
    for (seed, classification, fuse) in [(1u64, false, true), (2, true, true), (3, false, false)] {
        let mut rng = Rng::new(seed);
        let (n, c0, side, c1, c2, outs) = (3usize, 2usize, 6usize, 3usize, 4usize, 6usize);
        let mut store = ParamStore::new();
        let conv1 = Conv2d::new(&mut store, "conv1", c0, c1, 3, 1, 1, false, &mut rng).unwrap();
        let mut bn1 = BatchNorm2d::new(&mut store, "bn1", c1).unwrap();
        let conv2 = Conv2d::new(&mut store, "conv2", c1, c2, 3, 1, 1, false, &mut rng).unwrap();
        let mut bn2 = BatchNorm2d::new(&mut store, "bn2", c2).unwrap();
        let feat = c2 * (side / 2) * (side / 2);
        let fc = Linear::new(&mut store, "fc", feat, outs, true, &mut rng).unwrap();
        // Non-trivial gamma/beta and biases.
        for name in ["bn1.weight", "bn1.bias", "bn2.weight", "bn2.bias", "fc.bias"] {
            let id = store.find(name).unwrap();
            for v in store.get_mut(id).data_mut() {
                *v += rng.range(-0.5, 0.5);
            }
        }
        let x = rand_vec(&mut rng, n * c0 * side * side);
        let t = rand_vec(&mut rng, n * outs);
        let labels: Vec<u32> = (0..n * 2).map(|_| rng.below(3) as u32).collect();

        let mut tape = Tape::new(&store);
        tape.set_fusion(fuse);
        let xv = tape.input_requires_grad(Tensor::new(&[n, c0, side, side], x.clone()).unwrap()).unwrap();
        let mut h = conv1.forward(&mut tape, xv).unwrap();
        h = bn1.forward(&mut tape, h, true).unwrap();
        h = tape.relu(h).unwrap();
        h = tape.maxpool2(h).unwrap();
        h = conv2.forward(&mut tape, h).unwrap();
        h = bn2.forward(&mut tape, h, true).unwrap();
        h = tape.relu(h).unwrap();
        h = tape.flatten(h).unwrap();
        let y = fc.forward(&mut tape, h).unwrap();
        let loss = if classification {
            tape.softmax_cross_entropy(y, labels.clone(), 2, 3).unwrap()
        } else {
            tape.mse(y, Tensor::new(&[n, outs], t.clone()).unwrap()).unwrap()
        };
        let g = tape.backward(loss).unwrap();

        // The same network in f64 through the references; params in store order.
        let params: Vec<Vec<f64>> = store.iter().map(|(_, _, t)| to_f64(t.data())).collect();
        let names: Vec<String> = store.iter().map(|(_, n, _)| n.to_string()).collect();
        let idx = |name: &str| names.iter().position(|n| n == name).unwrap();
        let forward = |x: &[f64], p: &[Vec<f64>]| -> f64 {
            let s1 = ConvShape::new(n, c0, side, side, c1, 3, 3, 1, 1).unwrap();
            let mut a = vec![0.0; n * c1 * side * side];
            r::conv2d_forward(&s1, x, &p[idx("conv1.weight")], None, &mut a);
            let bn = |a: &[f64], ch: usize, hw: usize, gm: &[f64], bt: &[f64]| {
                let (mut m, mut v) = (vec![0.0; ch], vec![0.0; ch]);
                r::batch_stats(n, ch, hw, a, &mut m, &mut v);
                let mut y = vec![0.0; a.len()];
                r::batchnorm_apply(n, ch, hw, a, &m, &v, gm, bt, 1e-5, &mut y);
                y
            };
            let b = bn(&a, c1, side * side, &p[idx("bn1.weight")], &p[idx("bn1.bias")]);
            let mut rl = vec![0.0; b.len()];
            r::relu_forward(&b, &mut rl);
            let half = side / 2;
            let mut pl = vec![0.0; n * c1 * half * half];
            let mut am = vec![0u8; pl.len()];
            r::maxpool2_forward(n * c1, side, side, &rl, &mut pl, &mut am);
            let s2 = ConvShape::new(n, c1, half, half, c2, 3, 3, 1, 1).unwrap();
            let mut a2 = vec![0.0; n * c2 * half * half];
            r::conv2d_forward(&s2, &pl, &p[idx("conv2.weight")], None, &mut a2);
            let b2 = bn(&a2, c2, half * half, &p[idx("bn2.weight")], &p[idx("bn2.bias")]);
            let mut r2 = vec![0.0; b2.len()];
            r::relu_forward(&b2, &mut r2);
            let mut y = vec![0.0; n * outs];
            r::linear_forward(n, feat, outs, &r2, &p[idx("fc.weight")], Some(&p[idx("fc.bias")]), &mut y);
            if classification {
                let mut probs = vec![0.0; y.len()];
                r::softmax_ce(n * 2, 3, &y, &labels, &mut probs)
            } else {
                mse64(&y, &t)
            }
        };
        let x64 = to_f64(&x);
        assert_grad("net dx", g.input(xv).unwrap().data(), &finite_diff(&x64, H, |v| forward(v, &params)), 2e-3, 1e-6);
        for (i, name) in names.iter().enumerate() {
            let fd = finite_diff(&params[i], H, |v| {
                let mut p = params.clone();
                p[i] = v.to_vec();
                forward(&x64, &p)
            });
            let id = store.find(name).unwrap();
            assert_grad(&format!("net d{name}"), g.param(id).unwrap().data(), &fd, 2e-3, 1e-6);
        }
    }
}
