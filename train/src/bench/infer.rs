//! `homnet bench infer` and `homnet bench int8-convs`: the planned engines at batch 1 (the plain
//! and the mobile network, f32 and int8, fast and portable, per layer), and the random models and
//! inputs they run when no trained model is given.

use super::{emit, median, round, time_median};
use homnet_core::autodiff::ParamStore;
use homnet_core::kernels::par;
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::Rng;
use serde_json::json;
use std::time::Instant;

/// A weights file (homnet-weights/2 bytes) for a randomly initialised network of `cfg`, with
/// non-trivial BatchNorm statistics, for benchmarks without a trained model.
pub fn random_weights(cfg: &NetConfig, seed: u64) -> crate::error::Result<Vec<u8>> {
    let mut store = ParamStore::new();
    let mut rng = Rng::new(seed);
    let mut net = HomographyNet::new(*cfg, &mut store, &mut rng)?;
    for (_, bn) in net.batch_norms_mut() {
        for (m, v) in bn.running.mean.iter_mut().zip(bn.running.var.iter_mut()) {
            *m = rng.range(-0.2, 0.2);
            *v = 0.5 + rng.uniform();
        }
    }
    let path = std::env::temp_dir().join(format!("homnet-bench-{}-{seed}.safetensors", std::process::id()));
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("format".to_string(), crate::checkpoint::WEIGHTS_FORMAT.to_string());
    meta.insert("config".to_string(), crate::checkpoint::config_json(cfg));
    meta.insert("head".to_string(), "regression".to_string());
    meta.insert("rho".to_string(), "32".to_string());
    meta.insert("target_scale".to_string(), "1".to_string());
    meta.insert("trained".to_string(), format!("no: random initialisation, seed {seed}"));
    crate::checkpoint::write_tensors(&path, &crate::checkpoint::model_tensors(&net, &store), &meta)?;
    let bytes = std::fs::read(&path).map_err(|e| crate::error::Error::io(&path, e));
    let _ = std::fs::remove_file(&path);
    bytes
}

/// Smooth two-channel inputs with a shifted copy (calibration and timing inputs for random
/// models).
pub fn synthetic_inputs(side: usize, n: usize, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let (fx, fy, ph, dx) =
                (rng.range(0.05, 0.4), rng.range(0.05, 0.4), rng.range(0.0, 6.0), rng.range(-8.0, 8.0));
            let mut v = Vec::with_capacity(2 * side * side);
            for c in 0..2 {
                for y in 0..side {
                    for x in 0..side {
                        let xs = x as f32 + c as f32 * dx;
                        v.push(((xs * fx + ph).sin() * (y as f32 * fy).cos() * 0.9).clamp(-1.0, 1.0));
                    }
                }
            }
            v
        })
        .collect()
}

/// The f32 weights files a benchmark runs: the file given, or random weights for each preset,
/// named by preset.
fn bench_models(
    presets: &[NetConfig],
    model: Option<&std::path::Path>,
) -> crate::error::Result<Vec<(String, Vec<u8>)>> {
    match model {
        Some(p) => Ok(vec![(p.display().to_string(), std::fs::read(p).map_err(|e| crate::error::Error::io(p, e))?)]),
        None => presets
            .iter()
            .map(|c| {
                let name = ["paper", "compact", "mobile"]
                    .into_iter()
                    .find(|n| NetConfig::by_name(n).is_ok_and(|p| p.convs == c.convs && p.arch == c.arch))
                    .unwrap_or("custom");
                Ok((name.to_string(), random_weights(c, 7)?))
            })
            .collect(),
    }
}

