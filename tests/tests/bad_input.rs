//! Bad input is an error value naming the op and the problem, never a panic or a NaN.

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::kernels::nchw::{ElemGrad, GradOut};
use homnet_core::nn::Sgd;
use homnet_core::ops;
use homnet_core::{Error, Tensor};
use proptest::prelude::*;

fn t(shape: &[usize]) -> Tensor {
    Tensor::full(shape, 0.5).unwrap()
}

fn msg(e: Error) -> String {
    e.to_string()
}

#[test]
fn shape_mismatches_name_the_op_and_shapes() {
    let e = msg(ops::conv2d::forward(&t(&[1, 3, 8, 8]), &t(&[4, 2, 3, 3]), None, 1, 1).unwrap_err());
    assert!(e.starts_with("conv2d:") && e.contains("3 input channels") && e.contains("[4, 2, 3, 3]"), "{e}");
    let e = msg(ops::conv2d::forward(&t(&[1, 2, 8, 8]), &t(&[4, 2, 3, 3]), Some(&t(&[5])), 1, 1).unwrap_err());
    assert!(e.contains("bias") && e.contains("[5]"), "{e}");
    let e = msg(ops::conv2d::forward(&t(&[1, 2, 8]), &t(&[4, 2, 3, 3]), None, 1, 1).unwrap_err());
    assert!(e.contains("4-d NCHW") && e.contains("[1, 2, 8]"), "{e}");
    let e = msg(ops::linear::forward(&t(&[2, 10]), &t(&[3, 11]), None).unwrap_err());
    assert!(e.starts_with("linear:") && e.contains("[3, 11]"), "{e}");
    let e = msg(ops::batchnorm::forward_train(&t(&[2, 3, 4, 4]), &t(&[4]), &t(&[3]), 1e-5).unwrap_err());
    assert!(e.starts_with("batchnorm2d:") && e.contains("gamma"), "{e}");
    let e = msg(ops::loss::mse(&t(&[2, 8]), &t(&[2, 7])).unwrap_err());
    assert!(e.starts_with("mse_loss:"), "{e}");
    let e = msg(Tensor::new(&[2, 3], vec![0.0; 5]).unwrap_err());
    assert!(e.contains("6 elements") && e.contains("5 elements"), "{e}");
}

#[test]
fn empty_and_invalid_arguments() {
    assert!(matches!(ops::conv2d::forward(&t(&[0, 2, 8, 8]), &t(&[4, 2, 3, 3]), None, 1, 1), Err(Error::Empty { .. })));
    assert!(matches!(
        ops::conv2d::forward(&t(&[1, 2, 8, 8]), &t(&[4, 2, 3, 3]), None, 0, 1),
        Err(Error::InvalidArgument { .. })
    ));
    assert!(matches!(
        ops::conv2d::forward(&t(&[1, 2, 2, 2]), &t(&[4, 2, 5, 5]), None, 1, 0),
        Err(Error::InvalidArgument { .. })
    ));
    assert!(matches!(
        ops::batchnorm::forward_train(&t(&[0, 3, 4, 4]), &t(&[3]), &t(&[3]), 1e-5),
        Err(Error::Empty { .. })
    ));
    assert!(matches!(
        ops::batchnorm::forward_train(&t(&[1, 3, 4, 4]), &t(&[3]), &t(&[3]), 0.0),
        Err(Error::InvalidArgument { .. })
    ));
    assert!(matches!(ops::maxpool::forward(&t(&[1, 1, 1, 5])), Err(Error::InvalidArgument { .. })));
    assert!(ops::dropout::check_p(1.0).is_err() && ops::dropout::check_p(f32::NAN).is_err());
    // Batch-norm backward with statistics for the wrong number of channels.
    let stats = ops::batchnorm::Stats { mean: vec![0.0; 2], var: vec![1.0; 2] };
    let (x, g) = (t(&[1, 3, 4, 4]), t(&[3]));
    let (mut dx, mut dg, mut db) = (t(&[1, 3, 4, 4]), t(&[3]), t(&[3]));
    let apart = ElemGrad::Apart { dy: &x, dx: GradOut::Accumulate(&mut dx) };
    let e = ops::batchnorm::backward(&x, &g, None, &stats, 1e-5, true, None, apart, &mut dg, &mut db).unwrap_err();
    assert!(e.to_string().contains("statistics for 3 channels"), "{e}");
    let mut dy = t(&[1, 3, 4, 4]);
    assert!(ops::batchnorm::backward(
        &x,
        &g,
        None,
        &stats,
        1e-5,
        false,
        None,
        ElemGrad::InPlace(&mut dy),
        &mut dg,
        &mut db
    )
    .is_err());
    // Element-wise backward passes name a gradient of the wrong shape.
    let (y, mut wrong) = (t(&[1, 3, 4, 4]), t(&[1, 3, 4, 5]));
    let e = ops::relu::backward(&y, ElemGrad::InPlace(&mut wrong)).unwrap_err();
    assert!(e.to_string().contains("output gradient"), "{e}");
    let e = ops::relu::backward(&y, ElemGrad::Apart { dy: &y, dx: GradOut::Overwrite(&mut wrong) }).unwrap_err();
    assert!(e.to_string().contains("input gradient"), "{e}");
    let e = ops::dropout::backward(&[1.0; 3], ElemGrad::InPlace(&mut wrong)).unwrap_err();
    assert!(e.to_string().contains("mask of 60 elements"), "{e}");
    assert!(matches!(ops::loss::mse(&t(&[0, 8]), &t(&[0, 8])), Err(Error::Empty { .. })));
    let e = ops::loss::softmax_cross_entropy(&t(&[1, 6]), &[0, 3], 2, 3).unwrap_err();
    assert!(matches!(e, Error::Label { index: 1, label: 3, classes: 3, .. }), "{e}");
    assert!(ops::loss::softmax_cross_entropy(&t(&[1, 6]), &[0], 2, 3).is_err());
}

