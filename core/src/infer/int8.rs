//! The int8 forward pass over a planned arena: NHWC int8 activations, per-channel int8 weights,
//! int32 accumulation, fused bias + requantisation + ReLU + clamp, 2x2 max pool on int8
//! (exact: max commutes with the monotone requantisation), FC2 dequantised to f32.
//!
//! The model is borrowed from the weights file's bytes ([`Int8Model::from_file`]), so on a
//! board the weights stay in flash; only the small per-layer tables are allocated, once, at
//! load.

use super::plan::{as_i8, as_words, check_call, conv_geometry, Carved, ConvGeom, Plan, Precision};
use crate::error::{Error, Result};
use crate::format::parse_net_config;
use crate::format::safetensors::{Dtype, SafeTensors, TensorView};
use crate::kernels::int8::{dots, dots_reference, padded, requantize};
use crate::model::NetConfig;
use crate::quant::requant::{quantize_value, Requant};
use std::prelude::v1::*;

pub const FORMAT: &str = "homnet-int8/1";

/// One quantised layer, borrowed from the file.
#[derive(Debug, Clone)]
pub struct QLayer<'a> {
    /// Output channels.
    pub rows: usize,
    pub k_pad: usize,
    /// [rows][k_pad]; conv columns ordered (ky, kx, cin), FC1 columns in NHWC flatten order.
    pub weights: &'a [i8],
    pub bias: TensorView<'a>,
    /// Hidden layers: requantisation per channel. Output layer: empty.
    pub multiplier: Option<TensorView<'a>>,
    pub shift: Option<TensorView<'a>>,
    /// Output layer: y = acc * dequant[c].
    pub dequant: Option<TensorView<'a>>,
}

#[derive(Debug, Clone)]
pub struct Int8Model<'a> {
    pub config: NetConfig,
    pub input_scale: f32,
    pub convs: Vec<QLayer<'a>>,
    pub fc1: QLayer<'a>,
    pub fc2: QLayer<'a>,
    pub metadata: Vec<(String, String)>,
}

/// Which dot-product kernel to run: the plain loops or the fastest this CPU has (same bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    Reference,
    Fast,
}

fn layer<'a>(f: &SafeTensors<'a>, name: &str, rows: usize, k: usize, output: bool) -> Result<QLayer<'a>> {
    let k_pad = padded(k);
    let w = f.expect(&format!("{name}.weight_q"), Dtype::I8, &[rows, k_pad])?;
    let weights = w.as_i8().expect("I8 checked");
    let bias = f.expect(&format!("{name}.bias_q"), Dtype::I32, &[rows])?.clone();
    if output {
        let dequant = f.expect(&format!("{name}.dequant"), Dtype::F32, &[rows])?.clone();
        if (0..rows).any(|c| !dequant.f32_at(c).is_finite()) {
            return Err(Error::InvalidArgument { op: "Int8Model", detail: format!("{name}.dequant is not finite") });
        }
        return Ok(QLayer { rows, k_pad, weights, bias, multiplier: None, shift: None, dequant: Some(dequant) });
    }
    let multiplier = f.expect(&format!("{name}.multiplier"), Dtype::I32, &[rows])?.clone();
    let shift = f.expect(&format!("{name}.shift"), Dtype::U8, &[rows])?.clone();
    for c in 0..rows {
        let (m, s) = (multiplier.i32_at(c), shift.bytes[c]);
        if m < 0 || !(1..=62).contains(&s) {
            return Err(Error::InvalidArgument {
                op: "Int8Model",
                detail: format!("{name}: channel {c} has multiplier {m} and shift {s} (need m >= 0, 1 <= shift <= 62)"),
            });
        }
    }
    // The padding columns must be zero (the kernels sum them).
    if k_pad > k && (0..rows).any(|r| weights[r * k_pad + k..(r + 1) * k_pad].iter().any(|&v| v != 0)) {
        return Err(Error::InvalidArgument { op: "Int8Model", detail: format!("{name}: non-zero padding weights") });
    }
    Ok(QLayer { rows, k_pad, weights, bias, multiplier: Some(multiplier), shift: Some(shift), dequant: None })
}

