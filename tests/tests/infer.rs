//! The forward-only engine: its f32 path equals the training graph's eval-mode forward; its
//! int8 path is the same bits with the AVX2 and the portable kernels and stays close to f32;
//! the memory plan never lets live buffers overlap; the no_std readers refuse bad files.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::{ConvKernel, Int8Model, Kernels};
use homnet_core::infer::plan::conv_geometry;
use homnet_core::infer::{f32 as engine_f32, int8, Plan, Precision};
use homnet_core::kernels::nhwc::winograd_f32;
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use homnet_core::Rng;
use std::collections::BTreeMap;

mod support;
use support::{bits, graph_forward, random_model};

fn small() -> NetConfig {
    NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 32,
        convs: Widths::of(&[8, 8, 16, 16]),
        pool_after: Widths::of(&[1, 3]),
        fc: 24,
        outputs: 8,
        dropout: 0.5,
    }
}

fn inputs(cfg: &NetConfig, n: usize, seed: u64) -> Vec<Vec<f32>> {
    // Smooth images with a shifted copy, like real pairs.
    let p = cfg.input;
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let (fx, fy, ph) = (rng.range(0.1, 0.6), rng.range(0.1, 0.6), rng.range(0.0, 6.0));
            let (dx, dy) = (rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
            let mut v = Vec::with_capacity(2 * p * p);
            for c in 0..2 {
                for y in 0..p {
                    for x in 0..p {
                        let (xs, ys) = (x as f32 + c as f32 * dx, y as f32 + c as f32 * dy);
                        v.push(((xs * fx + ph).sin() * (ys * fy).cos() * 0.9).clamp(-1.0, 1.0));
                    }
                }
            }
            v
        })
        .collect()
}

#[test]
fn f32_engine_equals_the_training_graph_in_eval_mode() {
    // compact's convs are large enough to run as parallel regions (the plan holds 2 workers).
    for cfg in [small(), NetConfig { outputs: 8 * 21, ..small() }, NetConfig::compact()] {
        let (mut net, store, bytes) = random_model(&cfg, 3);
        let file = SafeTensors::parse(&bytes).unwrap();
        let m = engine_f32::F32Model::from_weights_file(&file).unwrap();
        let plan = Plan::for_workers(&cfg, Precision::F32, 2).unwrap();
        let mut arena = vec![0xAAu8; plan.arena_bytes];
        for x in inputs(&cfg, 3, 1) {
            let want = graph_forward(&mut net, &store, &x);
            let mut got = vec![f32::NAN; cfg.outputs];
            engine_f32::forward(&m, &plan, &x, &mut arena, &mut got, None, Kernels::Reference).unwrap();
            // The fast kernels, on 1 and 2 threads, give the reference's bits.
            for threads in [1, 2] {
                let mut fast = vec![f32::NAN; cfg.outputs];
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| engine_f32::forward(&m, &plan, &x, &mut arena, &mut fast, None, Kernels::Fast))
                    .unwrap();
                assert_eq!(bits(&fast), bits(&got), "f32 fast kernels, {threads} threads");
            }
            let scale = want.iter().fold(0.0f32, |a, b| a.max(b.abs())).max(1e-3);
            for (g, w) in got.iter().zip(&want) {
                assert!((g - w).abs() <= 1e-5 * scale.max(1.0), "{g} vs {w} (scale {scale})");
            }
        }
    }
}