/// `homnet bench infer`: batch-1 latency of the planned engine, f32 and int8, per preset (or for
/// the f32 model file given), as JSON lines: the fast kernels on the current rayon pool's
/// threads, and the portable reference kernels on one thread.
pub fn infer_bench(presets: &[NetConfig], model: Option<&std::path::Path>, reps: usize) -> crate::error::Result<()> {
    let threads = par::threads();
    use homnet_core::format::safetensors::SafeTensors;
    use homnet_core::infer::f32::{forward as forward_f32, F32Model};
    use homnet_core::infer::int8::{forward as forward_int8, Int8Model, Kernels};
    use homnet_core::infer::{Plan, Precision};
    use homnet_core::quant::quantize::{calibrate, quantize};
    let files = bench_models(presets, model)?;
    for (name, bytes) in files {
        let arch =
            homnet_core::model::config::parse_net_config(SafeTensors::parse(&bytes)?.meta("config").unwrap_or(""))
                .map(|c| c.arch);
        if arch.is_ok_and(|a| a == homnet_core::model::config::Arch::Mobile) {
            mobile_infer_bench(&name, &bytes, reps)?;
            continue;
        }
        let fm = F32Model::from_weights_file(&SafeTensors::parse(&bytes)?)?;
        let cfg = fm.config;
        let inputs = synthetic_inputs(cfg.input, 4, 3);
        let q = quantize(&fm, &calibrate(&fm, &inputs)?, &[])?;
        let qf = SafeTensors::parse(&q)?;
        let mut qm = Int8Model::from_file(&qf)?;
        // What the load chose (timed there; asked again, the process remembers it).
        let choice = homnet_core::infer::tune::choose(&mut qm, homnet_core::infer::tune::KernelChoice::from_env())?;
        let preset = name.clone();
        let mut out = vec![0.0f32; cfg.outputs];
        let pf = Plan::for_workers(&cfg, Precision::F32, threads)?;
        let mut arena = vec![0u8; pf.arena_bytes];
        let t_f32 = time_median(reps, &mut || {
            forward_f32(&fm, &pf, &inputs[0], &mut arena, &mut out, None, Kernels::Fast).expect("f32 forward")
        });
        let t_f32_fma = time_median(reps, &mut || {
            forward_f32(&fm, &pf, &inputs[0], &mut arena, &mut out, None, Kernels::FastFma).expect("f32 forward")
        });
        // The fast mode with every conv on the channel kernel (Winograd off): the data behind
        // running Winograd wherever it is eligible.
        let mut fm_channels = fm.clone();
        fm_channels.winograd_convs.iter_mut().for_each(|w| *w = None);
        let t_f32_fma_channels = time_median(reps, &mut || {
            forward_f32(&fm_channels, &pf, &inputs[0], &mut arena, &mut out, None, Kernels::FastFma)
                .expect("f32 forward")
        });
        // The exact mode's dot kernel per (rows, k_pad) shape, as timed in its first calls above.
        let exact: Vec<serde_json::Value> = homnet_core::kernels::nhwc::dots_f32::measured_choices()
            .map(|(rows, k_pad, k)| json!({"rows": rows, "k_pad": k_pad, "kernel": k.name()}))
            .collect();
        emit(json!({"bench": "f32_kernels", "preset": preset, "fast_fma_convs": fm.fast_kernels(),
                    "fast_fma_channels_convs": fm_channels.fast_kernels(), "exact_dots_measured": exact,
                    "exact_dots_static": homnet_core::kernels::nhwc::dots_f32::static_kernel().name()}));
        let t_f32_ref = time_median(1.max(reps / 4), &mut || {
            forward_f32(&fm, &pf, &inputs[0], &mut arena, &mut out, None, Kernels::Reference).expect("f32 forward")
        });
        let pq = Plan::for_workers(&cfg, Precision::Int8, threads)?;
        let mut arena = vec![0u8; pq.arena_bytes];
        for (i, c) in choice.iter().enumerate() {
            let micros: serde_json::Map<String, serde_json::Value> =
                c.micros.iter().map(|(k, us)| (k.name().to_string(), json!(round(*us)))).collect();
            emit(json!({"bench": "int8_kernel_choice", "preset": preset, "layer": i + 1, "kernel": c.kernel.name(),
                        "how": c.how, "cost_model": c.static_kernel.name(), "us": micros,
                        "dropped": c.dropped.iter().map(|k| k.name()).collect::<Vec<_>>(), "threads": threads}));
        }
        emit(json!({"bench": "int8_kernels", "preset": preset,
                    "choice": homnet_core::infer::tune::KernelChoice::from_env().name(),
                    "convs": qm.conv_kernels().iter().map(|k| k.name()).collect::<Vec<_>>(),
                    "input": qm.conv_reads_in_place().iter().map(|&d| if d { "in place" } else { "im2col" }).collect::<Vec<_>>()}));
        let t_int8 = time_median(reps, &mut || {
            forward_int8(&qm, &pq, &inputs[0], &mut arena, &mut out, Kernels::Fast).expect("int8 forward")
        });
        let t_int8_ref = time_median(1.max(reps / 4), &mut || {
            forward_int8(&qm, &pq, &inputs[0], &mut arena, &mut out, Kernels::Reference).expect("int8 forward")
        });
        // The portable kernels always run on the calling thread.
        for (prec, kernels, ms, arena_bytes, threads) in [
            ("f32", "fast", t_f32, pf.arena_bytes, threads),
            ("f32", "fast-fma", t_f32_fma, pf.arena_bytes, threads),
            ("f32", "fast-fma-channels", t_f32_fma_channels, pf.arena_bytes, threads),
            ("f32", "portable", t_f32_ref, pf.arena_bytes, 1),
            ("int8", "fast", t_int8, pq.arena_bytes, threads),
            ("int8", "portable", t_int8_ref, pq.arena_bytes, 1),
        ] {
            emit(
                json!({"bench": "infer", "engine": "planned", "precision": prec, "kernels": kernels, "preset": preset,
                        "batch": 1, "threads": threads, "ms": round(ms * 1e3), "arena_bytes": arena_bytes}),
            );
        }
        emit(
            json!({"bench": "infer_ratio", "preset": preset, "threads": threads, "f32_over_int8": round(t_f32 / t_int8)}),
        );
        // Where the time goes: each layer's share, from the moments the traced forward shows
        // its output (the callback only records the time; the first span includes quantising
        // or copying the input).
        let mut arena_f = vec![0u8; pf.arena_bytes];
        type Traced<'t> = dyn FnMut(&mut dyn FnMut(homnet_core::infer::trace::Tap<'_>)) + 't;
        let layer_ms = |run: &mut Traced<'_>| {
            let mut spans: Vec<(String, Vec<f64>)> = Vec::new();
            for _ in 0..reps {
                let start = Instant::now();
                let mut marks: Vec<(String, f64)> = Vec::new();
                run(&mut |t| marks.push((t.point.name(), start.elapsed().as_secs_f64())));
                let mut last = 0.0;
                for (i, (name, at)) in marks.into_iter().enumerate() {
                    if spans.len() <= i {
                        spans.push((name, Vec::new()));
                    }
                    spans[i].1.push(at - last);
                    last = at;
                }
            }
            spans.into_iter().map(|(n, t)| json!({"layer": n, "ms": round(median(t) * 1e3)})).collect::<Vec<_>>()
        };
        for (prec, kernels, name) in [
            ("f32", Kernels::Fast, "fast"),
            ("f32", Kernels::FastFma, "fast-fma"),
            ("f32", Kernels::FastFma, "fast-fma-channels"),
            ("int8", Kernels::Fast, "fast"),
        ] {
            let f = if name == "fast-fma-channels" { &fm_channels } else { &fm };
            let layers = if prec == "f32" {
                layer_ms(&mut |tap| {
                    homnet_core::infer::f32::forward_traced(f, &pf, &inputs[0], &mut arena_f, &mut out, kernels, tap)
                        .expect("f32 forward")
                })
            } else {
                layer_ms(&mut |tap| {
                    homnet_core::infer::int8::forward_traced(&qm, &pq, &inputs[0], &mut arena, &mut out, kernels, tap)
                        .expect("int8 forward")
                })
            };
            let fc1_ms = layers.iter().find(|l| l["layer"] == "fc1").and_then(|l| l["ms"].as_f64());
            emit(json!({"bench": "infer_layers", "preset": preset, "precision": prec, "kernels": name,
                        "threads": threads, "reps": reps, "layers": layers}));
            // The limit the pass is held to: the direct convs' operations at this machine's
            // peak plus the FC weights at its read rate, both measured now on as many threads.
            let (wanted, ms) = match (prec, name) {
                ("int8", "fast") => (true, t_int8),
                ("f32", "fast-fma") => (true, t_f32_fma),
                _ => (false, 0.0),
            };
            if wanted {
                let fc_bytes = if prec == "int8" {
                    qm.fc1.weights.len() + qm.fc2.weights.len()
                } else {
                    4 * (cfg.fc * cfg.flat_features() + cfg.outputs * cfg.fc)
                };
                // (int8 without VNNI: no measured int8 peak, so no floor.)
                if let Some(f) = floor(prec, conv_ops(&pq.geometry), fc_bytes, threads) {
                    emit(json!({"bench": "infer_floor", "preset": preset, "precision": prec, "kernels": name,
                                "threads": threads, "ms": round(ms * 1e3), "fc1_ms": fc1_ms, "floor": f.json(ms)}));
                }
            }
        }
    }
    Ok(())
}