impl<'a> Int8Model<'a> {
    /// Reads and validates a `homnet-int8/1` file: format, config, every tensor's dtype and
    /// shape against the config, requantisation parameters in range.
    pub fn from_file(f: &SafeTensors<'a>) -> Result<Int8Model<'a>> {
        let bad = |detail: String| Error::InvalidArgument { op: "Int8Model", detail };
        if f.meta("format") != Some(FORMAT) {
            return Err(bad(format!("metadata 'format' is {:?}, expected '{FORMAT}'", f.meta("format"))));
        }
        let config = parse_net_config(f.meta("config").ok_or_else(|| bad("metadata 'config' is missing".into()))?)?;
        let input_scale = f.expect("input_scale", Dtype::F32, &[1])?.f32_at(0);
        if !(input_scale > 0.0 && input_scale.is_finite()) {
            return Err(bad(format!("input_scale is {input_scale}")));
        }
        let geo = conv_geometry(&config);
        let convs = geo
            .iter()
            .enumerate()
            .map(|(i, g)| layer(f, &format!("conv{}", i + 1), g.cout, g.k, false))
            .collect::<Result<Vec<_>>>()?;
        let fc1 = layer(f, "fc1", config.fc, config.flat_features(), false)?;
        let fc2 = layer(f, "fc2", config.outputs, padded(config.fc), true)?;
        Ok(Int8Model { config, input_scale, convs, fc1, fc2, metadata: f.metadata.clone() })
    }
}

/// im2col of output rows y0 .. y0 + n of a 3x3 same conv on NHWC `x`: one k_pad row per pixel,
/// columns (ky, kx, cin), zero outside the image and in the padding.
pub(crate) fn im2col_rows<T: Copy + Default>(x: &[T], g: &ConvGeom, y0: usize, n: usize, cols: &mut [T]) {
    let (s, c) = (g.side, g.cin);
    for dy in 0..n {
        let y = y0 + dy;
        for xo in 0..s {
            let row = &mut cols[(dy * s + xo) * g.k_pad..][..g.k_pad];
            for ky in 0..3 {
                for kx in 0..3 {
                    let dst = &mut row[(ky * 3 + kx) * c..][..c];
                    let (sy, sx) = (y as isize + ky as isize - 1, xo as isize + kx as isize - 1);
                    if sy >= 0 && sx >= 0 && (sy as usize) < s && (sx as usize) < s {
                        dst.copy_from_slice(&x[(sy as usize * s + sx as usize) * c..][..c]);
                    } else {
                        dst.fill(T::default());
                    }
                }
            }
            row[g.k..].fill(T::default());
        }
    }
}

/// 2x2 max pool of two NHWC rows (`rows`: [2][s][c]) into one output row.
pub(crate) fn pool_rows<T: Copy + PartialOrd>(rows: &[T], s: usize, c: usize, out: &mut [T]) {
    for xo in 0..s / 2 {
        for ch in 0..c {
            let v = |dy: usize, dx: usize| rows[(dy * s + 2 * xo + dx) * c + ch];
            let mut m = v(0, 0);
            for (dy, dx) in [(0, 1), (1, 0), (1, 1)] {
                if v(dy, dx) > m {
                    m = v(dy, dx);
                }
            }
            out[xo * c + ch] = m;
        }
    }
}

struct Params<'b> {
    bias: &'b mut [i32],
    rq: &'b mut [Requant],
}

fn decode(l: &QLayer, p: &mut Params) {
    for c in 0..l.rows {
        p.bias[c] = l.bias.i32_at(c);
        if let (Some(m), Some(s)) = (&l.multiplier, &l.shift) {
            p.rq[c] = Requant { multiplier: m.i32_at(c), shift: s.bytes[c] as u32 };
        }
    }
}

/// The int8 forward pass: `input` is [2][P][P] (A then B), normalised as the training input
/// (`model::heads::normalize_input`); `out` receives the head's outputs, dequantised.
pub fn forward(
    m: &Int8Model,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
) -> Result<()> {
    let cfg = &m.config;
    let p = cfg.input;
    check_call("infer::int8", plan, cfg, Precision::Int8, input, out)?;
    let dot = match kernels {
        Kernels::Reference => dots_reference,
        Kernels::Fast => dots,
    };
    let mut carved = Carved::new(plan, arena)?;
    let mut src = as_i8(carved.take("act0"));
    let mut dst = as_i8(carved.take("act1"));
    let cols = as_i8(carved.take("cols"));
    let rows = as_i8(carved.take("rows"));
    let acc: &mut [i32] = as_words(carved.take("acc"));
    let params = carved.take("params");
    let widest = params.len() / 12;
    let (pb, prq) = params.split_at_mut(4 * widest);
    let bias: &mut [i32] = as_words(pb);
    // SAFETY: Requant is two 4-byte integers (i32, u32), any bit pattern valid, and the region
    // is 64-byte aligned and 8 * widest bytes long.
    let rq: &mut [Requant] = unsafe {
        let (pre, mid, _) = prq.align_to_mut::<Requant>();
        debug_assert!(pre.is_empty());
        mid
    };
    let mut par = Params { bias, rq };

    for y in 0..p {
        for x in 0..p {
            for c in 0..2 {
                src[(y * p + x) * 2 + c] = quantize_value(input[c * p * p + y * p + x], m.input_scale, -127, 127) as i8;
            }
        }
    }
    for (g, l) in plan.geometry.iter().zip(&m.convs) {
        decode(l, &mut par);
        let (s, co) = (g.side, g.cout);
        let mut y0 = 0;
        while y0 < s {
            let n = (s - y0).min(2);
            im2col_rows(src, g, y0, n, cols);
            dot(l.weights, co, cols, n * s, g.k_pad, acc);
            for pix in 0..n * s {
                requantize(&acc[pix * co..][..co], &par.bias[..co], &par.rq[..co], true, &mut rows[pix * co..][..co]);
            }
            if g.pool {
                pool_rows(&rows[..2 * s * co], s, co, &mut dst[(y0 / 2) * (s / 2) * co..][..(s / 2) * co]);
            } else {
                dst[y0 * s * co..][..n * s * co].copy_from_slice(&rows[..n * s * co]);
            }
            y0 += n;
        }
        core::mem::swap(&mut src, &mut dst);
    }
    // FC1 on the NHWC-flattened features (its columns were permuted to this order).
    let flat = cfg.flat_features();
    cols[..flat].copy_from_slice(&src[..flat]);
    cols[flat..m.fc1.k_pad].fill(0);
    decode(&m.fc1, &mut par);
    dot(m.fc1.weights, cfg.fc, cols, 1, m.fc1.k_pad, acc);
    requantize(&acc[..cfg.fc], &par.bias[..cfg.fc], &par.rq[..cfg.fc], true, &mut dst[..cfg.fc]);
    dst[cfg.fc..m.fc2.k_pad].fill(0);
    dot(m.fc2.weights, cfg.outputs, dst, 1, m.fc2.k_pad, acc);
    let dq = m.fc2.dequant.as_ref().expect("output layer");
    for (c, o) in out.iter_mut().enumerate() {
        *o = (acc[c] as i64 + m.fc2.bias.i32_at(c) as i64) as f32 * dq.f32_at(c);
    }
    Ok(())
}
