//! Every fast kernel against its naive reference (kernels::reference) over random shapes,
//! including odd sizes, strides and paddings. Output buffers start poisoned with NaN where the
//! kernel overwrites, so an element it forgets to write fails the test.

use homnet_core::kernels::nchw::gemm::{sgemm_par_cols, sgemm_with, Backend};
use homnet_core::kernels::nchw::{
    avgpool, conv, depthwise, im2col, maxpool, norm, pointwise, ConvShape, ElemGrad, GradOut,
};
use homnet_core::kernels::reference as r;
use homnet_core::Rng;
use homnet_tests::{assert_close, rand_vec};
use proptest::prelude::*;

fn cfg() -> ProptestConfig {
    homnet_tests::prop_config(48)
}

proptest! {
    #![proptest_config(cfg())]

    #[test]
    fn gemm_all_backends_and_layouts(m in 1usize..70, n in 1usize..110, k in 1usize..300,
                                     ta in any::<bool>(), tb in any::<bool>(), acc in any::<bool>(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let a = rand_vec(&mut rng, m * k);
        let b = rand_vec(&mut rng, k * n);
        let (rsa, csa) = if ta { (1, m) } else { (k, 1) };
        let (rsb, csb) = if tb { (1, k) } else { (n, 1) };
        // C with a padded row stride to catch writes past a row.
        let rsc = n + 3;
        let c0: Vec<f32> = if acc { rand_vec(&mut rng, m * rsc) } else { vec![f32::NAN; m * rsc] };
        let mut want = c0.clone();
        r::gemm(m, n, k, &a, rsa, csa, &b, rsb, csb, &mut want, rsc, acc);
        let tol = 1e-5 * (k as f32).sqrt() * 4.0;
        for backend in Backend::ALL.into_iter().filter(|b| b.available()) {
            let mut got = c0.clone();
            sgemm_with(backend, m, n, k, &a, rsa, csa, &b, rsb, csb, &mut got, rsc, acc);
            for i in 0..m {
                assert_close(&format!("gemm {backend:?} row {i}"), &got[i * rsc..i * rsc + n], &want[i * rsc..i * rsc + n], tol, tol);
                // The padding between rows is never touched.
                for j in n..rsc {
                    prop_assert_eq!(got[i * rsc + j].to_bits(), c0[i * rsc + j].to_bits());
                }
            }
        }
    }

    #[test]
    fn gemm_parallel_splits_equal_single_call(m in 1usize..40, n in 1usize..300, k in 1usize..200, split in 1usize..64, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let a = rand_vec(&mut rng, m * k);
        let b = rand_vec(&mut rng, k * n);
        let mut one = vec![f32::NAN; m * n];
        homnet_core::kernels::nchw::gemm::sgemm(m, n, k, &a, k, 1, &b, n, 1, &mut one, n, false);
        let mut cols = vec![f32::NAN; m * n];
        sgemm_par_cols(m, n, k, &a, k, 1, &b, n, 1, &mut cols, n, false, split);
        homnet_tests::assert_bits_eq("par cols", &cols, &one);
    }

    /// The packed driver's three loop orders (all of A packed at once for a small A; one K block
    /// of A at a time for a long one; the general blocked order past 128 rows) against the
    /// reference, and against each other bit for bit: a row's sums are the same KC blocks in the
    /// same order whichever order ran (rows 0..64 of a 130-row product equal a 64-row product's).
    #[test]
    fn gemm_driver_orders_agree(n in 1usize..120, k in prop::sample::select(vec![7usize, 256, 300, 1100]),
                                acc in any::<bool>(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let (m_big, m_small) = (130, 64);
        let a = rand_vec(&mut rng, m_big * k);
        let b = rand_vec(&mut rng, k * n);
        let c0: Vec<f32> = if acc { rand_vec(&mut rng, m_big * n) } else { vec![f32::NAN; m_big * n] };
        let tol = 1e-5 * (k as f32).sqrt() * 4.0;
        for backend in Backend::ALL.into_iter().filter(|b| b.available() && *b != Backend::Portable) {
            let mut big = c0.clone();
            sgemm_with(backend, m_big, n, k, &a, k, 1, &b, n, 1, &mut big, n, acc);
            let mut small = c0[..m_small * n].to_vec();
            sgemm_with(backend, m_small, n, k, &a, k, 1, &b, n, 1, &mut small, n, acc);
            let mut want = c0.clone();
            r::gemm(m_big, n, k, &a, k, 1, &b, n, 1, &mut want, n, acc);
            assert_close(&format!("gemm {backend:?} m {m_big} k {k}"), &big, &want, tol, tol);
            homnet_tests::assert_bits_eq(&format!("gemm {backend:?} k {k}: small-m order vs general"), &small, &big[..m_small * n]);
        }
    }

    /// The direct weight-gradient kernel (same convs with rows of whole registers) through
    /// `conv2d_backward`, against the reference: borders, several row blocks, taps past the
    /// image's top and bottom.
    #[test]
    fn conv_weight_grad_direct(n in 1usize..3, c in prop::sample::select(vec![2usize, 4]), h in 1usize..70,
                               w in prop::sample::select(vec![64usize, 80, 128]), m in prop::sample::select(vec![4usize, 8]),
                               seed in any::<u64>()) {
        use homnet_core::kernels::nchw::weight_grad;
        let s = ConvShape::new(n, c, h, w, m, 3, 3, 1, 1).unwrap();
        prop_assert_eq!(weight_grad::eligible(&s), weight_grad::available());
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, m * s.k());
        let dy = rand_vec(&mut rng, n * m * s.pixels());
        let dw0 = rand_vec(&mut rng, wt.len());
        let (mut want, mut got) = (dw0.clone(), dw0.clone());
        r::conv2d_backward(&s, &x, &wt, &dy, None, &mut want, None);
        conv::conv2d_backward(&s, &x, &wt, &dy, None, &mut got, None);
        let tol = 2e-5 * ((n * s.pixels()) as f32).sqrt();
        assert_close("conv weight grad", &got, &want, tol, tol);
    }

    /// The Winograd routes (3x3 same convs with 16+ channels and rows of 16 or a multiple of 32 px:
    /// forward, input gradient, weight gradient) through `conv2d_forward` / `conv2d_backward`,
    /// against the reference: odd heights, blocks of tiles across rows, accumulation.
    #[test]
    fn conv_winograd_routes(n in 1usize..3, c in prop::sample::select(vec![16usize, 21]), h in 1usize..20,
                            w in prop::sample::select(vec![16usize, 32, 64]), m in prop::sample::select(vec![4usize, 8, 12]),
                            seed in any::<u64>()) {
        use homnet_core::kernels::nchw::winograd;
        let s = ConvShape::new(n, c, h, w, m, 3, 3, 1, 1).unwrap();
        prop_assert_eq!(winograd::eligible(&s), winograd::available());
        prop_assert_eq!(conv::route_name(&s, false), if winograd::available() { "winograd" } else { "gemm" });
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, m * s.k());
        let b = rand_vec(&mut rng, m);
        let mut want = vec![0.0; n * m * h * w];
        r::conv2d_forward(&s, &x, &wt, Some(&b), &mut want);
        let mut got = vec![f32::NAN; want.len()];
        conv::conv2d_forward(&s, &x, &wt, Some(&b), &mut got);
        let tol = 2e-5 * (s.k() as f32).sqrt();
        assert_close("winograd forward", &got, &want, tol, tol);
        let dy = rand_vec(&mut rng, want.len());
        let (dx0, dw0) = (rand_vec(&mut rng, x.len()), rand_vec(&mut rng, wt.len()));
        let (mut dx_r, mut dw_r) = (dx0.clone(), dw0.clone());
        r::conv2d_backward(&s, &x, &wt, &dy, Some(&mut dx_r), &mut dw_r, None);
        let (mut dx_f, mut dw_f) = (dx0.clone(), dw0.clone());
        conv::conv2d_backward(&s, &x, &wt, &dy, Some(GradOut::Accumulate(&mut dx_f)), &mut dw_f, None);
        assert_close("winograd dx", &dx_f, &dx_r, tol, tol);
        let tol = 2e-5 * ((n * s.pixels()) as f32).sqrt();
        assert_close("winograd dw", &dw_f, &dw_r, tol, tol);
    }

    #[test]
    fn conv_forward_and_backward(n in 1usize..4, c in 1usize..5, h in 1usize..11, w in 1usize..11, m in 1usize..7,
                                 kh in 1usize..4, kw in 1usize..4, stride in 1usize..3, pad in 0usize..3,
                                 bias in any::<bool>(), seed in any::<u64>()) {
        prop_assume!(pad < kh.max(kw) && h + 2 * pad >= kh && w + 2 * pad >= kw);
        let s = ConvShape::new(n, c, h, w, m, kh, kw, stride, pad).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, m * s.k());
        let b = rand_vec(&mut rng, m);
        let bo = if bias { Some(&b[..]) } else { None };
        let ylen = n * m * s.pixels();
        let mut want = vec![0.0; ylen];
        r::conv2d_forward(&s, &x, &wt, bo, &mut want);
        let mut got = vec![f32::NAN; ylen];
        conv::conv2d_forward(&s, &x, &wt, bo, &mut got);
        let tol = 2e-5 * (s.k() as f32).sqrt();
        assert_close("conv forward", &got, &want, tol, tol);

        let dy = rand_vec(&mut rng, ylen);
        // Gradients accumulate: start from non-zero buffers.
        let dx0 = rand_vec(&mut rng, x.len());
        let dw0 = rand_vec(&mut rng, wt.len());
        let db0 = rand_vec(&mut rng, m);
        let (mut dx_r, mut dw_r, mut db_r) = (dx0.clone(), dw0.clone(), db0.clone());
        r::conv2d_backward(&s, &x, &wt, &dy, Some(&mut dx_r), &mut dw_r, Some(&mut db_r));
        let (mut dx_f, mut dw_f, mut db_f) = (dx0.clone(), dw0.clone(), db0.clone());
        conv::conv2d_backward(&s, &x, &wt, &dy, Some(GradOut::Accumulate(&mut dx_f)), &mut dw_f, Some(&mut db_f));
        let tol = 2e-5 * ((n * s.pixels()) as f32).sqrt().max(4.0);
        assert_close("conv dx", &dx_f, &dx_r, tol, tol);
        assert_close("conv dw", &dw_f, &dw_r, tol, tol);
        assert_close("conv db", &db_f, &db_r, tol, tol);
        // Overwrite mode: a NaN-poisoned dx comes out as the gradient from zero.
        let mut dx_zero = vec![0.0; x.len()];
        r::conv2d_backward(&s, &x, &wt, &dy, Some(&mut dx_zero), &mut dw0.clone(), None);
        let mut dx_over = vec![f32::NAN; x.len()];
        conv::conv2d_backward(&s, &x, &wt, &dy, Some(GradOut::Overwrite(&mut dx_over)), &mut dw0.clone(), None);
        assert_close("conv dx overwrite", &dx_over, &dx_zero, tol, tol);
        // Without dx / db the weight gradient is the same.
        let mut dw_only = dw0.clone();
        conv::conv2d_backward(&s, &x, &wt, &dy, None, &mut dw_only, None);
        homnet_tests::assert_bits_eq("conv dw without dx", &dw_only, &dw_f);
    }

    #[test]
    fn depthwise_forward_and_backward(n in 1usize..4, c in 1usize..6, h in 1usize..12, w in prop_oneof![1usize..12, prop::sample::select(vec![32usize, 65])],
                                      k in prop::sample::select(vec![1usize, 3, 5]), stride in 1usize..3, pad in 0usize..3,
                                      bias in any::<bool>(), seed in any::<u64>()) {
        prop_assume!(pad < k && h + 2 * pad >= k && w + 2 * pad >= k);
        let s = ConvShape::new(n, c, h, w, c, k, k, stride, pad).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * c * h * w);
        let wt = rand_vec(&mut rng, c * k * k);
        let b = rand_vec(&mut rng, c);
        let bo = if bias { Some(&b[..]) } else { None };
        let ylen = n * c * s.pixels();
        let mut want = vec![0.0; ylen];
        r::depthwise_forward(&s, &x, &wt, bo, &mut want);
        let mut got = vec![f32::NAN; ylen];
        depthwise::depthwise_forward(&s, &x, &wt, bo, &mut got);
        assert_close("depthwise forward", &got, &want, 1e-5, 1e-5);

        let dy = rand_vec(&mut rng, ylen);
        let (dx0, dw0, db0) = (rand_vec(&mut rng, x.len()), rand_vec(&mut rng, wt.len()), rand_vec(&mut rng, c));
        let (mut dx_r, mut dw_r, mut db_r) = (dx0.clone(), dw0.clone(), db0.clone());
        r::depthwise_backward(&s, &x, &wt, &dy, Some(&mut dx_r), &mut dw_r, Some(&mut db_r));
        let (mut dx_f, mut dw_f, mut db_f) = (dx0.clone(), dw0.clone(), db0.clone());
        depthwise::depthwise_backward(&s, &x, &wt, &dy, Some(GradOut::Accumulate(&mut dx_f)), &mut dw_f, Some(&mut db_f));
        let tol = 2e-5 * ((n * s.pixels()) as f32).sqrt().max(4.0);
        assert_close("depthwise dx", &dx_f, &dx_r, tol, tol);
        assert_close("depthwise dw", &dw_f, &dw_r, tol, tol);
        assert_close("depthwise db", &db_f, &db_r, tol, tol);
        let mut dx_zero = vec![0.0; x.len()];
        r::depthwise_backward(&s, &x, &wt, &dy, Some(&mut dx_zero), &mut dw0.clone(), None);
        let mut dx_over = vec![f32::NAN; x.len()];
        depthwise::depthwise_backward(&s, &x, &wt, &dy, Some(GradOut::Overwrite(&mut dx_over)), &mut dw0.clone(), None);
        assert_close("depthwise dx overwrite", &dx_over, &dx_zero, tol, tol);
    }

    #[test]
    fn global_avg_pool_forward_and_backward(planes in 1usize..9, hw in 1usize..300, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, planes * hw);
        let (mut want, mut got) = (vec![0.0; planes], vec![f32::NAN; planes]);
        r::global_avg_pool_forward(planes, hw, &x, &mut want);
        avgpool::global_avg_pool_forward(planes, hw, &x, &mut got);
        assert_close("gap forward", &got, &want, 1e-6, 1e-6);
        let dy = rand_vec(&mut rng, planes);
        let dx0 = rand_vec(&mut rng, x.len());
        let (mut dx_r, mut dx_f) = (dx0.clone(), dx0.clone());
        r::global_avg_pool_backward(planes, hw, &dy, &mut dx_r);
        avgpool::global_avg_pool_backward(planes, hw, &dy, GradOut::Accumulate(&mut dx_f));
        assert_close("gap dx", &dx_f, &dx_r, 1e-6, 1e-6);
        let mut zero = vec![0.0; x.len()];
        r::global_avg_pool_backward(planes, hw, &dy, &mut zero);
        let mut over = vec![f32::NAN; x.len()];
        avgpool::global_avg_pool_backward(planes, hw, &dy, GradOut::Overwrite(&mut over));
        assert_close("gap dx overwrite", &over, &zero, 1e-6, 1e-6);
    }

    #[test]
    fn im2col_and_col2im_are_adjoint(c in 1usize..4, h in 1usize..9, w in 1usize..9, k in 1usize..4, stride in 1usize..3, pad in 0usize..3, seed in any::<u64>()) {
        prop_assume!(pad < k && h + 2 * pad >= k && w + 2 * pad >= k);
        let s = ConvShape::new(1, c, h, w, 1, k, k, stride, pad).unwrap();
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, c * h * w);
        let y = rand_vec(&mut rng, s.k() * s.pixels());
        let mut col = vec![f32::NAN; y.len()];
        im2col::im2col(&s, &x, &mut col);
        let mut back = vec![0.0; x.len()];
        im2col::col2im(&s, &y, &mut back);
        let lhs: f64 = col.iter().zip(&y).map(|(a, b)| *a as f64 * *b as f64).sum();
        let rhs: f64 = x.iter().zip(&back).map(|(a, b)| *a as f64 * *b as f64).sum();
        prop_assert!((lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()), "{} vs {}", lhs, rhs);
    }

    #[test]
    fn batchnorm_train_and_eval(n in 1usize..5, c in 1usize..6, hw in 1usize..40, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let x: Vec<f32> = rand_vec(&mut rng, n * c * hw).iter().map(|v| 3.0 * v + 0.5).collect();
        let gamma = rand_vec(&mut rng, c);
        let beta = rand_vec(&mut rng, c);
        let eps = 1e-5;
        let (mut mr, mut vr) = (vec![0.0; c], vec![0.0; c]);
        r::batch_stats(n, c, hw, &x, &mut mr, &mut vr);
        let (mut mf, mut vf) = (vec![f32::NAN; c], vec![f32::NAN; c]);
        norm::batch_stats(n, c, hw, &x, &mut mf, &mut vf);
        assert_close("bn mean", &mf, &mr, 1e-6, 1e-5);
        assert_close("bn var", &vf, &vr, 1e-6, 1e-5);
        let mut yr = vec![0.0; x.len()];
        r::batchnorm_apply(n, c, hw, &x, &mr, &vr, &gamma, &beta, eps, &mut yr);
        let mut yf = vec![f32::NAN; x.len()];
        norm::batchnorm_apply(n, c, hw, &x, &mf, &vf, &gamma, &beta, eps, &mut yf);
        assert_close("bn apply", &yf, &yr, 1e-4, 1e-4);
        let dy = rand_vec(&mut rng, x.len());
        for training in [true, false] {
            let dx0 = rand_vec(&mut rng, x.len());
            let (mut dxr, mut dgr, mut dbr) = (dx0.clone(), vec![0.5; c], vec![-0.5; c]);
            let (mut dxf, mut dgf, mut dbf) = (dx0.clone(), vec![0.5; c], vec![-0.5; c]);
            let bn = |grad: ElemGrad<'_, [f32]>, dg: &mut [f32], db: &mut [f32]| {
                norm::batchnorm_backward(training, n, c, hw, &x, &mr, &vr, &gamma, eps, grad, dg, db)
            };
            if training {
                r::batchnorm_train_backward(n, c, hw, &x, &mr, &vr, &gamma, eps, &dy, &mut dxr, &mut dgr, &mut dbr);
            } else {
                r::batchnorm_eval_backward(n, c, hw, &x, &mr, &vr, &gamma, eps, &dy, &mut dxr, &mut dgr, &mut dbr);
            }
            bn(ElemGrad::Apart { dy: &dy, dx: GradOut::Accumulate(&mut dxf) }, &mut dgf, &mut dbf);
            // The other two modes store the same values as a `+=` into zeros.
            let mut zeros = vec![0.0; x.len()];
            bn(ElemGrad::Apart { dy: &dy, dx: GradOut::Accumulate(&mut zeros) }, &mut vec![0.0; c], &mut vec![0.0; c]);
            let mut over = vec![f32::NAN; x.len()];
            bn(ElemGrad::Apart { dy: &dy, dx: GradOut::Overwrite(&mut over) }, &mut vec![0.0; c], &mut vec![0.0; c]);
            let mut inplace = dy.clone();
            let (mut dg_in, mut db_in) = (vec![0.5; c], vec![-0.5; c]);
            bn(ElemGrad::InPlace(&mut inplace), &mut dg_in, &mut db_in);
            assert_same_values("bn dx overwrite", &over, &zeros);
            assert_same_values("bn dx in place", &inplace, &zeros);
            homnet_tests::assert_bits_eq("bn dgamma in place", &dg_in, &dgf);
            homnet_tests::assert_bits_eq("bn dbeta in place", &db_in, &dbf);
            // With a single element per channel the variance is 0 and 1/sqrt(eps) amplifies
            // rounding; tolerances scale with that gain.
            let gain = vr.iter().map(|v| 1.0 / (v + eps).sqrt()).fold(1.0f32, f32::max);
            let tol = 1e-4 * gain;
            assert_close("bn dx", &dxf, &dxr, tol, 1e-3);
            assert_close("bn dgamma", &dgf, &dgr, 1e-4 * (n * hw) as f32, 1e-4);
            assert_close("bn dbeta", &dbf, &dbr, 1e-4 * (n * hw) as f32, 1e-4);
        }
    }

    /// Batch norm's backward through the ReLU that read its output (the tape's fusion) equals
    /// ReLU's backward followed by batch norm's, bit for bit, in every mode; hw up to 40 covers
    /// whole 8-lane chunks and remainders.
    #[test]
    fn batchnorm_relu_backward_equals_relu_then_batchnorm(n in 1usize..4, c in 1usize..5, hw in 1usize..40, training in any::<bool>(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let x: Vec<f32> = rand_vec(&mut rng, n * c * hw).iter().map(|v| 2.0 * v + 0.3).collect();
        let gamma: Vec<f32> = rand_vec(&mut rng, c).iter().map(|v| v + 0.2).collect();
        let beta = rand_vec(&mut rng, c);
        let eps = 1e-5;
        let (mut mean, mut var) = (vec![0.0; c], vec![0.0; c]);
        norm::batch_stats(n, c, hw, &x, &mut mean, &mut var);
        let mut y = vec![0.0; x.len()];
        norm::batchnorm_apply(n, c, hw, &x, &mean, &var, &gamma, &beta, eps, &mut y);
        let mut out = vec![0.0; x.len()];
        pointwise::relu_forward(&y, &mut out);
        let dy = rand_vec(&mut rng, x.len());
        // The two backwards one after the other.
        let mut gated = dy.clone();
        pointwise::relu_backward(&out, ElemGrad::InPlace(&mut gated));
        let dx0 = rand_vec(&mut rng, x.len());
        let (mut dx_two, mut dg_two, mut db_two) = (dx0.clone(), vec![0.5; c], vec![-0.5; c]);
        norm::batchnorm_backward(training, n, c, hw, &x, &mean, &var, &gamma, eps,
            ElemGrad::Apart { dy: &gated, dx: GradOut::Accumulate(&mut dx_two) }, &mut dg_two, &mut db_two);
        let fused = |grad: ElemGrad<'_, [f32]>, dg: &mut [f32], db: &mut [f32]| {
            norm::batchnorm_backward_with(training, None, Some(&beta), n, c, hw, &x, &mean, &var, &gamma, eps, grad, dg, db)
        };
        let (mut dx, mut dg, mut db) = (dx0.clone(), vec![0.5; c], vec![-0.5; c]);
        fused(ElemGrad::Apart { dy: &dy, dx: GradOut::Accumulate(&mut dx) }, &mut dg, &mut db);
        homnet_tests::assert_bits_eq("dx accumulated", &dx, &dx_two);
        homnet_tests::assert_bits_eq("dgamma", &dg, &dg_two);
        homnet_tests::assert_bits_eq("dbeta", &db, &db_two);
        let mut inplace = dy.clone();
        let mut gated_inplace = gated.clone();
        norm::batchnorm_backward(training, n, c, hw, &x, &mean, &var, &gamma, eps,
            ElemGrad::InPlace(&mut gated_inplace), &mut vec![0.0; c], &mut vec![0.0; c]);
        fused(ElemGrad::InPlace(&mut inplace), &mut vec![0.0; c], &mut vec![0.0; c]);
        homnet_tests::assert_bits_eq("dx in place", &inplace, &gated_inplace);
        let mut over = vec![f32::NAN; x.len()];
        fused(ElemGrad::Apart { dy: &dy, dx: GradOut::Overwrite(&mut over) }, &mut vec![0.0; c], &mut vec![0.0; c]);
        homnet_tests::assert_bits_eq("dx overwrite", &over, &gated_inplace);
    }

    #[test]
    fn maxpool_forward_backward(planes in 1usize..6, h in 2usize..13, w in prop_oneof![2usize..13, prop::sample::select(vec![32usize, 64, 96])], ties in any::<bool>(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        // With `ties`, values are drawn from a tiny set so equal maxima are common.
        let x: Vec<f32> = (0..planes * h * w).map(|_| if ties { rng.below(3) as f32 } else { rng.range(-1.0, 1.0) }).collect();
        let olen = planes * (h / 2) * (w / 2);
        let (mut yr, mut ar) = (vec![0.0; olen], vec![0u8; olen]);
        r::maxpool2_forward(planes, h, w, &x, &mut yr, &mut ar);
        let (mut yf, mut af) = (vec![f32::NAN; olen], vec![9u8; olen]);
        maxpool::maxpool2_forward(planes, h, w, &x, &mut yf, &mut af);
        homnet_tests::assert_bits_eq("pool y", &yf, &yr);
        prop_assert_eq!(&af, &ar);
        let dy = rand_vec(&mut rng, olen);
        let mut dxr = vec![0.25; x.len()];
        r::maxpool2_backward(planes, h, w, &ar, &dy, &mut dxr);
        let mut dxf = vec![0.25; x.len()];
        maxpool::maxpool2_backward(planes, h, w, &af, &dy, GradOut::Accumulate(&mut dxf));
        homnet_tests::assert_bits_eq("pool dx", &dxf, &dxr);
        let mut from_zero = vec![0.0; x.len()];
        r::maxpool2_backward(planes, h, w, &ar, &dy, &mut from_zero);
        let mut over = vec![f32::NAN; x.len()];
        maxpool::maxpool2_backward(planes, h, w, &af, &dy, GradOut::Overwrite(&mut over));
        homnet_tests::assert_bits_eq("pool dx overwrite", &over, &from_zero);
    }

    #[test]
    fn linear_forward_backward(n in 1usize..9, i in 1usize..300, o in 1usize..200, seed in any::<u64>()) {
        use homnet_core::{ops::linear, Tensor};
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, n * i);
        let w = rand_vec(&mut rng, o * i);
        let b = rand_vec(&mut rng, o);
        let mut yr = vec![0.0; n * o];
        r::linear_forward(n, i, o, &x, &w, Some(&b), &mut yr);
        let (xt, wt, bt) = (Tensor::new(&[n, i], x.clone()).unwrap(), Tensor::new(&[o, i], w.clone()).unwrap(), Tensor::new(&[o], b.clone()).unwrap());
        let yf = linear::forward(&xt, &wt, Some(&bt)).unwrap();
        let tol = 2e-5 * (i as f32).sqrt();
        assert_close("linear y", yf.data(), &yr, tol, tol);
        let dy = rand_vec(&mut rng, n * o);
        let (mut dxr, mut dwr, mut dbr) = (vec![0.1; n * i], vec![0.2; o * i], vec![0.3; o]);
        r::linear_backward(n, i, o, &x, &w, &dy, Some(&mut dxr), &mut dwr, Some(&mut dbr));
        let mut dxf = Tensor::full(&[n, i], 0.1).unwrap();
        let mut dwf = Tensor::full(&[o, i], 0.2).unwrap();
        let mut dbf = Tensor::full(&[o], 0.3).unwrap();
        let dyt = Tensor::new(&[n, o], dy).unwrap();
        linear::backward(&xt, &wt, &dyt, Some(&mut dxf), &mut dwf, Some(&mut dbf)).unwrap();
        let tol = 2e-5 * ((i.max(o).max(n)) as f32).sqrt();
        assert_close("linear dx", dxf.data(), &dxr, tol, tol);
        assert_close("linear dw", dwf.data(), &dwr, tol, tol);
        assert_close("linear db", dbf.data(), &dbr, tol, tol);
    }

    #[test]
    fn relu_and_dropout(len in 1usize..40000, p in 0.0f32..0.9, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let x = rand_vec(&mut rng, len);
        let (mut yr, mut yf) = (vec![0.0; len], vec![f32::NAN; len]);
        r::relu_forward(&x, &mut yr);
        pointwise::relu_forward(&x, &mut yf);
        homnet_tests::assert_bits_eq("relu y", &yf, &yr);
        let dy = rand_vec(&mut rng, len);
        let (mut dr, mut df) = (vec![0.5; len], vec![0.5; len]);
        r::relu_backward(&yr, &dy, &mut dr);
        pointwise::relu_backward(&yf, ElemGrad::Apart { dy: &dy, dx: GradOut::Accumulate(&mut df) });
        homnet_tests::assert_bits_eq("relu dx", &df, &dr);
        let mut zeros = vec![0.0; len];
        r::relu_backward(&yr, &dy, &mut zeros);
        let mut over = vec![f32::NAN; len];
        pointwise::relu_backward(&yf, ElemGrad::Apart { dy: &dy, dx: GradOut::Overwrite(&mut over) });
        assert_same_values("relu dx overwrite", &over, &zeros);
        let mut inplace = dy.clone();
        pointwise::relu_backward(&yf, ElemGrad::InPlace(&mut inplace));
        assert_same_values("relu dx in place", &inplace, &zeros);

        let mut mask = vec![f32::NAN; len];
        pointwise::dropout_mask(p, &rng, &mut mask);
        let scale = 1.0 / (1.0 - p);
        prop_assert!(mask.iter().all(|&m| m == 0.0 || m == scale));
        let (mut dr_, mut df_) = (vec![0.0; len], vec![f32::NAN; len]);
        r::dropout_apply(&x, &mask, &mut dr_);
        pointwise::mul_mask(&x, &mask, &mut df_);
        homnet_tests::assert_bits_eq("dropout y", &df_, &dr_);
        // Backward: dx = dy * mask in each mode (the reference's forward is the same product).
        let mut want = vec![0.0; len];
        r::dropout_apply(&dy, &mask, &mut want);
        let mut acc = vec![0.0; len];
        pointwise::mask_backward(&mask, ElemGrad::Apart { dy: &dy, dx: GradOut::Accumulate(&mut acc) });
        assert_same_values("dropout dx accumulate", &acc, &want);
        let mut inplace = dy.clone();
        pointwise::mask_backward(&mask, ElemGrad::InPlace(&mut inplace));
        assert_same_values("dropout dx in place", &inplace, &want);
    }
}