#[test]
fn nan_is_rejected_where_it_enters_and_leaves() {
    let mut x = t(&[1, 2, 4, 4]);
    x.data_mut()[5] = f32::NAN;
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let e = tape.input(x).unwrap_err();
    assert!(matches!(e, Error::NonFinite { index: 5, .. }) && e.to_string().contains("Tape::input"), "{e}");

    // A NaN parameter is named.
    let mut store = ParamStore::new();
    let mut w = t(&[2, 2, 3, 3]);
    w.data_mut()[3] = f32::INFINITY;
    let id = store.add("conv1.weight", w).unwrap();
    let mut tape = Tape::new(&store);
    let e = tape.param(id).unwrap_err();
    assert!(e.to_string().contains("conv1.weight"), "{e}");

    // A NaN target is rejected by the loss.
    let store = ParamStore::new();
    let mut tape = Tape::new(&store);
    let p = tape.input(t(&[2, 8])).unwrap();
    let mut target = t(&[2, 8]);
    target.data_mut()[0] = f32::NAN;
    assert!(tape.mse(p, target).is_err());

    // An overflowing forward gives an infinite loss: backward refuses it.
    let mut store = ParamStore::new();
    let id = store.add("w", Tensor::full(&[1, 4], 3e38).unwrap()).unwrap();
    let mut tape = Tape::new(&store);
    let x = tape.input(Tensor::full(&[1, 4], 3e38).unwrap()).unwrap();
    let wv = tape.param(id).unwrap();
    let y = tape.linear(x, wv, None).unwrap();
    let l = tape.mse(y, t(&[1, 1])).unwrap();
    let e = tape.backward(l).unwrap_err();
    assert!(matches!(e, Error::NonFinite { what: "loss", .. }), "{e}");
}

#[test]
fn sgd_refuses_non_finite_gradients_and_changes_nothing() {
    use homnet_core::autodiff::Gradients;
    let mut store = ParamStore::new();
    store.add("fc.bias", Tensor::full(&[3], 1.0).unwrap()).unwrap();
    store.add("fc.weight", Tensor::full(&[2, 2], 1.0).unwrap()).unwrap();
    let mut sgd = Sgd::new(&store, 0.9, 0.0).unwrap();
    let before = (store.clone(), sgd.clone());
    let mut bad = Tensor::full(&[2, 2], 0.1).unwrap();
    bad.data_mut()[2] = f32::NAN;
    let grads = Gradients::from_params(vec![Some(Tensor::full(&[3], 0.1).unwrap()), Some(bad)]);
    let e = sgd.step(&mut store, &grads, 0.01).unwrap_err();
    assert!(e.to_string().contains("fc.weight") && e.to_string().contains("index 2"), "{e}");
    assert_eq!((store.clone(), sgd.clone()), before, "nothing changed, not even the first parameter");
    let wrong = Gradients::from_params(vec![Some(Tensor::full(&[4], 0.1).unwrap()), None]);
    assert!(sgd.step(&mut store, &wrong, 0.01).is_err());
    assert!(Sgd::new(&store, 1.5, 0.0).is_err());
    assert!(sgd.step(&mut store, &Gradients::default(), f32::NAN).is_err());
    assert_eq!((store, sgd), before);
}

proptest! {
    #![proptest_config(homnet_tests::prop_config(200))]

    /// Arbitrary small shapes, strides and paddings: every op returns Ok or Err, never panics.
    #[test]
    fn arbitrary_shapes_never_panic(xs in proptest::collection::vec(0usize..5, 0..5),
                                    ws in proptest::collection::vec(0usize..5, 0..5),
                                    stride in 0usize..3, pad in 0usize..4) {
        let x = t(&xs);
        let w = t(&ws);
        let b = t(&ws[..ws.len().min(1)]);
        let _ = ops::conv2d::forward(&x, &w, Some(&b), stride, pad);
        let _ = ops::conv2d::forward(&x, &w, None, stride, pad);
        let _ = ops::linear::forward(&x, &w, Some(&b));
        let _ = ops::batchnorm::forward_train(&x, &w, &b, 1e-5);
        let _ = ops::maxpool::forward(&x);
        let _ = ops::loss::mse(&x, &w);
        let _ = ops::loss::softmax_cross_entropy(&x, &[0, 1], 2, 1);
        if let Ok(y) = ops::conv2d::forward(&x, &w, None, stride, pad) {
            let mut dw = Tensor::zeros(w.shape()).unwrap();
            let mut dx = Tensor::zeros(x.shape()).unwrap();
            prop_assert!(ops::conv2d::backward(&x, &w, stride, pad, &y, Some(GradOut::Accumulate(&mut dx)), &mut dw, None).is_ok());
            prop_assert!(ops::conv2d::backward(&x, &w, stride, pad, &x, Some(GradOut::Accumulate(&mut dx)), &mut dw, None).is_err() || x.shape() == y.shape());
        }
    }
}
