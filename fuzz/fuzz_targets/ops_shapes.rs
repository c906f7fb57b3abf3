//! Every public op on arbitrary (small) shapes, strides, paddings and values, including NaN:
//! each call must return Ok or an Err, never panic.
#![no_main]

use homnet_core::autodiff::Tape;
use homnet_core::autodiff::ParamStore;
use homnet_core::ops;
use homnet_core::Tensor;
use libfuzzer_sys::fuzz_target;

fn tensor(bytes: &mut impl Iterator<Item = u8>, rank: usize) -> Tensor {
    let shape: Vec<usize> = (0..rank).map(|_| (bytes.next().unwrap_or(1) % 7) as usize).collect();
    let n: usize = shape.iter().product();
    let data = (0..n)
        .map(|_| match bytes.next().unwrap_or(0) {
            255 => f32::NAN,
            254 => f32::INFINITY,
            b => b as f32 / 16.0 - 8.0,
        })
        .collect();
    Tensor::new(&shape, data).expect("consistent by construction")
}

fuzz_target!(|data: &[u8]| {
    let mut it = data.iter().copied();
    let r1 = (it.next().unwrap_or(4) % 5) as usize;
    let r2 = (it.next().unwrap_or(4) % 5) as usize;
    let stride = (it.next().unwrap_or(1) % 4) as usize;
    let pad = (it.next().unwrap_or(1) % 4) as usize;
    let x = tensor(&mut it, r1);
    let w = tensor(&mut it, r2);
    let b = tensor(&mut it, 1);
    let _ = ops::conv2d::forward(&x, &w, Some(&b), stride, pad);
    let _ = ops::linear::forward(&x, &w, Some(&b));
    let _ = ops::batchnorm::forward_train(&x, &w, &b, 1e-5);
    let _ = ops::maxpool::forward(&x);
    let _ = ops::relu::forward(&x);
    let _ = ops::loss::mse(&x, &w);
    let labels: Vec<u32> = it.by_ref().take(8).map(u32::from).collect();
    let _ = ops::loss::softmax_cross_entropy(&x, &labels, 2, 3);
    if let Ok(y) = ops::conv2d::forward(&x, &w, None, stride, pad) {
        let mut dw = Tensor::zeros(w.shape()).unwrap();
        let _ = ops::conv2d::backward(&x, &w, stride, pad, &y, None, &mut dw, None);
    }
    // The tape rejects NaN inputs and non-finite losses with errors.
    let mut store = ParamStore::new();
    if let Ok(id) = store.add("w", w.clone()) {
        let mut tape = Tape::new(&store);
        if let (Ok(xv), Ok(wv)) = (tape.input(x.clone()), tape.param(id)) {
            if let Ok(y) = tape.conv2d(xv, wv, None, stride, pad) {
                if let Ok(r) = tape.relu(y) {
                    if let Ok(f) = tape.flatten(r) {
                        let target = Tensor::zeros(tape.value(f).unwrap().shape()).unwrap();
                        if let Ok(l) = tape.mse(f, target) {
                            let _ = tape.backward(l);
                        }
                    }
                }
            }
        }
    }
});