/// Operations (a multiply-add counts 2) of a network's 3x3 convs computed directly (no
/// Winograd): 2 side^2 cout 9 cin per layer.
fn conv_ops(geometry: &[homnet_core::kernels::nhwc::ConvGeom]) -> f64 {
    geometry.iter().map(|g| 2.0 * (g.side * g.side * g.cout * g.k) as f64).sum()
}

/// A forward pass's limit on this machine: its convs at the measured peak (VNNI for int8, FMA
/// for f32) and its FC weights read at the measured rate.
struct Floor {
    conv_gops: f64,
    peak_gops: f64,
    fc_bytes: usize,
    read_gb_per_s: f64,
}

impl Floor {
    fn compute_ms(&self) -> f64 {
        self.conv_gops / self.peak_gops * 1e3
    }

    fn memory_ms(&self) -> f64 {
        self.fc_bytes as f64 / self.read_gb_per_s / 1e6
    }

    /// The floor's parts and the measured pass (`s` seconds) against it.
    fn json(&self, s: f64) -> serde_json::Value {
        let floor = self.compute_ms() + self.memory_ms();
        json!({"conv_ops": (self.conv_gops * 1e9).round() as u64, "conv_ops_counted": "direct 3x3 (Winograd multiplies fewer)",
               "peak_gops": round(self.peak_gops), "compute_ms": round(self.compute_ms()),
               "fc_weight_bytes": self.fc_bytes, "read_gb_per_s": round(self.read_gb_per_s),
               "memory_ms": round(self.memory_ms()), "floor_ms": round(floor),
               "pass_over_floor": round(s * 1e3 / floor)})
    }
}

