//! homnet against PyTorch on a small conv-BN-ReLU-pool-linear network (fixture made by
//! tests/fixtures/make_golden_torch.py; its torch version is recorded in the JSON): forward
//! output, loss, every parameter gradient, and weights plus BatchNorm running statistics after
//! 3 SGD-momentum steps, to 1e-4 relative.

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::nn::{BatchNorm2d, Conv2d, Linear, Sgd};
use homnet_core::{Rng, Tensor};
use serde_json::Value;

fn floats(v: &Value) -> Vec<f32> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number") as f32).collect()
}

/// |a - b| <= 1e-4 * (|b| + mean |b|) element-wise: relative to each value, with the tensor's
/// mean magnitude as the floor for elements near zero.
fn assert_rel(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    let mean = want.iter().map(|v| v.abs()).sum::<f32>() / want.len() as f32;
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        assert!((a - b).abs() <= 1e-4 * (b.abs() + mean), "{what}[{i}]: homnet {a} vs torch {b}");
    }
}

struct Net {
    conv: Conv2d,
    bn: BatchNorm2d,
    fc: Linear,
}

#[test]
fn matches_pytorch_forward_gradients_and_three_sgd_steps() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/golden_torch.json")).expect("fixture");
    let g: Value = serde_json::from_str(&text).expect("fixture JSON");
    assert!(g["torch_version"].as_str().is_some_and(|v| !v.is_empty()), "fixture records its torch version");
    let sh = &g["shapes"];
    let u = |k: &str| sh[k].as_u64().unwrap() as usize;
    let (n, c_in, side, c, out) = (u("n"), u("c_in"), u("side"), u("c"), u("out"));
    let feat = c * (side / 2) * (side / 2);

    let mut store = ParamStore::new();
    let mut rng = Rng::new(0);
    let mut net = Net {
        conv: Conv2d::new(&mut store, "conv", c_in, c, 3, 1, 1, false, &mut rng).unwrap(),
        bn: BatchNorm2d::new(&mut store, "bn", c).unwrap(),
        fc: Linear::new(&mut store, "fc", feat, out, true, &mut rng).unwrap(),
    };
    let init = &g["initial"];
    for (id, name, t) in store.clone().iter() {
        let v = floats(&init[name]);
        assert_eq!(v.len(), t.numel(), "{name}");
        *store.get_mut(id) = Tensor::new(t.shape(), v).unwrap();
    }
    net.bn.running.mean = floats(&init["bn.running_mean"]);
    net.bn.running.var = floats(&init["bn.running_var"]);

    let sgd_cfg = &g["sgd"];
    let lr = sgd_cfg["lr"].as_f64().unwrap() as f32;
    let mut sgd = Sgd::new(
        &store,
        sgd_cfg["momentum"].as_f64().unwrap() as f32,
        sgd_cfg["weight_decay"].as_f64().unwrap() as f32,
    )
    .unwrap();
    let steps = sgd_cfg["steps"].as_u64().unwrap() as usize;
    for step in 0..steps {
        let x = Tensor::new(&[n, c_in, side, side], floats(&g["inputs"][step])).unwrap();
        let t = Tensor::new(&[n, out], floats(&g["targets"][step])).unwrap();
        let grads = {
            let mut tape = Tape::new(&store);
            let xv = tape.input(x).unwrap();
            let mut h = net.conv.forward(&mut tape, xv).unwrap();
            h = net.bn.forward(&mut tape, h, true).unwrap();
            h = tape.relu(h).unwrap();
            h = tape.maxpool2(h).unwrap();
            h = tape.flatten(h).unwrap();
            let y = net.fc.forward(&mut tape, h).unwrap();
            let loss = tape.mse(y, t).unwrap();
            if step == 0 {
                assert_rel("output", tape.value(y).unwrap().data(), &floats(&g["output"]));
                assert_rel("loss", &[tape.scalar(loss).unwrap()], &[g["loss"].as_f64().unwrap() as f32]);
            }
            tape.backward(loss).unwrap()
        };
        if step == 0 {
            for (id, name, _) in store.iter() {
                assert_rel(&format!("grad {name}"), grads.param(id).unwrap().data(), &floats(&g["grads"][name]));
            }
        }
        sgd.step(&mut store, &grads, lr).unwrap();
    }
    let after = &g["after_steps"];
    for (_, name, t) in store.iter() {
        assert_rel(&format!("{name} after {steps} steps"), t.data(), &floats(&after[name]));
    }
    assert_rel("bn.running_mean", &net.bn.running.mean, &floats(&after["bn.running_mean"]));
    assert_rel("bn.running_var", &net.bn.running.var, &floats(&after["bn.running_var"]));
}
