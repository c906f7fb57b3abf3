//! The audit trace (`homnet trace`): one image pair through every engine a model has, with
//! every layer's input and output written to a safetensors file, and a per-layer table of how
//! far the engines are apart.
//!
//! What is traced, for an f32 weights file (and, with `--int8`, its quantised file):
//!
//! | tensor | dtype, layout | what |
//! |---|---|---|
//! | `input` | F32 [2, P, P] | the network input (A, B), normalised as in training: what a replay feeds |
//! | `graph.<node>` | F32, NCHW / [1, F] | the training graph in eval mode, every node (`conv1`, `bn1`, `relu1`, `pool1`, ..., `fc1`, `fc1_relu`, `fc2`) |
//! | `f32.<layer>` | F32 [H, W, C] | the f32 engine (exact mode): `input`, each fused conv block `conv<i>` (conv, folded BatchNorm, ReLU, pool), `fc1` (after ReLU), `fc2` |
//! | `int8.<layer>.codes` | I8 [H, W, C] | the int8 engine's codes at the same points (`input`, `conv<i>`, `fc1`) |
//! | `int8.<layer>.scale` | F32 \[1\] | the real value of one code |
//! | `int8.fc2` | F32 [1, 1, outputs] | the int8 engine's dequantised outputs |
//!
//! A layer's input is the previous layer's output (the first layer's is `input`). The metadata
//! names the model files with their checksums and how each image was brought to the input
//! (`a_input`, `b_input`: the original size and the resize). The table: per engine layer, the
//! largest |value| in f32, the largest difference between the training graph and the f32
//! engine, the largest difference between the f32 engine and the dequantised int8 codes, and
//! the share of int8 codes at the clamp (|q| >= 127).

use crate::data::{load_image, GrayImage};
use crate::error::{Error, Result};
use crate::predict::estimate::{to_network_input, Fit};
use crate::predict::load_model;
use homnet_core::autodiff::Tape;
use homnet_core::format::safetensors::{serialize, Dtype, SafeTensors};
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::trace::{Point, Tap, Values};
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_core::model::heads::push_pair_input;
use homnet_core::{Rng, Tensor};
use std::path::{Path, PathBuf};

/// Format tag of trace files.
pub const TRACE_FORMAT: &str = "homnet-trace/1";

/// What to trace.
#[derive(Debug, Clone)]
pub struct TraceRequest {
    /// An f32 weights file or an int8 file.
    pub model: PathBuf,
    /// The int8 file of the same network, compared with the f32 one (with an f32 `model`).
    pub int8: Option<PathBuf>,
    /// Image A.
    pub a: PathBuf,
    /// Image B.
    pub b: PathBuf,
    /// How the images become the network input.
    pub fit: Fit,
}

/// One engine layer of the summary.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerRow {
    /// The layer's name (`input`, `conv1`, ..., `fc1`, `fc2`).
    pub name: String,
    /// [H, W, C].
    pub shape: [usize; 3],
    /// Largest |value| of the f32 engine's output.
    pub f32_max_abs: Option<f32>,
    /// Largest |graph - f32 engine| (the graph's node after the same fused ops).
    pub graph_vs_f32: Option<f32>,
    /// Largest |f32 engine - int8 code * scale|.
    pub int8_vs_f32: Option<f32>,
    /// Share of int8 codes with |q| >= 127.
    pub saturated: Option<f64>,
}

/// A finished trace: the tensors written and the summary.
pub struct Trace {
    /// Name, dtype, shape and little-endian bytes of each traced tensor.
    pub tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    /// The trace file's metadata.
    pub metadata: Vec<(String, String)>,
    /// The summary, per engine layer.
    pub rows: Vec<LayerRow>,
}

type Taps = Vec<(Point, [usize; 3], Vec<f32>, Option<(Vec<i8>, f32)>)>;

fn collect(taps: &mut Taps) -> impl FnMut(Tap<'_>) + '_ {
    |t: Tap<'_>| match t.values {
        Values::F32(v) => taps.push((t.point, t.shape, v.to_vec(), None)),
        Values::Int8 { codes, scale } => {
            let real = codes.iter().map(|&q| q as f32 * scale).collect();
            taps.push((t.point, t.shape, real, Some((codes.to_vec(), scale))))
        }
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
}

/// NCHW [1, C, H, W] (or [1, F]) values in NHWC order.
fn nchw_to_nhwc(t: &Tensor) -> Vec<f32> {
    match *t.shape() {
        [1, c, h, w] => {
            let d = t.data();
            let mut out = vec![0.0; c * h * w];
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        out[(y * w + x) * c + ch] = d[(ch * h + y) * w + x];
                    }
                }
            }
            out
        }
        _ => t.data().to_vec(),
    }
}