#[test]
fn int8_engine_is_exact_across_kernels_and_close_to_f32() {
    let cfg = small();
    let (_, _, bytes) = random_model(&cfg, 5);
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let calib = inputs(&cfg, 16, 9);
    let maxima = calibrate(&fm, &calib).unwrap();
    let qbytes = quantize(&fm, &maxima, &[("head".into(), "regression".into())]).unwrap();
    let file = SafeTensors::parse(&qbytes).unwrap();
    let qm = Int8Model::from_file(&file).unwrap();
    assert_eq!(file.meta("head"), Some("regression"));
    let (pf, pq) = (Plan::new(&cfg, Precision::F32).unwrap(), Plan::new(&cfg, Precision::Int8).unwrap());
    let (mut af, mut aq) = (vec![0u8; pf.arena_bytes], vec![0x55u8; pq.arena_bytes]);
    let (mut err, mut mag) = (0.0f64, 0.0f64);
    for x in inputs(&cfg, 8, 21) {
        let (mut yf, mut yr, mut yk) = (vec![0.0; 8], vec![f32::NAN; 8], vec![f32::NAN; 8]);
        engine_f32::forward(&fm, &pf, &x, &mut af, &mut yf, None, Kernels::Fast).unwrap();
        int8::forward(&qm, &pq, &x, &mut aq, &mut yr, Kernels::Reference).unwrap();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| int8::forward(&qm, &pq, &x, &mut aq, &mut yk, Kernels::Fast)).unwrap();
            assert_eq!(bits(&yr), bits(&yk), "int8 fast kernels, {threads} threads");
        }
        for (a, b) in yf.iter().zip(&yr) {
            err += ((a - b) as f64).abs();
            mag += (*a as f64).abs();
        }
    }
    assert!(err / mag < 0.1, "int8 deviates from f32 by {:.1}% on average", 100.0 * err / mag);
}

/// Every fast int8 conv kernel this CPU runs, forced on every layer it suits (the rest as
/// chosen), gives the portable direct kernels' bits, on 1 and 2 threads; so does the choice
/// itself. The plan holds scratch for 2 workers, so the paper preset's convs (large enough to
/// run in parallel) run each layer as one region split over both threads.
#[test]
fn every_int8_conv_kernel_gives_the_reference_bits() {
    for cfg in [NetConfig::paper(), NetConfig::compact(), small()] {
        let (_, _, bytes) = random_model(&cfg, 8);
        let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
        let qbytes = quantize(&fm, &calibrate(&fm, &inputs(&cfg, 4, 2)).unwrap(), &[]).unwrap();
        let file = SafeTensors::parse(&qbytes).unwrap();
        let chosen = Int8Model::from_file(&file).unwrap();
        let mut variants = vec![("chosen".to_string(), chosen.clone())];
        for kind in ConvKernel::ALL {
            let mut m = chosen.clone();
            let mut forced = 0;
            for i in 0..m.convs.len() {
                forced += m.force_conv(i, kind).is_ok() as usize;
            }
            if forced > 0 {
                variants.push((format!("{} on {forced} layers", kind.name()), m));
            }
        }
        let pq = Plan::for_workers(&cfg, Precision::Int8, 2).unwrap();
        let mut aq = vec![0xA5u8; pq.arena_bytes];
        for x in inputs(&cfg, 2, 13) {
            let (mut yr, mut yk) = (vec![f32::NAN; 8], vec![f32::NAN; 8]);
            int8::forward(&chosen, &pq, &x, &mut aq, &mut yr, Kernels::Reference).unwrap();
            for (name, m) in &variants {
                for threads in [1, 2] {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                    pool.install(|| int8::forward(m, &pq, &x, &mut aq, &mut yk, Kernels::Fast)).unwrap();
                    assert_eq!(bits(&yr), bits(&yk), "{name}: {:?}, {threads} threads", m.conv_kernels());
                }
            }
        }
    }
}

