//! `homnet bench`: the engine's figures as JSON lines, measured the same way every time (median
//! of repetitions after a warm-up), with the machine's FMA peak measured in the same run.
//!
//! - `engine`: the full HomographyNet layer stack: per-layer forward/backward time and
//!   GFLOP/s (`"bench":"layer"`), the conv split into im2col and the rest (`"bench":"conv_parts"`),
//!   a whole SGD training step (`"bench":"train_step"`) and batch-1 inference (`"bench":"infer"`).
//! - `gemm`: GEMM GFLOP/s on the network's im2col shapes, for each backend.

use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::{Tape, Var};
use homnet_core::kernels::nchw::gemm::{self, Backend};
use homnet_core::kernels::nchw::{im2col, ConvShape};
use homnet_core::kernels::par;
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::nn::Sgd;
use homnet_core::{Rng, Tensor};
use serde_json::json;
use std::time::Instant;

mod infer;
mod pairs;
pub use infer::{infer_bench, int8_convs_bench, random_weights, synthetic_inputs};
pub use pairs::{pairs_bench, PairsBench, METHODS as PAIR_METHODS};

/// The median of `v` (the mean of the middle two for an even count; NaN for none).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).expect("finite timings"));
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Median wall time of `reps` runs of `f`, after one untimed warm-up run.
fn time_median(reps: usize, f: &mut dyn FnMut()) -> f64 {
    f();
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// Prints one bench line, with the CPU's vendor, family and model (`cpu_id`: "AuthenticAMD
/// 25/17"), so that every line read on its own names the machine it was measured on.
fn emit(mut v: serde_json::Value) {
    static CPU: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let cpu = CPU.get_or_init(|| cpu_id(&std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default()).to_string());
    if let Some(o) = v.as_object_mut() {
        o.entry("cpu_id").or_insert_with(|| json!(cpu));
    }
    println!("{v}");
}

/// The first line of every `homnet bench` command: the CPU model, the features its flags
/// report and the kernels homnet selects on it, the thread count and the date, so that a figure
/// measured on another machine can be explained.
pub fn machine(threads: usize) {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| cpuinfo_field(&cpuinfo, key);
    let model = field("model name").or_else(|| field("CPU part")).unwrap_or_else(|| "unknown".into());
    let id = cpu_id(&cpuinfo);
    let flags: Vec<String> =
        field("flags").or_else(|| field("Features")).unwrap_or_default().split_whitespace().map(String::from).collect();
    let has = |f: &str| flags.iter().any(|x| x == f);
    let features: Vec<&str> =
        ["avx2", "fma", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_tile", "amx_int8", "neon", "asimd"]
            .into_iter()
            .filter(|f| has(f))
            .collect();
    use homnet_core::kernels::simd::{available, vnni_available, Isa};
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    emit(json!({
        "bench": "machine",
        "cpu": model,
        "cpu_vendor": id.vendor,
        "cpu_family": id.family,
        "cpu_model": id.model,
        "cpu_flags": features,
        "homnet_kernels": {"f32_gemm": format!("{:?}", homnet_core::kernels::nchw::gemm::backend()), "avx2": available(Isa::Avx2), "avx512": available(Isa::Avx512), "int8_vnni": vnni_available()},
        "portable_only": std::env::var_os("HOMNET_NO_SIMD").is_some(),
        "threads": threads,
        "unix_time": secs,
        "homnet": env!("CARGO_PKG_VERSION"),
    }));
}

/// The value of the first `/proc/cpuinfo` line whose key is `key` (the text before its colon,
/// trimmed: `model` does not match `model name`).
fn cpuinfo_field(cpuinfo: &str, key: &str) -> Option<String> {
    cpuinfo.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        (k.trim() == key).then(|| v.trim().to_string())
    })
}

/// A CPU as `/proc/cpuinfo` names it: vendor (`AuthenticAMD`, `GenuineIntel`, or an Arm
/// implementer code), family and model numbers (on Arm: the architecture and part codes), so a
/// figure names the CPU it was measured on (Zen 1 is AMD family 23 model 1, Zen 4 family 25, Zen 5
/// family 26).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuId {
    /// `vendor_id` (x86) or `CPU implementer` (Arm); None where the file has neither.
    pub vendor: Option<String>,
    /// `cpu family` (x86) or `CPU architecture` (Arm).
    pub family: Option<u32>,
    /// `model` (x86) or `CPU part` (Arm, hexadecimal in the file).
    pub model: Option<u32>,
}

