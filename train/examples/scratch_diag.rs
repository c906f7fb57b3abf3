use homnet_core::autodiff::Tape;
use homnet_core::model::heads::regression_target;
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::nn::{ParamId, ParamStore};
use homnet_core::{Rng, Tensor};
use homnet_train::data::{load_dir, PairGenerator, Preset};
use homnet_train::trainer::input_tensor;
use std::sync::Arc;
fn main() {
    let dirs = vec!["/work/shared/data/bsds500/train".into()];
    let big = std::env::args().nth(8).as_deref() == Some("big");
    let (iw, ih, ps) = if big { (320, 240, 128) } else { (120, 90, 48) };
    let imgs = Arc::new(load_dir(&dirs, iw, ih).unwrap().0);
    let rho: f32 = std::env::args().nth(6).map(|a| a.parse().unwrap()).unwrap_or(3.0);
    let preset = Preset { name: "s", width: iw, height: ih, patch: ps, rho, pairs: 0 };
    let gen = PairGenerator::new(imgs, preset, 0, Default::default()).unwrap();
    let arch = std::env::args().nth(9).unwrap_or_default();
    let (convs, pools): (Vec<usize>, Vec<usize>) = if arch == "compact" {
        (vec![32, 32, 64, 64, 64, 64, 128, 128], vec![1, 2, 4, 6])
    } else if big {
        (vec![16, 16, 32, 32], vec![1, 2, 3, 4])
    } else {
        (vec![16, 16, 32, 32], vec![1, 2, 3])
    };
    let cfg = NetConfig {
        input: ps,
        convs,
        pool_after: pools,
        fc: if arch == "compact" { 128 } else { 64 },
        outputs: 8,
        dropout: std::env::args().nth(7).map(|a| a.parse().unwrap()).unwrap_or(0.0),
    };
    let mut store = ParamStore::new();
    let mut net = HomographyNet::new(cfg, &mut store, &mut Rng::new(1)).unwrap();
    let lr: f32 = std::env::args().nth(1).map(|a| a.parse().unwrap()).unwrap_or(1e-3);
    let opt_name = std::env::args().nth(3).unwrap_or("adam".into());
    let tscale: f32 = std::env::args().nth(4).map(|a| a.parse().unwrap()).unwrap_or(3.0);
    let iters: u64 = std::env::args().nth(5).map(|a| a.parse().unwrap()).unwrap_or(400);
    let mut adam = if opt_name == "adam" {
        homnet_core::nn::Optimizer::Adam(homnet_core::nn::Adam::new(&store, 0.9, 0.999, 1e-8, 0.0).unwrap())
    } else {
        homnet_core::nn::Optimizer::Sgd(homnet_core::nn::Sgd::new(&store, 0.9, 0.0).unwrap())
    };
    let mut acc = 0.0;
    for it in 0..iters {
        let pairs = gen.batch(1000 + it * 32, 32).unwrap();
        let x = input_tensor(&pairs, ps).unwrap();
        let mode = std::env::args().nth(2).unwrap_or_default();
        let t: Vec<f32> = if mode == "bright" {
            pairs
                .iter()
                .flat_map(|q| {
                    let m = q.a.iter().sum::<f32>() / q.a.len() as f32;
                    let mb = q.b[..ps * ps / 2].iter().sum::<f32>() / (ps * ps / 2) as f32;
                    [(m - 0.45) * 4.0, (mb - 0.45) * 4.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
                })
                .collect()
        } else {
            pairs.iter().flat_map(|q| q.offsets.map(|o| regression_target(o, tscale))).collect()
        };
        let mut tape = Tape::new(&store);
        let xv = tape.input(x).unwrap();
        let out = net.forward(&mut tape, xv, true, &Rng::new(2)).unwrap();
        let loss = tape.mse(out, Tensor::new(&[32, 8], t).unwrap()).unwrap();
        let l = tape.scalar(loss).unwrap();
        let g = tape.backward(loss).unwrap();
        adam.step(&mut store, &g, lr).unwrap();
        acc += l;
        if it % 100 == 99 {
            println!(
                "it {} loss {:.4} (normalised {:.4})",
                it + 1,
                acc / 100.0,
                acc / 100.0 * tscale * tscale / (rho * rho)
            );
            acc = 0.0;
        }
    }
    let pairs = gen.batch(0, 32).unwrap();
    let x = input_tensor(&pairs, ps).unwrap();
    let xd = x.data();
    let pp = ps * ps;
    // A vs B difference per sample
    let mut diff = 0.0f64;
    for n in 0..4 {
        for i in 0..pp {
            diff += (xd[n * 2 * pp + i] - xd[n * 2 * pp + pp + i]).abs() as f64;
        }
    }
    println!(
        "mean |A-B| over 4 samples {:.4}, x range {:?}",
        diff / (4 * pp) as f64,
        xd.iter().fold((f32::MAX, f32::MIN), |a, &b| (a.0.min(b), a.1.max(b)))
    );
    println!("offsets[0] {:?}", pairs[0].offsets);
    let t: Vec<f32> = pairs.iter().flat_map(|q| q.offsets.map(|o| regression_target(o, 3.0))).collect();
    let mut tape = Tape::new(&store);
    let xv = tape.input(x).unwrap();
    let out = net.forward(&mut tape, xv, true, &Rng::new(2)).unwrap();
    let o = tape.value(out).unwrap().clone();
    let loss = tape.mse(out, Tensor::new(&[32, 8], t).unwrap()).unwrap();
    let g = tape.backward(loss).unwrap();
    let od = o.data();
    let mean: f32 = od.iter().sum::<f32>() / od.len() as f32;
    let var: f32 = od.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / od.len() as f32;
    println!("output mean {mean:.4} var {var:.4}; first rows {:?} {:?}", &od[0..4], &od[8..12]);
    for (i, name, p) in store.iter() {
        let gn = g.param(i).map(|t| t.data().iter().map(|v| (v * v) as f64).sum::<f64>().sqrt()).unwrap_or(-1.0);
        let pn = p.data().iter().map(|v| (v * v) as f64).sum::<f64>().sqrt();
        println!("{name:<14} |p| {pn:10.4} |g| {gn:10.6}");
    }
    let _ = ParamId(0);
}