#[test]
fn dropout_keeps_the_right_fraction() {
    let rng = Rng::new(3);
    let mut mask = vec![0.0; 200_000];
    pointwise::dropout_mask(0.5, &rng, &mut mask);
    let kept = mask.iter().filter(|&&m| m > 0.0).count() as f64 / mask.len() as f64;
    assert!((kept - 0.5).abs() < 0.005, "kept {kept}");
    // The mask is a pure function of the generator.
    let mut again = vec![0.0; 200_000];
    pointwise::dropout_mask(0.5, &rng, &mut again);
    assert_eq!(mask, again);
}

#[test]
fn which_backends_ran() {
    // Printed so a CI log shows which GEMM kernels the tests above really exercised.
    let ran: Vec<_> = Backend::ALL.into_iter().filter(|b| b.available()).collect();
    println!("GEMM backends tested on this CPU: {ran:?} (fastest: {:?})", homnet_core::kernels::nchw::gemm::backend());
    assert!(ran.contains(&Backend::Portable));
}

/// The paper's layer shapes at batch 2, fast vs reference: the real im2col sizes and the
/// AVX-512 kernel's full tiles and edges.
#[test]
fn conv_on_homographynet_shapes() {
    let mut rng = Rng::new(11);
    for &(c, m, hw) in &[(2usize, 64usize, 32usize), (64, 64, 16), (64, 128, 8), (128, 128, 8)] {
        let s = ConvShape::new(2, c, hw, hw, m, 3, 3, 1, 1).unwrap();
        let x = rand_vec(&mut rng, 2 * c * hw * hw);
        let w = rand_vec(&mut rng, m * s.k());
        let b = rand_vec(&mut rng, m);
        let mut want = vec![0.0; 2 * m * hw * hw];
        r::conv2d_forward(&s, &x, &w, Some(&b), &mut want);
        let mut got = vec![f32::NAN; want.len()];
        conv::conv2d_forward(&s, &x, &w, Some(&b), &mut got);
        let tol = 2e-5 * (s.k() as f32).sqrt();
        assert_close("conv paper shape", &got, &want, tol, tol);
    }
}