/// [`Floor`] measured now on `threads` threads (the peaks once per process: `bench infer` runs
/// on one thread count); None for int8 on a CPU without AVX-512 VNNI (no int8 peak measured).
fn floor(precision: &str, conv_ops: f64, fc_bytes: usize, threads: usize) -> Option<Floor> {
    use std::sync::OnceLock;
    static PEAKS: OnceLock<(f64, Option<f64>)> = OnceLock::new();
    let (fma, vnni) = *PEAKS.get_or_init(|| (crate::peak::fma_peak(threads), crate::peak::vnni_peak(threads)));
    let peak = if precision == "int8" { vnni? } else { fma };
    Some(Floor {
        conv_gops: conv_ops / 1e9,
        peak_gops: peak,
        fc_bytes,
        read_gb_per_s: crate::peak::read_rate(fc_bytes, threads),
    })
}

/// [`infer_bench`] for a mobile network: batch-1 latency of its f32 and int8 engines (fast on
/// the pool's threads' first, portable), which kernel runs each layer, and each layer's time
/// from the traced pass.
fn mobile_infer_bench(preset: &str, bytes: &[u8], reps: usize) -> crate::error::Result<()> {
    use homnet_core::format::safetensors::SafeTensors;
    use homnet_core::infer::mobile::{forward, forward_traced, MobileF32Model, MobilePlan};
    use homnet_core::infer::mobile_int8::{self, MobileInt8Model};
    use homnet_core::infer::{Kernels, Precision};
    let fm = MobileF32Model::from_weights_file(&SafeTensors::parse(bytes)?)?;
    let cfg = fm.config;
    let inputs = synthetic_inputs(cfg.input, 4, 3);
    let q = homnet_core::quant::mobile::quantize(&fm, &homnet_core::quant::mobile::calibrate(&fm, &inputs)?, &[])?;
    let qm = MobileInt8Model::from_file(&SafeTensors::parse(&q)?)?;
    let (pf, pq) = (MobilePlan::new(&cfg)?, MobilePlan::for_precision(&cfg, Precision::Int8)?);
    let (mut af, mut aq) = (vec![0u8; pf.arena_bytes], vec![0u8; pq.arena_bytes]);
    let mut out = vec![0.0f32; cfg.outputs];
    emit(json!({"bench": "mobile_kernels", "preset": preset,
                "int8": qm.layer_kernels().into_iter().map(|(l, k)| json!({"layer": l, "kernel": k})).collect::<Vec<_>>(),
                "f32": "depthwise portable + dots_f32 (AVX2, or AVX-512 per shape where it timed faster)"}));
    // The mobile engines run on the calling thread (no parallel split yet).
    for (prec, kernels) in
        [("f32", Kernels::Fast), ("f32", Kernels::Reference), ("int8", Kernels::Fast), ("int8", Kernels::Reference)]
    {
        let ms = time_median(if kernels == Kernels::Reference { 1.max(reps / 4) } else { reps }, &mut || {
            if prec == "f32" {
                forward(&fm, &pf, &inputs[0], &mut af, &mut out, kernels).expect("f32 forward")
            } else {
                mobile_int8::forward(&qm, &pq, &inputs[0], &mut aq, &mut out, kernels).expect("int8 forward")
            }
        });
        let name = if kernels == Kernels::Reference { "portable" } else { "fast" };
        let arena = if prec == "f32" { pf.arena_bytes } else { pq.arena_bytes };
        emit(json!({"bench": "infer", "engine": "mobile", "precision": prec, "kernels": name, "preset": preset,
                    "batch": 1, "threads": 1, "ms": round(ms * 1e3), "arena_bytes": arena}));
    }
    // Each layer's time: the span between the moments the traced pass shows consecutive outputs.
    for prec in ["f32", "int8"] {
        let mut spans: Vec<(String, Vec<f64>)> = Vec::new();
        for _ in 0..reps {
            let start = Instant::now();
            let mut marks: Vec<(String, f64)> = Vec::new();
            if prec == "f32" {
                forward_traced(&fm, &pf, &inputs[0], &mut af, &mut out, Kernels::Fast, &mut |n, _, _| {
                    marks.push((n.to_string(), start.elapsed().as_secs_f64()))
                })?;
            } else {
                mobile_int8::forward_traced(
                    &qm,
                    &pq,
                    &inputs[0],
                    &mut aq,
                    &mut out,
                    Kernels::Fast,
                    &mut |n, _, _, _| marks.push((n.to_string(), start.elapsed().as_secs_f64())),
                )?;
            }
            let mut last = 0.0;
            for (i, (name, at)) in marks.into_iter().enumerate() {
                if spans.len() <= i {
                    spans.push((name, Vec::new()));
                }
                spans[i].1.push(at - last);
                last = at;
            }
        }
        let layers: Vec<_> =
            spans.into_iter().map(|(n, t)| json!({"layer": n, "ms": round(median(t) * 1e3)})).collect();
        emit(
            json!({"bench": "infer_layers", "engine": "mobile", "preset": preset, "precision": prec, "kernels": "fast",
                    "threads": 1, "reps": reps, "layers": layers}),
        );
    }
    // The int8 dot kernel each (rows, k_pad) shape kept after its first calls were timed.
    let shapes: Vec<serde_json::Value> = homnet_core::kernels::nhwc::dots_int8::measured_choices()
        .into_iter()
        .map(|(rows, k_pad, k)| json!({"rows": rows, "k_pad": k_pad, "kernel": k}))
        .collect();
    emit(json!({"bench": "int8_dots_measured", "preset": preset, "shapes": shapes}));
    Ok(())
}