/// The cost model's choices for the two presets on each kind of CPU: on AVX-512 VNNI the
/// channel kernel for every conv; on AVX2 alone taps for conv1 and Winograd for convs 2-8 (the
/// choice measured on Zen 1); on NEON Winograd for convs 2-8; without SIMD the dot kernel.
/// Forcing a kernel a CPU cannot run is an error naming it.
#[test]
fn the_cost_model_picks_the_measured_kernels() {
    use homnet_core::infer::int8::{choose_kernel, estimated_cost, CpuKernels};
    let vnni = CpuKernels { avx2: true, vnni: true, neon: false };
    let avx2 = CpuKernels { avx2: true, vnni: false, neon: false };
    let neon = CpuKernels { avx2: false, vnni: false, neon: true };
    for cfg in [NetConfig::paper(), NetConfig::compact()] {
        let geo = conv_geometry(&cfg);
        for (i, g) in geo.iter().enumerate() {
            let first = i == 0;
            assert_eq!(choose_kernel(g, vnni), ConvKernel::Channels, "conv{} on VNNI", i + 1);
            let want = if first { ConvKernel::Taps } else { ConvKernel::Winograd };
            assert_eq!(choose_kernel(g, avx2), want, "conv{} on AVX2", i + 1);
            let want = if first { ConvKernel::Dots } else { ConvKernel::Winograd };
            assert_eq!(choose_kernel(g, neon), want, "conv{} on NEON", i + 1);
            assert_eq!(choose_kernel(g, CpuKernels::default()), ConvKernel::Dots);
            assert!(estimated_cost(ConvKernel::Channels, g, avx2).is_none());
        }
    }
    let cfg = NetConfig::compact();
    let (_, _, bytes) = random_model(&cfg, 3);
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let qbytes = quantize(&fm, &calibrate(&fm, &inputs(&cfg, 2, 2)).unwrap(), &[]).unwrap();
    let file = SafeTensors::parse(&qbytes).unwrap();
    let mut m = Int8Model::from_file(&file).unwrap();
    // Winograd needs an even number of input channels >= 16: never conv1's 2.
    let e = m.force_conv(0, ConvKernel::Winograd).unwrap_err();
    assert!(e.to_string().contains("winograd kernel cannot run"), "{e}");
    assert!(m.force_conv(8, ConvKernel::Dots).unwrap_err().to_string().contains("out of range"));
    let detected = CpuKernels::detect();
    homnet_core::infer::tune::choose(&mut m, homnet_core::infer::tune::KernelChoice::Static).unwrap();
    assert_eq!(
        m.conv_kernels()[1],
        choose_kernel(&conv_geometry(&cfg)[1], detected),
        "the static choice is the model's"
    );
    // Where the channel kernel runs, every conv reads its input in place (conv1's 2 channels
    // through their own kernel).
    let m = Int8Model::from_file(&file).unwrap();
    let in_place = m.conv_reads_in_place();
    for (i, k) in m.conv_kernels().iter().enumerate() {
        assert_eq!(in_place[i], *k == ConvKernel::Channels, "conv{}", i + 1);
    }
}

/// Kernel choice by measurement: each layer runs the fastest of the kernels this CPU can run on
/// it, timed at load (every usable kernel timed, none dropped), and keeps the reference's bits
/// on 1 and 2 threads; asked again with the same shapes and thread count the process remembers
/// the choice, another thread count is timed anew; the static choice is the cost model's.
#[test]
fn the_measured_kernel_choice_times_every_usable_kernel_and_keeps_the_bits() {
    use homnet_core::infer::int8::{choose_kernel, CpuKernels};
    use homnet_core::infer::tune::{choose, KernelChoice};
    if KernelChoice::from_env() == KernelChoice::Static {
        eprintln!("SKIPPED: HOMNET_KERNEL_CHOICE=static asks for no measured choice");
        return;
    }
    let cfg = NetConfig::compact();
    let (_, _, bytes) = random_model(&cfg, 21);
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let qbytes = quantize(&fm, &calibrate(&fm, &inputs(&cfg, 2, 5)).unwrap(), &[]).unwrap();
    let file = SafeTensors::parse(&qbytes).unwrap();
    let mut m = Int8Model::from_file(&file).unwrap();
    let loaded = m.conv_kernels();
    let got = choose(&mut m, KernelChoice::Measured).unwrap();
    let geo = conv_geometry(&cfg);
    let mut timed = 0;
    for (i, (c, g)) in got.iter().zip(&geo).enumerate() {
        let usable: Vec<ConvKernel> = ConvKernel::ALL.into_iter().filter(|k| k.usable(g)).collect();
        assert_eq!(c.kernel, loaded[i], "conv{}: the load's choice is remembered", i + 1);
        assert_eq!(m.conv_kernels()[i], c.kernel, "conv{}", i + 1);
        assert!(c.dropped.is_empty(), "conv{}: {:?} dropped", i + 1, c.dropped);
        if usable.len() < 2 {
            assert_eq!((c.how, c.kernel), ("only", usable[0]), "conv{}", i + 1);
            continue;
        }
        timed += 1;
        assert_eq!(c.how, "remembered", "conv{}: timed once, at load", i + 1);
        let kinds: Vec<ConvKernel> = c.micros.iter().map(|&(k, _)| k).collect();
        assert_eq!(kinds, usable, "conv{}: every usable kernel timed", i + 1);
        assert!(c.micros.iter().all(|&(_, us)| us.is_finite() && us > 0.0), "conv{}: {:?}", i + 1, c.micros);
        let fastest = c.micros.iter().min_by(|a, b| a.1.total_cmp(&b.1)).unwrap().0;
        assert_eq!(c.kernel, fastest, "conv{}: the least time wins ({:?})", i + 1, c.micros);
    }
    let pq = Plan::for_workers(&cfg, Precision::Int8, 2).unwrap();
    let mut aq = vec![0xA5u8; pq.arena_bytes];
    for x in inputs(&cfg, 2, 17) {
        let (mut yr, mut yk) = (vec![f32::NAN; 8], vec![f32::NAN; 8]);
        int8::forward(&m, &pq, &x, &mut aq, &mut yr, Kernels::Reference).unwrap();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| int8::forward(&m, &pq, &x, &mut aq, &mut yk, Kernels::Fast)).unwrap();
            assert_eq!(bits(&yr), bits(&yk), "{:?}, {threads} threads", m.conv_kernels());
        }
    }
    // Another thread count: timed again.
    let other = rayon::ThreadPoolBuilder::new().num_threads(rayon::current_num_threads() + 1).build().unwrap();
    let again = other.install(|| choose(&mut m, KernelChoice::Measured)).unwrap();
    assert_eq!(again.iter().filter(|c| c.how == "measured").count(), timed);
    let fixed = choose(&mut m, KernelChoice::Static).unwrap();
    for (c, g) in fixed.iter().zip(&geo) {
        assert_eq!((c.how, c.kernel), ("static", choose_kernel(g, CpuKernels::detect())));
        assert!(c.micros.is_empty());
    }
    assert_eq!(m.conv_kernels(), fixed.iter().map(|c| c.kernel).collect::<Vec<_>>());
}