impl std::fmt::Display for CpuId {
    /// `vendor family/model`, e.g. `AuthenticAMD 25/17` (Arm: `0x41 8/3331`); `unknown` for a
    /// missing part.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = |v: Option<u32>| v.map_or_else(|| "unknown".to_string(), |v| v.to_string());
        write!(f, "{} {}/{}", self.vendor.as_deref().unwrap_or("unknown"), n(self.family), n(self.model))
    }
}

/// [`CpuId`] from the text of `/proc/cpuinfo`.
pub fn cpu_id(cpuinfo: &str) -> CpuId {
    let num = |v: String| {
        let v = v.trim().to_string();
        match v.strip_prefix("0x") {
            Some(h) => u32::from_str_radix(h, 16).ok(),
            None => v.parse().ok(),
        }
    };
    CpuId {
        vendor: cpuinfo_field(cpuinfo, "vendor_id").or_else(|| cpuinfo_field(cpuinfo, "CPU implementer")),
        family: cpuinfo_field(cpuinfo, "cpu family")
            .or_else(|| cpuinfo_field(cpuinfo, "CPU architecture"))
            .and_then(num),
        model: cpuinfo_field(cpuinfo, "model").or_else(|| cpuinfo_field(cpuinfo, "CPU part")).and_then(num),
    }
}

/// `homnet bench peak`.
pub fn peak(threads: usize) {
    emit(
        json!({"bench": "peak", "isa": crate::peak::Isa::detect().name(), "threads": 1, "gflops": round(crate::peak::fma_peak(1))}),
    );
    if threads > 1 {
        emit(
            json!({"bench": "peak", "isa": crate::peak::Isa::detect().name(), "threads": threads, "gflops": round(crate::peak::fma_peak(threads))}),
        );
    }
    for t in if threads > 1 { vec![1, threads] } else { vec![1] } {
        if let Some(g) = crate::peak::vnni_peak(t) {
            emit(json!({"bench": "peak_int8", "isa": "avx512vnni", "threads": t, "int8_gops": round(g)}));
        }
    }
    // The memory side of the limit: the rate at which 1 and N threads read a buffer of the
    // paper preset's FC1 weights again and again (int8 32 MiB, f32 128 MiB), as an inference
    // does once per pair.
    for (precision, bytes) in
        [("int8", crate::peak::PAPER_FC1_INT8_BYTES), ("f32", 4 * crate::peak::PAPER_FC1_INT8_BYTES)]
    {
        for t in if threads > 1 { vec![1, threads] } else { vec![1] } {
            emit(json!({"bench": "peak_read", "buffer": format!("paper fc1 {precision}"), "bytes": bytes,
                        "threads": t, "gb_per_s": round(crate::peak::read_rate(bytes, t))}));
        }
    }
    let amx = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default().split_whitespace().any(|f| f == "amx_int8");
    if amx {
        // AMX tiles are not used by homnet (their intrinsics are not stable, and Linux needs a
        // permission request per process); their peak is the physical limit, not measured here.
        emit(json!({"bench": "peak_int8", "isa": "amx_int8", "measured": false,
                    "note": "AMX-INT8 tiles (Intel: 1,024 int8 multiply-adds per cycle per core on Sapphire Rapids) are the physical limit; homnet does not use them"}));
    }
}

