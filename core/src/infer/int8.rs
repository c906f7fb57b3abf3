//! The int8 forward pass over a planned arena: NHWC int8 activations, per-channel int8 weights,
//! int32 accumulation, fused bias + requantisation + ReLU + clamp, 2x2 max pool on int8
//! (exact: max commutes with the monotone requantisation), FC2 dequantised to f32.
//!
//! The model is borrowed from the weights file's bytes ([`Int8Model::from_file`]), so on a
//! board the weights stay in flash; only the small per-layer tables are allocated, once, at
//! load.

use super::plan::{as_i8, as_words, check_call, conv_geometry, Carved, Plan, Precision};
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors, TensorView};
use crate::kernels::nhwc::dots_int8::{dots, dots_reference, requantize, requantize_pixels};
use crate::kernels::nhwc::requant::{quantize_value, Requant};
use crate::kernels::nhwc::rows::{chunk_pairs, chunks, conv_layer, conv_layer_by_rows, PAR_PIXELS, PAR_ROWS};
use crate::kernels::nhwc::{padded, taps, winograd, ConvGeom};
use crate::model::config::parse_net_config;
use crate::model::NetConfig;
use std::prelude::v1::*;

pub const FORMAT: &str = crate::format::INT8;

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
    /// Per conv layer, how the fast kernels run it on this CPU (chosen, and any re-laid
    /// weights made, once at load).
    pub fast_convs: Vec<FastConv>,
}

/// How the fast kernels run one conv layer. All three give the portable kernels' bits.
#[derive(Debug, Clone)]
pub enum FastConv {
    /// im2col rows and the int8 dot-product kernel ([`dots`]): any shape, any CPU.
    Dots,
    /// Exact integer Winograd F(2x2, 3x3) ([`winograd`]; x86_64 with AVX2 or AArch64 with NEON,
    /// eligible shapes).
    Winograd(winograd::Weights),
    /// Tap by tap on channel pairs, for narrow inputs ([`taps`]; x86_64 with AVX2).
    Taps(taps::Weights),
}

impl FastConv {
    /// The fastest way this CPU has for a layer. With AVX-512 VNNI the dot kernel's `vpdpbusd`
    /// (64 products per instruction) outruns Winograd on 256-bit `vpmaddwd` (16 products, 2.25x
    /// fewer needed) on paper, so eligible layers stay on [`FastConv::Dots`] there; that choice
    /// is from instruction counts, not measured (no VNNI machine here).
    pub fn choose(w: &[i8], g: &ConvGeom) -> FastConv {
        if winograd::available() && winograd::eligible(g) && !crate::kernels::simd::vnni_available() {
            FastConv::Winograd(winograd::Weights::new(w, g))
        } else if taps::available() && taps::eligible(g) {
            FastConv::Taps(taps::Weights::new(w, g))
        } else {
            FastConv::Dots
        }
    }
}

pub use super::Kernels;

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
    /// Reads and validates a `homnet-int8` file (version 2, or 1 unchecked): format, checksum, config, every tensor's dtype and
    /// shape against the config, requantisation parameters in range.
    pub fn from_file(f: &SafeTensors<'a>) -> Result<Int8Model<'a>> {
        let bad = |detail: String| Error::InvalidArgument { op: "Int8Model", detail };
        crate::format::check_format(f.meta("format"), FORMAT, f.checked)?;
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
        let fast_convs = geo.iter().zip(&convs).map(|(g, l)| FastConv::choose(l.weights, g)).collect();
        Ok(Int8Model { config, input_scale, convs, fc1, fc2, metadata: f.metadata.clone(), fast_convs })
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
    let mut tab = Params { bias, rq };

    for y in 0..p {
        for x in 0..p {
            for c in 0..2 {
                src[(y * p + x) * 2 + c] = quantize_value(input[c * p * p + y * p + x], m.input_scale, -127, 127) as i8;
            }
        }
    }
    for (i, (g, l)) in plan.geometry.iter().zip(&m.convs).enumerate() {
        decode(l, &mut tab);
        let (co, kp) = (g.cout, g.k_pad);
        let (bias, rq) = (&tab.bias[..co], &tab.rq[..co]);
        match (kernels, &m.fast_convs[i]) {
            (Kernels::Fast, FastConv::Winograd(wl)) => winograd::layer(g, wl, src, dst, cols, acc, bias, rq),
            (Kernels::Fast, FastConv::Taps(wl)) => {
                let s = g.side;
                conv_layer_by_rows(g, dst, rows, |y0, n, out| {
                    chunk_pairs(&mut acc[..n * s * co], PAR_PIXELS * co, out, PAR_PIXELS * co, |j, a, o| {
                        taps::pixel_sums(g, wl, src, y0 * s + j * PAR_PIXELS, a.len() / co, a);
                        requantize_pixels(a, co, bias, rq, true, o);
                    })
                });
            }
            (Kernels::Fast, FastConv::Dots) => conv_layer(g, src, dst, cols, rows, |cols, n, y| {
                chunk_pairs(&mut acc[..n * co], PAR_PIXELS * co, y, PAR_PIXELS * co, |i, a, o| {
                    let n = a.len() / co;
                    dots(l.weights, co, &cols[i * PAR_PIXELS * kp..][..n * kp], n, kp, a);
                    requantize_pixels(a, co, bias, rq, true, o);
                })
            }),
            (Kernels::Reference, _) => conv_layer(g, src, dst, cols, rows, |cols, n, y| {
                let acc = &mut acc[..n * co];
                dots_reference(l.weights, co, cols, n, kp, acc);
                for (a, o) in acc.chunks_exact(co).zip(y.chunks_exact_mut(co)) {
                    requantize(a, bias, rq, true, o);
                }
            }),
        }
        core::mem::swap(&mut src, &mut dst);
    }
    // FC1 on the NHWC-flattened features (its columns were permuted to this order).
    let flat = cfg.flat_features();
    cols[..flat].copy_from_slice(&src[..flat]);
    cols[flat..m.fc1.k_pad].fill(0);
    decode(&m.fc1, &mut tab);
    linear(&m.fc1, cols, &mut acc[..cfg.fc], kernels);
    requantize(&acc[..cfg.fc], &tab.bias[..cfg.fc], &tab.rq[..cfg.fc], true, &mut dst[..cfg.fc]);
    dst[cfg.fc..m.fc2.k_pad].fill(0);
    linear(&m.fc2, dst, &mut acc[..cfg.outputs], kernels);
    let dq = m.fc2.dequant.as_ref().expect("output layer");
    for (c, o) in out.iter_mut().enumerate() {
        *o = (acc[c] as i64 + m.fc2.bias.i32_at(c) as i64) as f32 * dq.f32_at(c);
    }
    Ok(())
}

/// acc = W x for one column `x` (k_pad long); the fast path splits the rows over threads.
fn linear(l: &QLayer, x: &[i8], acc: &mut [i32], kernels: Kernels) {
    let kp = l.k_pad;
    match kernels {
        Kernels::Reference => dots_reference(l.weights, l.rows, x, 1, kp, acc),
        Kernels::Fast => chunks(acc, PAR_ROWS, |i, a| {
            dots(&l.weights[i * PAR_ROWS * kp..][..a.len() * kp], a.len(), &x[..kp], 1, kp, a)
        }),
    }
}