/// The f32 fast mode (FMA, another summation order, where AVX-512F exists) stays within rounding
/// of the exact mode: 1e-4 of the outputs' scale on whole networks, and gives the same bits on
/// 1 and 2 threads; where the CPU lacks the kernel it is the exact mode. Both of its conv
/// kernels are held to that: Winograd where the layer is eligible (its default), and the
/// channel kernel on every layer (Winograd switched off).
#[test]
fn f32_fast_mode_is_close_to_the_exact_mode_and_thread_independent() {
    for cfg in [NetConfig::compact(), small()] {
        let (_, _, bytes) = random_model(&cfg, 21);
        let with_winograd = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
        let mut channels_only = with_winograd.clone();
        channels_only.winograd_convs.iter_mut().for_each(|w| *w = None);
        let has_kernel = with_winograd.fast_convs.iter().any(Option::is_some);
        let kinds = with_winograd.fast_kernels();
        for (i, g) in conv_geometry(&cfg).iter().enumerate() {
            let want = match (winograd_f32::available() && winograd_f32::eligible(g), &with_winograd.fast_convs[i]) {
                (true, _) => "winograd_f32",
                (false, Some(_)) => "channels_f32",
                (false, None) => "dots_f32",
            };
            assert_eq!(kinds[i], want, "{cfg:?} conv{}", i + 1);
        }
        let winograd_here = kinds.contains(&"winograd_f32");
        if cfg == NetConfig::compact() {
            assert_eq!(winograd_here, has_kernel, "Winograd runs on compact's convs 2-8 where the CPU has the kernel");
        }
        assert!(channels_only.fast_kernels().iter().all(|&k| k != "winograd_f32"));
        let plan = Plan::for_workers(&cfg, Precision::F32, 2).unwrap();
        let mut arena = vec![0u8; plan.arena_bytes];
        for x in inputs(&cfg, 3, 5) {
            let mut exact = vec![f32::NAN; cfg.outputs];
            engine_f32::forward(&with_winograd, &plan, &x, &mut arena, &mut exact, None, Kernels::Reference).unwrap();
            let scale = exact.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1.0);
            for (name, fm) in [("winograd", &with_winograd), ("channels", &channels_only)] {
                let mut fast = vec![f32::NAN; cfg.outputs];
                let mut per_threads = Vec::new();
                for threads in [1, 2] {
                    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                    pool.install(|| engine_f32::forward(fm, &plan, &x, &mut arena, &mut fast, None, Kernels::FastFma))
                        .unwrap();
                    per_threads.push(bits(&fast));
                }
                assert_eq!(per_threads[0], per_threads[1], "fast mode ({name}), 1 against 2 threads");
                let worst = exact.iter().zip(&fast).fold(0.0f32, |a, (e, f)| a.max((e - f).abs()));
                assert!(worst <= 1e-4 * scale, "{cfg:?}: fast mode ({name}) off by {worst} (scale {scale})");
                if !has_kernel {
                    assert_eq!(bits(&exact), bits(&fast), "without the kernel the fast mode is the exact mode");
                }
            }
            if winograd_here {
                let mut a = vec![f32::NAN; cfg.outputs];
                let mut b = vec![f32::NAN; cfg.outputs];
                engine_f32::forward(&with_winograd, &plan, &x, &mut arena, &mut a, None, Kernels::FastFma).unwrap();
                engine_f32::forward(&channels_only, &plan, &x, &mut arena, &mut b, None, Kernels::FastFma).unwrap();
                assert_ne!(bits(&a), bits(&b), "{cfg:?}: switching Winograd off changed nothing");
            }
        }
    }
}