/// `homnet bench int8-convs`: for every conv layer and every fast int8 kernel this CPU can run
/// on it, the batch-1 int8 latency with that one layer switched to that kernel (the others as
/// chosen at load), and with every layer on one kernel where it can. Each variant's outputs are
/// checked against the chosen kernels' bits. The data behind [`FastConv::choose`]'s rule.
///
/// [`FastConv::choose`]: homnet_core::infer::int8::FastConv::choose
pub fn int8_convs_bench(
    presets: &[NetConfig],
    model: Option<&std::path::Path>,
    reps: usize,
) -> crate::error::Result<()> {
    use homnet_core::format::safetensors::SafeTensors;
    use homnet_core::infer::f32::F32Model;
    use homnet_core::infer::int8::{forward as forward_int8, ConvKernel, Int8Model, Kernels};
    use homnet_core::infer::plan::conv_geometry;
    use homnet_core::infer::{Plan, Precision};
    use homnet_core::quant::quantize::{calibrate, quantize};
    let threads = par::threads();
    let files = bench_models(presets, model)?;
    for (preset, bytes) in files {
        let fm = F32Model::from_weights_file(&SafeTensors::parse(&bytes)?)?;
        let cfg = fm.config;
        let inputs = synthetic_inputs(cfg.input, 4, 3);
        let q = quantize(&fm, &calibrate(&fm, &inputs)?, &[])?;
        let qf = SafeTensors::parse(&q)?;
        let chosen = Int8Model::from_file(&qf)?;
        let pq = Plan::for_workers(&cfg, Precision::Int8, threads)?;
        let mut arena = vec![0u8; pq.arena_bytes];
        let mut want = vec![0.0f32; cfg.outputs];
        forward_int8(&chosen, &pq, &inputs[0], &mut arena, &mut want, Kernels::Fast)?;
        // Every variant: its name, the layer and kernel it switches (None: a whole-model
        // variant), the model.
        type Variant<'m> = (String, Option<(usize, ConvKernel)>, Int8Model<'m>);
        let mut variants: Vec<Variant<'_>> = vec![("chosen".into(), None, chosen.clone())];
        for kind in ConvKernel::ALL {
            let mut m = chosen.clone();
            for i in 0..m.convs.len() {
                let _ = m.force_conv(i, kind);
            }
            variants.push((format!("all {} where usable", kind.name()), None, m));
        }
        let geo = conv_geometry(&cfg);
        for (i, g) in geo.iter().enumerate() {
            for kind in ConvKernel::ALL.into_iter().filter(|k| k.usable(g)) {
                let mut m = chosen.clone();
                m.force_conv(i, kind)?;
                variants.push((format!("conv{} {}", i + 1, kind.name()), Some((i, kind)), m));
            }
        }
        // Check every variant's bits, warm each up, then time them interleaved (one run of each
        // per round, `reps` rounds) so that drifts of the machine hit every variant alike.
        let mut out = vec![0.0f32; cfg.outputs];
        for (name, _, m) in &variants {
            forward_int8(m, &pq, &inputs[0], &mut arena, &mut out, Kernels::Fast)?;
            if out.iter().zip(&want).any(|(a, b)| a.to_bits() != b.to_bits()) {
                return Err(crate::error::Error::Config(format!(
                    "{preset}: variant '{name}' changes the int8 outputs' bits"
                )));
            }
        }
        let mut times = vec![Vec::with_capacity(reps); variants.len()];
        for _ in 0..reps {
            for ((_, _, m), t) in variants.iter().zip(&mut times) {
                let start = Instant::now();
                forward_int8(m, &pq, &inputs[0], &mut arena, &mut out, Kernels::Fast)?;
                t.push(start.elapsed().as_secs_f64());
            }
        }
        let ms: Vec<f64> = times.into_iter().map(median).collect();
        let names = |m: &Int8Model| m.conv_kernels().iter().map(|k| k.name()).collect::<Vec<_>>();
        for ((name, switched, m), &t) in variants.iter().zip(&ms) {
            match switched {
                None => emit(json!({"bench": "int8_convs", "preset": preset, "variant": name, "convs": names(m),
                                    "threads": threads, "reps": reps, "ms": round(t * 1e3)})),
                Some((i, kind)) => {
                    let g = &geo[*i];
                    emit(json!({"bench": "int8_conv_layer", "preset": preset, "layer": i + 1, "side": g.side,
                                "cin": g.cin, "cout": g.cout, "kernel": kind.name(),
                                "chosen": chosen.conv_kernels()[*i].name(), "threads": threads, "reps": reps,
                                "ms": round(t * 1e3), "delta_ms": round((t - ms[0]) * 1e3)}))
                }
            }
        }
    }
    Ok(())
}