fn round(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

/// The (M, K, N) GEMM shapes of HomographyNet's forward convs at 128x128 input, plus FC1 at
/// batch 64.
pub fn paper_gemm_shapes() -> Vec<(&'static str, usize, usize, usize)> {
    vec![
        ("conv1", 64, 18, 16384),
        ("conv2", 64, 576, 16384),
        ("conv3", 64, 576, 4096),
        ("conv5", 128, 576, 1024),
        ("conv6", 128, 1152, 1024),
        ("conv7", 128, 1152, 256),
        ("fc1_b64", 64, 32768, 1024),
    ]
}

/// `homnet bench gemm`.
pub fn gemm_bench(reps: usize) {
    let mut rng = Rng::new(1);
    let threads = par::threads();
    for (name, m, k, n) in paper_gemm_shapes() {
        let a: Vec<f32> = (0..m * k).map(|_| rng.range(-1.0, 1.0)).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut c = vec![0.0f32; m * n];
        let flops = 2.0 * (m * n * k) as f64;
        let mut backends = vec![Backend::Portable];
        if gemm::backend() != Backend::Portable {
            backends.push(gemm::backend());
        }
        for backend in backends {
            let time = |f: &mut dyn FnMut()| time_median(reps, f);
            let t1 = time(&mut || gemm::sgemm_with(backend, m, n, k, &a, k, 1, &b, n, 1, &mut c, n, false));
            emit(
                json!({"bench": "gemm", "shape": name, "m": m, "k": k, "n": n, "backend": format!("{backend:?}"), "threads": 1, "gflops": round(flops / t1 / 1e9)}),
            );
            if threads > 1 && backend == gemm::backend() {
                let cols = n.div_ceil(threads * 4).div_ceil(48) * 48;
                let tn = time(&mut || gemm::sgemm_par_cols(m, n, k, &a, k, 1, &b, n, 1, &mut c, n, false, cols));
                emit(
                    json!({"bench": "gemm", "shape": name, "m": m, "k": k, "n": n, "backend": format!("{backend:?}"), "threads": threads, "split": "n", "gflops": round(flops / tn / 1e9)}),
                );
            }
        }
    }
}

/// A record of one layer's forward pass in the profiled run.
struct LayerRec {
    name: String,
    var: Var,
    fwd: f64,
    flops: f64,
}

/// Runs the model's forward with a timing per layer (same op sequence as
/// `HomographyNet::forward`, called layer by layer).
fn profiled_forward(
    net: &mut HomographyNet,
    tape: &mut Tape,
    x: Var,
    rng: &Rng,
    recs: &mut Vec<LayerRec>,
) -> homnet_core::Result<Var> {
    let mut h = x;
    let batch = tape.value(x)?.shape()[0];
    let mut side = net.config.input;
    let mut cin = 2;
    let rec = |recs: &mut Vec<LayerRec>, name: String, var: Var, t: Instant, flops: f64| {
        recs.push(LayerRec { name, var, fwd: t.elapsed().as_secs_f64(), flops })
    };
    for (i, block) in net.blocks.iter_mut().enumerate() {
        let cout = net.config.convs[i];
        let t = Instant::now();
        h = block.conv.forward(tape, h)?;
        rec(recs, format!("conv{}", i + 1), h, t, 2.0 * (batch * side * side * cout * cin * 9) as f64);
        let t = Instant::now();
        h = block.bn.forward(tape, h, true)?;
        rec(recs, format!("bn{}", i + 1), h, t, 0.0);
        let t = Instant::now();
        h = tape.relu(h)?;
        rec(recs, format!("relu{}", i + 1), h, t, 0.0);
        if block.pool {
            let t = Instant::now();
            h = tape.maxpool2(h)?;
            rec(recs, format!("pool{}", i + 1), h, t, 0.0);
            side /= 2;
        }
        cin = cout;
    }
    let t = Instant::now();
    h = net.dropout.forward(tape, h, true, &rng.split(0))?;
    h = tape.flatten(h)?;
    rec(recs, "dropout_conv".into(), h, t, 0.0);
    let t = Instant::now();
    h = net.fc1.forward(tape, h)?;
    rec(recs, "fc1".into(), h, t, 2.0 * (batch * net.config.flat_features() * net.config.fc) as f64);
    let t = Instant::now();
    h = tape.relu(h)?;
    h = net.dropout.forward(tape, h, true, &rng.split(1))?;
    rec(recs, "relu_dropout_fc1".into(), h, t, 0.0);
    let t = Instant::now();
    h = net.fc2.forward(tape, h)?;
    rec(recs, "fc2".into(), h, t, 2.0 * (batch * net.config.fc * net.config.outputs) as f64);
    Ok(h)
}

fn random_batch(rng: &mut Rng, batch: usize, side: usize) -> homnet_core::Result<(Tensor, Tensor)> {
    let x = Tensor::from_fn(&[batch, 2, side, side], |_| rng.uniform())?;
    let y = Tensor::from_fn(&[batch, 8], |_| rng.range(-1.0, 1.0))?;
    Ok((x, y))
}

/// `homnet bench engine` for the network `cfg` (the paper's by default).
pub fn engine(cfg: NetConfig, batch: usize, reps: usize) -> homnet_core::Result<()> {
    if cfg.arch == homnet_core::model::config::Arch::Mobile {
        return mobile_engine(cfg, batch, reps);
    }
    let threads = par::threads();
    let mut store = ParamStore::new();
    let mut rng = Rng::new(42);
    let mut net = HomographyNet::new(cfg, &mut store, &mut rng)?;
    let peak = crate::peak::fma_peak(threads);
    emit(
        json!({"bench": "peak", "isa": crate::peak::Isa::detect().name(), "threads": threads, "gflops": round(peak), "gemm_backend": format!("{:?}", gemm::backend())}),
    );

    // Which kernel each conv's weight gradient runs on this CPU (the GEMM for everything else).
    let mut wgrad = Vec::new();
    let (mut fwd, mut dgrad) = (Vec::new(), Vec::new());
    for (i, g) in homnet_core::infer::plan::conv_geometry(&cfg).iter().enumerate() {
        let s = homnet_core::kernels::nchw::ConvShape::new(batch, g.cin, g.side, g.side, g.cout, 3, 3, 1, 1)?;
        wgrad.push(homnet_core::kernels::nchw::conv::weight_grad_route(&s));
        fwd.push(homnet_core::kernels::nchw::conv::route_name(&s, false));
        dgrad.push(if i == 0 { "none" } else { homnet_core::kernels::nchw::conv::route_name(&s, true) });
    }
    emit(json!({"bench": "train_kernels", "gemm_backend": format!("{:?}", gemm::backend()),
        "conv_forward": fwd, "conv_input_grad": dgrad, "conv_weight_grad": wgrad}));

    // Per-layer forward and backward, median over `reps` profiled steps.
    let mut fwd_times: Vec<Vec<f64>> = Vec::new();
    let mut bwd_times: Vec<Vec<f64>> = Vec::new();
    let mut names = Vec::new();
    let mut flops = Vec::new();
    let mut fused_with: Vec<Option<usize>> = Vec::new();
    for rep in 0..reps + 1 {
        let (x, y) = random_batch(&mut rng, batch, cfg.input)?;
        let mut tape = Tape::new(&store);
        let xv = tape.input(x)?;
        let mut recs = Vec::new();
        let out = profiled_forward(&mut net, &mut tape, xv, &rng.split(rep as u64), &mut recs)?;
        let loss = tape.mse(out, y)?;
        let (_grads, times) = tape.backward_profiled(loss)?;
        if rep == 0 {
            names = recs.iter().map(|r| r.name.clone()).collect();
            flops = recs.iter().map(|r| r.flops).collect();
            fwd_times = vec![Vec::new(); recs.len()];
            bwd_times = vec![Vec::new(); recs.len()];
            fused_with = vec![None; recs.len()];
            continue; // warm-up
        }
        // Attribute each backward node to the layer whose forward created it (nodes between
        // two layer outputs belong to the later one: e.g. a conv's parameter leaves).
        let mut bwd = vec![0.0; recs.len()];
        for t in &times {
            if let Some(li) = recs.iter().position(|r| t.var.index() <= r.var.index()) {
                bwd[li] += t.seconds;
                // A ReLU whose backward ran inside its batch norm's: the time is the pair's.
                if t.op == homnet_core::autodiff::FUSED_BATCHNORM_RELU && li > 0 && names[li - 1].starts_with("bn") {
                    fused_with[li] = Some(li - 1);
                }
            }
        }
        for (li, r) in recs.iter().enumerate() {
            fwd_times[li].push(r.fwd);
            bwd_times[li].push(bwd[li]);
        }
    }
    let (mut tot_f, mut tot_b) = (0.0, 0.0);
    for li in 0..names.len() {
        let (f, b) = (median(fwd_times[li].clone()), median(bwd_times[li].clone()));
        tot_f += f;
        tot_b += b;
        let mut v = json!({"bench": "layer", "layer": names[li], "batch": batch, "threads": threads,
                           "fwd_ms": round(f * 1e3), "bwd_ms": round(b * 1e3)});
        // The tape ran this ReLU's backward inside the batch norm's before it (`Tape::set_fusion`):
        // bwd_ms is the pair's, and the batch norm's own is 0.
        if let Some(bn) = fused_with[li] {
            v["bwd_includes"] = json!(names[bn]);
        }
        if fused_with.get(li + 1).copied().flatten() == Some(li) {
            v["bwd_in"] = json!(names[li + 1]);
        }
        if flops[li] > 0.0 {
            // Backward of a conv/linear is two GEMMs of the forward's size (one for the first
            // conv, whose input needs no gradient).
            let bwd_flops = if names[li] == "conv1" { flops[li] } else { 2.0 * flops[li] };
            v["fwd_gflops"] = json!(round(flops[li] / f / 1e9));
            v["bwd_gflops"] = json!(round(bwd_flops / b / 1e9));
            v["fwd_pct_peak"] = json!(round(100.0 * flops[li] / f / 1e9 / peak));
            v["bwd_pct_peak"] = json!(round(100.0 * bwd_flops / b / 1e9 / peak));
        }
        emit(v);
    }
    emit(
        json!({"bench": "layers_total", "batch": batch, "threads": threads, "fwd_ms": round(tot_f * 1e3), "bwd_ms": round(tot_b * 1e3)}),
    );

    conv_parts(&cfg, batch, reps)?;

    // Whole training step: forward, loss, backward, SGD update.
    let mut sgd = Sgd::new(&store, 0.9, 0.0)?;
    let mut steps = Vec::new();
    for rep in 0..reps + 1 {
        let (x, y) = random_batch(&mut rng, batch, cfg.input)?;
        let t = Instant::now();
        let grads = {
            let mut tape = Tape::new(&store);
            let xv = tape.input(x)?;
            let out = net.forward(&mut tape, xv, true, &rng.split(rep as u64))?;
            let loss = tape.mse(out, y)?;
            tape.backward(loss)?
        };
        sgd.step(&mut store, &grads, 0.005)?;
        if rep > 0 {
            steps.push(t.elapsed().as_secs_f64());
        }
    }
    let step = median(steps);
    let step_flops = 3.0 * cfg.forward_flops() * batch as f64;
    emit(json!({"bench": "train_step", "batch": batch, "threads": threads, "step_s": round(step * 1e3) / 1e3,
                "samples_per_s": round(batch as f64 / step), "gflops": round(step_flops / step / 1e9),
                "pct_peak": round(100.0 * step_flops / step / 1e9 / peak)}));

    // Batch-1 inference, eval mode.
    let mut infer = Vec::new();
    for _ in 0..(2 * reps + 1) {
        let (x, _) = random_batch(&mut rng, 1, cfg.input)?;
        let t = Instant::now();
        let mut tape = Tape::new(&store);
        let xv = tape.input(x)?;
        let out = net.forward(&mut tape, xv, false, &rng)?;
        std::hint::black_box(tape.value(out)?.data()[0]);
        infer.push(t.elapsed().as_secs_f64());
    }
    infer.remove(0);
    let ms = median(infer) * 1e3;
    emit(json!({"bench": "infer", "batch": 1, "threads": threads, "ms": round(ms),
                "gflops": round(cfg.forward_flops() / ms / 1e6)}));
    Ok(())
}

/// `homnet bench engine` for a mobile network: each depthwise layer's training kernels at the
/// batch (`depthwise_layer`: forward, and backward with the input, weight and bias gradients,
/// medians of `reps`), the backward's time by op (`backward_ops`, summed over the nodes of
/// each op, medians), and the whole training step (`train_step`).
fn mobile_engine(cfg: NetConfig, batch: usize, reps: usize) -> homnet_core::Result<()> {
    use homnet_core::kernels::nchw::{depthwise, ConvShape, GradOut};
    let threads = par::threads();
    let mut rng = Rng::new(42);
    let peak = crate::peak::fma_peak(threads);
    emit(json!({"bench": "peak", "isa": crate::peak::Isa::detect().name(), "threads": threads, "gflops": round(peak)}));
    let mut side = cfg.input;
    for (i, l) in cfg.mobile_layers().enumerate() {
        if l.stem {
            side = l.side_out;
            continue;
        }
        let s = ConvShape::new(batch, l.cin, side, side, l.cin, 3, 3, l.stride, 1)?;
        side = l.side_out;
        let x: Vec<f32> = (0..batch * l.cin * s.h * s.w).map(|_| rng.range(-1.0, 1.0)).collect();
        let w: Vec<f32> = (0..l.cin * 9).map(|_| rng.range(-1.0, 1.0)).collect();
        let b: Vec<f32> = (0..l.cin).map(|_| rng.range(-1.0, 1.0)).collect();
        let dy: Vec<f32> = (0..batch * l.cin * s.oh * s.ow).map(|_| rng.range(-1.0, 1.0)).collect();
        let (mut y, mut dx) = (vec![0.0f32; dy.len()], vec![0.0f32; x.len()]);
        let (mut dw, mut db) = (vec![0.0f32; w.len()], vec![0.0f32; b.len()]);
        let fwd = time_median(reps, &mut || depthwise::depthwise_forward(&s, &x, &w, Some(&b), &mut y));
        let bwd = time_median(reps, &mut || {
            depthwise::depthwise_backward(&s, &x, &w, &dy, Some(GradOut::Overwrite(&mut dx)), &mut dw, Some(&mut db))
        });
        let flops = 2.0 * (batch * l.cin * s.oh * s.ow * 9) as f64;
        emit(json!({"bench": "depthwise_layer", "layer": format!("dw{}", i + 1), "batch": batch, "threads": threads,
            "channels": l.cin, "side_in": s.h, "stride": l.stride, "fwd_ms": round(fwd * 1e3), "bwd_ms": round(bwd * 1e3),
            "fwd_gflops": round(flops / fwd / 1e9), "bwd_gflops": round(2.0 * flops / bwd / 1e9)}));
    }

    let mut store = ParamStore::new();
    let mut net = HomographyNet::new(cfg, &mut store, &mut rng)?;
    let mut sgd = Sgd::new(&store, 0.9, 0.0)?;
    let (mut steps, mut by_op) = (Vec::new(), std::collections::BTreeMap::<&'static str, Vec<f64>>::new());
    for rep in 0..reps + 1 {
        let (x, y) = random_batch(&mut rng, batch, cfg.input)?;
        let t = Instant::now();
        let (grads, times) = {
            let mut tape = Tape::new(&store);
            let xv = tape.input(x)?;
            let out = net.forward(&mut tape, xv, true, &rng.split(rep as u64))?;
            let loss = tape.mse(out, y)?;
            tape.backward_profiled(loss)?
        };
        sgd.step(&mut store, &grads, 0.005)?;
        if rep > 0 {
            steps.push(t.elapsed().as_secs_f64());
            let mut sums = std::collections::BTreeMap::<&'static str, f64>::new();
            for nt in &times {
                *sums.entry(nt.op).or_default() += nt.seconds;
            }
            for (op, sec) in sums {
                by_op.entry(op).or_default().push(sec);
            }
        }
    }
    let ops: serde_json::Map<String, serde_json::Value> =
        by_op.into_iter().map(|(op, v)| (op.to_string(), json!(round(median(v) * 1e3)))).collect();
    emit(json!({"bench": "backward_ops", "batch": batch, "threads": threads, "ms": ops}));
    let step = median(steps);
    let step_flops = 3.0 * cfg.forward_flops() * batch as f64;
    emit(
        json!({"bench": "train_step", "preset": "mobile", "convs": &cfg.convs[..], "batch": batch, "threads": threads,
                "step_s": round(step * 1e3) / 1e3, "samples_per_s": round(batch as f64 / step),
                "gflops": round(step_flops / step / 1e9), "pct_peak": round(100.0 * step_flops / step / 1e9 / peak)}),
    );
    Ok(())
}

/// Where a conv's forward time goes. The conv packs its im2col operand straight from the image
/// (`kernels::nchw::im2col::Im2colB`); against it, the unfused route: im2col materialised for the
/// batch, then the dense GEMM on it (both parallel over samples, same GEMM backend). The
/// difference is what fusing saves; `gemm_gflops` is the dense GEMM alone.
fn conv_parts(cfg: &NetConfig, batch: usize, reps: usize) -> homnet_core::Result<()> {
    let mut rng = Rng::new(5);
    let mut side = cfg.input;
    let mut cin = 2;
    for (i, &cout) in cfg.convs.iter().enumerate() {
        let s = ConvShape::new(batch, cin, side, side, cout, 3, 3, 1, 1)?;
        let x = Tensor::from_fn(&[batch, cin, side, side], |_| rng.uniform())?;
        let w = Tensor::from_fn(&[cout, cin, 3, 3], |_| rng.range(-0.1, 0.1))?;
        let (k, p) = (s.k(), s.pixels());
        let mut col = vec![0.0f32; batch * k * p];
        let mut y = vec![0.0f32; batch * cout * p];
        let time = |f: &mut dyn FnMut()| time_median(reps, f);
        let in_len = cin * side * side;
        let t_im2col = time(&mut || {
            par::for_each_chunk_mut(&mut col, k * p, |n, c| {
                im2col::im2col(&s, &x.data()[n * in_len..(n + 1) * in_len], c)
            })
        });
        let t_gemm = time(&mut || {
            par::for_each_chunk_mut(&mut y, cout * p, |n, yn| {
                gemm::sgemm(cout, p, k, w.data(), k, 1, &col[n * k * p..(n + 1) * k * p], p, 1, yn, p, false)
            })
        });
        drop(col);
        let t_conv = time(&mut || {
            std::hint::black_box(homnet_core::ops::conv2d::forward(&x, &w, None, 1, 1).expect("conv"));
        });
        emit(json!({"bench": "conv_parts", "layer": format!("conv{}", i + 1), "batch": batch,
                    "fused_conv_fwd_ms": round(t_conv * 1e3), "im2col_ms": round(t_im2col * 1e3),
                    "gemm_on_materialised_ms": round(t_gemm * 1e3), "unfused_total_ms": round((t_im2col + t_gemm) * 1e3),
                    "gemm_gflops": round(s.flops() / t_gemm / 1e9), "fused_gflops": round(s.flops() / t_conv / 1e9)}));
        cin = cout;
        if cfg.pool_after.contains(&(i + 1)) {
            side /= 2;
        }
    }
    Ok(())
}

/// `homnet bench data`: pairs per second of the generator (median of `reps` runs of `pairs`
/// pairs, generated in parallel batches of 256 that are dropped as they are made, as a
/// trainer consumes them).
pub fn data(gen: &crate::data::PairGenerator, pairs: usize, reps: usize) -> crate::Result<()> {
    gen.batch(0, pairs.min(1000))?;
    let mut times = Vec::new();
    for r in 0..reps {
        let t = Instant::now();
        for start in (0..pairs).step_by(256) {
            let batch = gen.batch((r * pairs + start) as u64, 256.min(pairs - start))?;
            std::hint::black_box(&batch);
        }
        times.push(t.elapsed().as_secs_f64());
    }
    let t = median(times);
    let p = gen.preset();
    emit(json!({"bench": "data", "preset": p.name, "patch": p.patch, "threads": par::threads(), "pairs": pairs,
                "pairs_per_s": round(pairs as f64 / t), "augmented": !gen.augment().is_off()}));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{cpu_id, CpuId};

    #[test]
    fn the_cpu_is_named_by_vendor_family_and_model() {
        let zen4 =
            "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 17\nmodel name\t: AMD EPYC\n";
        assert_eq!(cpu_id(zen4), CpuId { vendor: Some("AuthenticAMD".into()), family: Some(25), model: Some(17) });
        let arm = "processor\t: 0\nCPU implementer\t: 0x41\nCPU architecture: 8\nCPU part\t: 0xd03\n";
        assert_eq!(cpu_id(arm), CpuId { vendor: Some("0x41".into()), family: Some(8), model: Some(0xd03) });
        assert_eq!(cpu_id(""), CpuId { vendor: None, family: None, model: None });
        assert_eq!(cpu_id(zen4).to_string(), "AuthenticAMD 25/17");
        assert_eq!(cpu_id("").to_string(), "unknown unknown/unknown");
    }
}