#[test]
fn plans_keep_live_buffers_apart_and_fit_the_boards() {
    let compact = NetConfig::compact();
    for cfg in [NetConfig::paper(), compact, small(), NetConfig::paper().with_classification_head(21)] {
        for prec in [Precision::F32, Precision::Int8] {
            let plan = Plan::new(&cfg, prec).unwrap();
            assert!(plan.live_regions_are_disjoint(), "{cfg:?} {prec:?}: {:?}", plan.regions);
            let end = plan.regions.iter().map(|r| r.offset + r.bytes).max().unwrap();
            assert!(end + 63 <= plan.arena_bytes);
        }
    }
    // The compact int8 forward pass fits a 1 MB-RAM board with room to spare.
    let b = Plan::new(&compact, Precision::Int8).unwrap().arena_bytes;
    assert!(b < 512 * 1024, "compact int8 arena {b} bytes");
    // A deliberately overlapping plan is caught.
    let mut p = Plan::new(&compact, Precision::Int8).unwrap();
    p.regions[1].offset = p.regions[0].offset + 8;
    assert!(!p.live_regions_are_disjoint());
}

#[test]
fn readers_and_engines_refuse_bad_input() {
    let cfg = small();
    let (_, _, bytes) = random_model(&cfg, 5);
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let maxima = calibrate(&fm, &inputs(&cfg, 4, 2)).unwrap();
    let q = quantize(&fm, &maxima, &[]).unwrap();
    // Truncations anywhere: an error, never a panic.
    for n in (0..q.len()).step_by(q.len() / 97 + 1) {
        assert!(SafeTensors::parse(&q[..n]).and_then(|f| Int8Model::from_file(&f).map(|_| ())).is_err(), "{n}");
    }
    // The f32 file is not an int8 file, and vice versa.
    let e = Int8Model::from_file(&SafeTensors::parse(&bytes).unwrap()).unwrap_err().to_string();
    assert!(e.contains(homnet_core::format::INT8), "{e}");
    assert!(engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&q).unwrap()).is_err());
    // A config that does not match the tensors (another preset): names the tensor. (The
    // edited files are resealed, so that the checks behind the checksum are what answers.)
    let mut other = q.clone();
    let at = q.windows(9).position(|w| w == br#"\"fc\":24"#).unwrap();
    other[at..at + 9].copy_from_slice(br#"\"fc\":32"#);
    assert!(SafeTensors::parse(&other).unwrap_err().to_string().contains("checksum mismatch"));
    homnet_core::format::checksum::reseal(&mut other).unwrap();
    let e = Int8Model::from_file(&SafeTensors::parse(&other).unwrap()).unwrap_err().to_string();
    assert!(e.contains("fc1.weight_q"), "{e}");
    // A bad shift value.
    let f = SafeTensors::parse(&q).unwrap();
    let shift = f.tensor("conv1.shift").unwrap();
    let at = shift.bytes.as_ptr() as usize - q.as_ptr() as usize;
    let mut bad = q.clone();
    bad[at] = 0;
    homnet_core::format::checksum::reseal(&mut bad).unwrap();
    let e = Int8Model::from_file(&SafeTensors::parse(&bad).unwrap()).unwrap_err().to_string();
    assert!(e.contains("conv1") && e.contains("shift"), "{e}");
    // Wrong input size, NaN input, a short arena.
    let qm = Int8Model::from_file(&f).unwrap();
    let plan = Plan::new(&cfg, Precision::Int8).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut out = vec![0.0; 8];
    assert!(int8::forward(&qm, &plan, &[0.0; 10], &mut arena, &mut out, Kernels::Fast).is_err());
    let mut x = inputs(&cfg, 1, 0).pop().unwrap();
    x[7] = f32::NAN;
    assert!(int8::forward(&qm, &plan, &x, &mut arena, &mut out, Kernels::Fast).is_err());
    let x = inputs(&cfg, 1, 0).pop().unwrap();
    assert!(int8::forward(&qm, &plan, &x, &mut arena[..100], &mut out, Kernels::Fast).is_err());
}

/// The engine's cascade (no_std, `infer::cascade`) gives homnet-train's cascade's answer: bit for
/// bit on int8 stages (both run the int8 engine), within float rounding on f32 stages (the
/// training graph against the engine); a stage of another network is refused, naming it.
#[test]
fn the_engine_cascade_equals_the_training_side_cascade() {
    use homnet_core::infer::cascade::{self, Stage, StageNet};
    use homnet_train::predict::cascade::Cascade;
    let cfg = small();
    let dir = tempfile::tempdir().unwrap();
    let regression = [("head", "regression"), ("rho", "8"), ("target_scale", "1")];
    let (mut f32_paths, mut int8_paths) = (Vec::new(), Vec::new());
    for seed in [3u64, 4] {
        let (net, store, _) = random_model(&cfg, seed);
        let mut meta = BTreeMap::new();
        meta.insert("format".to_string(), homnet_core::format::WEIGHTS.to_string());
        meta.insert("config".to_string(), homnet_train::checkpoint::config_json(&cfg));
        for (k, v) in regression {
            meta.insert(k.to_string(), v.to_string());
        }
        let path = dir.path().join(format!("stage-{seed}.safetensors"));
        homnet_train::checkpoint::write_tensors(&path, &homnet_train::checkpoint::model_tensors(&net, &store), &meta)
            .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
        let maxima = calibrate(&fm, &inputs(&cfg, 8, seed)).unwrap();
        let extra: Vec<(String, String)> = regression.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        let q = quantize(&fm, &maxima, &extra).unwrap();
        let qpath = dir.path().join(format!("stage-{seed}.int8.safetensors"));
        std::fs::write(&qpath, &q).unwrap();
        f32_paths.push(path);
        int8_paths.push(qpath);
    }
    let p = cfg.input;
    let pairs: Vec<(Vec<f32>, Vec<f32>)> = inputs(&cfg, 6, 31)
        .into_iter()
        .map(|x| {
            let un: Vec<f32> = x.iter().map(|&v| v * 0.5 + 0.5).collect();
            (un[..p * p].to_vec(), un[p * p..].to_vec())
        })
        .collect();
    let a: Vec<f32> = pairs.iter().flat_map(|(a, _)| a.clone()).collect();
    let b: Vec<f32> = pairs.iter().flat_map(|(_, b)| b.clone()).collect();
    for (paths, precision) in [(&int8_paths, Precision::Int8), (&f32_paths, Precision::F32)] {
        let train_side = Cascade::load(paths).unwrap();
        let passes = train_side.passes(0);
        let want = train_side.predict(&a, &b, pairs.len(), &passes).unwrap();
        let files: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
        let parsed: Vec<SafeTensors> = files.iter().map(|f| SafeTensors::parse(f).unwrap()).collect();
        let plan = Plan::new(&cfg, precision).unwrap();
        let mut arena = vec![0u8; plan.arena_bytes];
        let mut scratch = vec![f32::NAN; cascade::scratch_floats(p)];
        let (i8m, f32m): (Vec<_>, Vec<_>) = match precision {
            Precision::Int8 => (parsed.iter().map(|f| Int8Model::from_file(f).unwrap()).collect(), Vec::new()),
            Precision::F32 => {
                (Vec::new(), parsed.iter().map(|f| engine_f32::F32Model::from_weights_file(f).unwrap()).collect())
            }
        };
        let stages: Vec<Stage> = (0..paths.len())
            .map(|k| {
                let net = match precision {
                    Precision::Int8 => StageNet::Int8(&i8m[k]),
                    Precision::F32 => StageNet::F32(&f32m[k]),
                };
                Stage::from_metadata(net, &|key| parsed[k].meta(key)).unwrap()
            })
            .collect();
        for (j, (pa, pb)) in pairs.iter().enumerate() {
            let (got, _) = cascade::forward(
                &stages,
                &plan,
                cascade::Pair::Unit { a: pa, b: pb },
                &mut scratch,
                &mut arena,
                Kernels::Fast,
            )
            .unwrap();
            match precision {
                Precision::Int8 => assert_eq!(bits(&got), bits(&want[j]), "pair {j}: int8 cascade"),
                Precision::F32 => {
                    for (g, w) in got.iter().zip(&want[j]) {
                        assert!((g - w).abs() < 1e-3, "pair {j}: f32 cascade {got:?} vs {:?}", want[j]);
                    }
                }
            }
        }
        // 8-bit patches read in place (rows 5 bytes apart beyond the side) give the bits of the
        // same pixels as [0, 1] values; a short row stride or image is refused, naming it.
        let gray = |v: &[f32]| -> Vec<u8> {
            v.chunks(p).flat_map(|r| r.iter().map(|&x| (x * 255.0).round() as u8).chain([0xEE; 5])).collect()
        };
        for (pa, pb) in &pairs[..2] {
            let (ga, gb) = (gray(pa), gray(pb));
            let unit = |g: &[u8]| -> Vec<f32> {
                g.chunks(p + 5).flat_map(|r| r[..p].iter().map(|&x| homnet_core::model::heads::u8_to_unit(x))).collect()
            };
            let (ua, ub) = (unit(&ga), unit(&gb));
            let mut run = |pair| cascade::forward(&stages, &plan, pair, &mut scratch, &mut arena, Kernels::Fast);
            let from_units = run(cascade::Pair::Unit { a: &ua, b: &ub }).unwrap();
            let from_gray = run(cascade::Pair::Gray { a: &ga, b: &gb, stride: p + 5 }).unwrap();
            assert_eq!(bits(&from_gray.0), bits(&from_units.0), "{precision:?}: 8-bit pair");
            let short = run(cascade::Pair::Gray { a: &ga, b: &gb, stride: p - 1 }).unwrap_err().to_string();
            assert!(short.contains("stride"), "{short}");
            let cut = run(cascade::Pair::Gray { a: &ga[..p * p], b: &gb, stride: p + 5 }).unwrap_err().to_string();
            assert!(cut.contains("bytes each"), "{cut}");
        }
        // The later stage changes the answer (the cascade is not stage 1 alone).
        let first = Cascade::load(&paths[..1]).unwrap().predict(&a, &b, pairs.len(), &[0]).unwrap();
        assert_ne!(first, want, "{precision:?}: stage 2 changed nothing");
        // A stage for another network is refused, naming it.
        let other = NetConfig { fc: 16, ..cfg };
        let (_, _, other_bytes) = random_model(&other, 9);
        let other_file = SafeTensors::parse(&other_bytes).unwrap();
        let other_model = engine_f32::F32Model::from_weights_file(&other_file).unwrap();
        let f32_plan = Plan::new(&cfg, Precision::F32).unwrap();
        let bad = [Stage { net: StageNet::F32(&other_model), target_scale: 1.0, rho: 8.0 }; 2];
        let e = cascade::check_stages(&bad, &f32_plan).unwrap_err().to_string();
        assert!(e.contains("stage 1"), "{e}");
    }
}