/// The SMLAD pointwise kernel (`quads_int8`, its instructions emulated in plain Rust here, the
/// same indexing as on the board) against the int8 dot-product reference on zero-padded
/// columns: any pixel count (groups of 4 and a partial last group), `k` not a multiple of 4,
/// pixels `stride` apart, weight padding past `k` that must meet zeros; outputs start poisoned.
#[test]
fn smlad_pointwise_kernel_equals_the_int8_reference() {
    use homnet_core::kernels::nhwc::dots_int8::dots_reference;
    use homnet_core::kernels::nhwc::quads_int8::{expand, scratch_len, self_check, sums};
    assert_eq!(self_check(), Ok(()));
    let mut rng = Rng::new(5);
    let byte = |rng: &mut Rng| match rng.below(6) {
        0 => 127i8,
        1 => -127,
        _ => (rng.below(255) as i32 - 127) as i8,
    };
    for &(rows, n, k, stride) in &[
        (1usize, 1usize, 1usize, 1usize),
        (3, 4, 16, 16),
        (5, 7, 18, 32),
        (2, 5, 64, 64),
        (4, 9, 33, 40),
        (16, 64, 16, 16),
        (7, 3, 256, 256),
    ] {
        let kp = k.next_multiple_of(32);
        let w: Vec<i8> = (0..rows * kp).map(|_| byte(&mut rng)).collect();
        let x: Vec<i8> = (0..n * stride).map(|_| byte(&mut rng)).collect();
        let mut padded = vec![0i8; n * kp];
        let mut wz = w.clone();
        for j in 0..n {
            padded[j * kp..j * kp + k].copy_from_slice(&x[j * stride..j * stride + k]);
        }
        for r in 0..rows {
            wz[r * kp + k..(r + 1) * kp].fill(0);
        }
        let mut want = vec![0i32; rows * n];
        dots_reference(&wz, rows, &padded, n, kp, &mut want);
        let mut s = vec![0xDEAD_BEEF_DEAD_BEEFu64; scratch_len(n, k)];
        expand(&x, stride, k, n, &mut s);
        let mut got = vec![i32::MIN; rows * n];
        sums(&w, rows, kp, k, &s, n, &mut got);
        assert_eq!(got, want, "{rows} rows, {n} pixels, k {k}, stride {stride}");
    }
}