fn read_file(path: &Path) -> Result<Vec<u8>> {
    crate::limits::read_limited(path, crate::limits::MAX_WEIGHTS_BYTES)
}

fn file_error(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Dataset { path: path.into(), detail: e.to_string() }
}

fn input_note(path: &Path, img: &GrayImage, side: usize, fit: Fit) -> String {
    let how = match fit {
        Fit::Resize => "the whole image resized",
        Fit::CenterCrop => "the centred square resized",
    };
    let changed = if (img.width, img.height) == (side, side) { "already the input size" } else { how };
    format!("{} ({}x{}): {changed} to {side}x{side}", crate::provenance::file_name(path), img.width, img.height)
}

/// Runs the trace (nothing is written; see [`write_trace`]).
pub fn trace(req: &TraceRequest) -> Result<Trace> {
    let main = load_model(&req.model)?;
    let main_is_int8 = main.is_int8();
    if main_is_int8 && req.int8.is_some() {
        return Err(Error::Config(format!(
            "{} is already an int8 file; --int8 compares an f32 weights file with its int8 file",
            req.model.display()
        )));
    }
    let int8_path = if main_is_int8 { Some(req.model.clone()) } else { req.int8.clone() };
    let cfg = main.config;
    let side = cfg.input;
    let (ia, ib) = (load_image(&req.a)?, load_image(&req.b)?);
    let (na, _) = to_network_input(&ia, side, req.fit).map_err(|e| file_error(&req.a, e))?;
    let (nb, _) = to_network_input(&ib, side, req.fit).map_err(|e| file_error(&req.b, e))?;
    let mut input = Vec::with_capacity(2 * side * side);
    push_pair_input(&na.data, &nb.data, &mut input);

    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> =
        vec![("input".into(), Dtype::F32, vec![2, side, side], f32_bytes(&input))];
    let mut metadata = vec![
        ("format".to_string(), TRACE_FORMAT.to_string()),
        ("a_input".into(), input_note(&req.a, &ia, side, req.fit)),
        ("b_input".into(), input_note(&req.b, &ib, side, req.fit)),
        ("model".into(), crate::provenance::describe(std::slice::from_ref(&req.model))?),
        ("config".into(), crate::checkpoint::config_json(&cfg)),
        (
            "layouts".into(),
            "input [2,P,P]; graph.* NCHW as the training graph holds them; f32.* and int8.* [H,W,C] as the engines hold them"
                .into(),
        ),
        ("program".into(), format!("homnet {}", env!("CARGO_PKG_VERSION"))),
    ];

    // The f32 engine and the training graph (f32 weights file).
    let mut f32_taps: Taps = Vec::new();
    let mut graph: Vec<(String, Tensor)> = Vec::new();
    if !main_is_int8 {
        let (net, store) = crate::checkpoint::read_graph(&req.model)?;
        let bytes = read_file(&req.model)?;
        let file = SafeTensors::parse(&bytes).map_err(|e| file_error(&req.model, e))?;
        let m = F32Model::from_weights_file(&file).map_err(|e| file_error(&req.model, e))?;
        let plan = Plan::new(&m.config, Precision::F32)?;
        let mut arena = vec![0u8; plan.arena_bytes];
        let mut out = vec![0.0f32; cfg.outputs];
        homnet_core::infer::f32::forward_traced(
            &m,
            &plan,
            &input,
            &mut arena,
            &mut out,
            Kernels::Fast,
            &mut collect(&mut f32_taps),
        )?;
        let mut net = net;
        let mut tape = Tape::new(&store);
        let x = tape.input(Tensor::new(&[1, 2, side, side], input.clone())?)?;
        let mut seen: Vec<(String, homnet_core::autodiff::Var)> = Vec::new();
        net.forward_observed(&mut tape, x, false, &Rng::new(0), &mut |name, v| seen.push((name, v)))?;
        for (name, v) in seen {
            graph.push((name, tape.value(v)?.clone()));
        }
    }
    // The int8 engine.
    let mut int8_taps: Taps = Vec::new();
    if let Some(p) = &int8_path {
        let bytes = read_file(p)?;
        let file = SafeTensors::parse(&bytes).map_err(|e| file_error(p, e))?;
        let q = Int8Model::from_file(&file).map_err(|e| file_error(p, e))?;
        if q.config != cfg {
            return Err(Error::Config(format!(
                "{} is another network ({:?}) than {} ({:?})",
                p.display(),
                q.config,
                req.model.display(),
                cfg
            )));
        }
        let plan = Plan::new(&q.config, Precision::Int8)?;
        let mut arena = vec![0u8; plan.arena_bytes];
        let mut out = vec![0.0f32; cfg.outputs];
        homnet_core::infer::int8::forward_traced(
            &q,
            &plan,
            &input,
            &mut arena,
            &mut out,
            Kernels::Fast,
            &mut collect(&mut int8_taps),
        )?;
        if !main_is_int8 {
            metadata.push(("int8_model".into(), crate::provenance::describe(std::slice::from_ref(p))?));
        }
    }

    for (name, t) in &graph {
        tensors.push((format!("graph.{name}"), Dtype::F32, t.shape().to_vec(), f32_bytes(t.data())));
    }
    for (point, shape, v, _) in &f32_taps {
        tensors.push((format!("f32.{}", point.name()), Dtype::F32, shape.to_vec(), f32_bytes(v)));
    }
    for (point, shape, real, codes) in &int8_taps {
        match codes {
            Some((q, scale)) => {
                let n = point.name();
                tensors.push((
                    format!("int8.{n}.codes"),
                    Dtype::I8,
                    shape.to_vec(),
                    q.iter().map(|&c| c as u8).collect(),
                ));
                tensors.push((format!("int8.{n}.scale"), Dtype::F32, vec![1], scale.to_le_bytes().to_vec()));
            }
            None => tensors.push((format!("int8.{}", point.name()), Dtype::F32, shape.to_vec(), f32_bytes(real))),
        }
    }

    // The summary, per engine layer.
    let graph_node = |point: Point| -> Option<&Tensor> {
        let want = match point {
            Point::Input => return None,
            Point::Conv(i) => {
                let pooled = cfg.pool_after.contains(&(i + 1));
                if pooled {
                    format!("pool{}", i + 1)
                } else {
                    format!("relu{}", i + 1)
                }
            }
            Point::Fc1 => "fc1_relu".into(),
            Point::Fc2 => "fc2".into(),
        };
        graph.iter().find(|(n, _)| *n == want).map(|(_, t)| t)
    };
    let points: Vec<(Point, [usize; 3])> = if f32_taps.is_empty() {
        int8_taps.iter().map(|t| (t.0, t.1)).collect()
    } else {
        f32_taps.iter().map(|t| (t.0, t.1)).collect()
    };
    let mut rows = Vec::new();
    for (point, shape) in points {
        let f = f32_taps.iter().find(|t| t.0 == point);
        let q = int8_taps.iter().find(|t| t.0 == point);
        let row = LayerRow {
            name: point.name(),
            shape,
            f32_max_abs: f.map(|t| t.2.iter().fold(0.0f32, |m, v| m.max(v.abs()))),
            graph_vs_f32: f.zip(graph_node(point)).map(|(t, g)| max_abs_diff(&t.2, &nchw_to_nhwc(g))),
            int8_vs_f32: f.zip(q).map(|(t, q)| max_abs_diff(&t.2, &q.2)),
            saturated: q.and_then(|q| q.3.as_ref()).map(|(codes, _)| {
                codes.iter().filter(|&&c| c.unsigned_abs() >= 127).count() as f64 / codes.len().max(1) as f64
            }),
        };
        rows.push(row);
    }
    Ok(Trace { tensors, metadata, rows })
}

/// Writes the trace's tensors as a sealed safetensors file (atomically).
pub fn write_trace(trace: &Trace, out: &Path) -> Result<()> {
    let mut meta = trace.metadata.clone();
    meta.push(("checksum".into(), homnet_core::format::checksum::PLACEHOLDER.into()));
    let bytes = serialize(&trace.tensors, &meta);
    crate::atomic::write_atomically(out, |w, tmp| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(tmp, e))
    })
}

/// The summary as a markdown table.
pub fn summary_table(rows: &[LayerRow]) -> String {
    let num = |v: Option<f32>| v.map_or("-".to_string(), |x| format!("{x:.3e}"));
    let mut s = String::from(
        "| layer | shape [H, W, C] | f32 max abs | graph vs f32 engine | f32 vs int8 (dequantised) | int8 at the clamp |\n|---|---|---:|---:|---:|---:|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {:?} | {} | {} | {} | {} |\n",
            r.name,
            r.shape,
            num(r.f32_max_abs),
            num(r.graph_vs_f32),
            num(r.int8_vs_f32),
            r.saturated.map_or("-".to_string(), |v| format!("{:.2}%", 100.0 * v))
        ));
    }
    s
}