/// The SMLABB/SMLATT depthwise kernel (`depthwise_int8::row_sums`, its instructions emulated in
/// plain Rust here) against the plain 3x3 depthwise sum with padding 1, stride 1 and 2, odd and
/// even sides, every output row (the borders' skipped taps), its taps in the grouped layout;
/// the outputs start poisoned.
#[test]
fn smlad_depthwise_kernel_equals_the_int8_reference() {
    use homnet_core::kernels::nhwc::depthwise_int8::{grouped_index, reference_sum, row_sums, self_check};
    assert_eq!(self_check(), Ok(()));
    let mut rng = Rng::new(13);
    for &(si, c, stride) in &[(1usize, 4usize, 1usize), (5, 8, 1), (6, 4, 2), (7, 12, 2), (16, 32, 1), (8, 256, 2)] {
        let so = si.div_ceil(stride);
        let byte = |rng: &mut Rng| (rng.below(255) as i32 - 127) as i8;
        let x: Vec<i8> = (0..si * si * c).map(|_| byte(&mut rng)).collect();
        let taps: Vec<i8> = (0..9 * c).map(|_| byte(&mut rng)).collect();
        let bias: Vec<i32> = (0..c).map(|_| rng.below(20001) as i32 - 10000).collect();
        // The kernel's layout: 4 channels' 9 taps together.
        let mut grouped = vec![0i8; 9 * c];
        for ch in 0..c {
            for k in 0..9 {
                grouped[grouped_index(k, ch)] = taps[k * c + ch];
            }
        }
        for oy in 0..so {
            let mut got = vec![i32::MIN; so * c];
            row_sums(&x, si, c, stride, &grouped, &bias, oy, so, &mut got);
            for ox in 0..so {
                for ch in 0..c {
                    let want = bias[ch] + reference_sum(&x, si, c, stride, &taps, (oy, ox, ch));
                    assert_eq!(
                        got[ox * c + ch],
                        want,
                        "side {si}, {c} channels, stride {stride}, pixel ({oy}, {ox}), channel {ch}"
                    );
                }
            }
        }
    }
}

/// The 32-bit requantisation of the Arm cores (`requantize_relu_narrow`: the product's high word
/// alone for shifts of 33 or more) gives `requantize`'s bits for every shift 1..=62, multipliers
/// from 0 to 2^31 - 1 and sums from i32::MIN to i32::MAX (the bias add saturating), checked on
/// the host where both run; with every shift at 33 or more it takes its channel-by-channel loop.
#[test]
fn narrow_requantisation_equals_the_reference_for_every_shift() {
    use homnet_core::kernels::nhwc::dots_int8::{requantize, requantize_relu_narrow};
    use homnet_core::kernels::nhwc::requant::Requant;
    let mut rng = Rng::new(9);
    let c = 62;
    for round in 0..200 {
        let rq: Vec<Requant> = (0..c)
            .map(|i| {
                let multiplier = match (round + i) % 4 {
                    0 => i32::MAX,
                    1 => 0,
                    _ => (rng.next_u64() >> 33) as i32,
                };
                // Every other round, shifts 33..=62 only (the channel-by-channel loop); else
                // one channel per shift 1..=62.
                let shift = if round % 2 == 1 { 33 + (i as u32 % 30) } else { 1 + i as u32 };
                Requant { multiplier, shift }
            })
            .collect();
        let bias: Vec<i32> = (0..c).map(|_| (rng.next_u64() as i32) >> (rng.below(32) as u32)).collect();
        let acc: Vec<i32> = (0..4 * c)
            .map(|j| match j % 7 {
                0 => i32::MAX,
                1 => i32::MIN,
                _ => (rng.next_u64() as i32) >> (rng.below(32) as u32),
            })
            .collect();
        let mut want = vec![0i8; acc.len()];
        for (a, o) in acc.chunks_exact(c).zip(want.chunks_exact_mut(c)) {
            requantize(a, &bias, &rq, true, o);
        }
        let mut got = vec![-1i8; acc.len()];
        requantize_relu_narrow(&acc, c, &bias, &rq, &mut got);
        assert_eq!(got, want, "round {round}");
    }
}

/// Equal as numbers (so 0.0 and -0.0 agree: a `+=` into +0.0 turns a -0.0 into +0.0, a store
/// keeps it), no NaN anywhere.
fn assert_same_values(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!(a == b, "{what}: element {i}: {a} against {b}");
    }
}
