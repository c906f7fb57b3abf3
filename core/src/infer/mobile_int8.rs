//! The mobile network's int8 forward pass (`Arch::Mobile`), over a caller-provided arena
//! planned once ([`MobilePlan::for_precision`] with [`Precision::Int8`]).
//!
//! The arithmetic is the plain int8 engine's (module docs of `quant`): NHWC int8 activations,
//! symmetric per tensor; per-channel int8 weights; int32 sums; bias, fixed-point
//! requantisation, ReLU and the clamp fused after each sum. Per layer:
//!
//! - the stem: im2col rows of the 3x3 stride-2 conv, the int8 dot products, the epilogue;
//! - the depthwise 3x3 conv: per output value the bias, then the 9 taps in order (ky, kx) in
//!   int32, then that channel's requantisation, ReLU, clamp;
//! - the pointwise 1x1 conv: the dot products over a pixel's channels, the epilogue, requantised
//!   straight to the layer's output scale; where the layer is residual, its input is then added
//!   after its own fixed-point rescale to that scale (`add<n>.multiplier` / `.shift`, rounding
//!   half away from zero) and the sum clamped to 127 (both terms are >= 0);
//! - FC1 on the NHWC-flattened features, FC2 dequantised to f32.
//!
//! Integer sums are exact in any order, so the fast mode (the dot products on the AVX2, AVX-512
//! VNNI, NEON or SMLAD kernel; the vector epilogue) gives the reference's bits on every CPU.

use super::int8::{layer, QLayer};
use super::mobile::MobilePlan;
use super::plan::{Precision, Region, ALIGN};
use super::Kernels;
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors};
use crate::kernels::nhwc::dots_int8::{dots, dots_reference, requantize, requantize_pixels};
use crate::kernels::nhwc::padded;
use crate::kernels::nhwc::requant::{quantize_pair_interleaved, Requant};
use crate::model::config::{parse_net_config, Arch, MobileLayer};
use crate::model::NetConfig;
use std::prelude::v1::*;

/// One int8 layer, decoded once at load: weights as the kernels read them, bias and
/// requantisation per output channel.
#[derive(Debug, Clone, PartialEq)]
pub struct MobileQLayer {
    /// Output channels.
    pub rows: usize,
    /// Inputs per output, padded (the depthwise layer: 9 taps, not padded).
    pub k_pad: usize,
    /// The stem, pointwise, FC layers: \[rows\]\[k_pad\]; the depthwise layer: \[9\]\[rows\]
    /// (tap-major, so a pixel's channels are contiguous).
    pub weights: Vec<i8>,
    /// \[rows\] int32.
    pub bias: Vec<i32>,
    /// \[rows\] requantisations (empty for the head).
    pub requant: Vec<Requant>,
    /// The real value of one output code (the head: 0, it is dequantised per channel).
    pub output_scale: f32,
}

/// One layer of the int8 mobile network.
#[derive(Debug, Clone, PartialEq)]
pub struct MobileInt8Layer {
    /// The layer's shape.
    pub shape: MobileLayer,
    /// Input side.
    pub side_in: usize,
    /// The depthwise conv (not in the stem).
    pub depthwise: Option<MobileQLayer>,
    /// The stem's 3x3 conv or the pointwise conv.
    pub conv: MobileQLayer,
    /// A residual layer's rescale of its input to the output's scale.
    pub skip: Option<Requant>,
}

/// A quantised mobile network (from a `homnet-int8` file whose config says `"arch":"mobile"`).
#[derive(Debug, Clone, PartialEq)]
pub struct MobileInt8Model {
    /// The architecture.
    pub config: NetConfig,
    /// The real value of one input code.
    pub input_scale: f32,
    /// The stem, then the depthwise-separable layers.
    pub layers: Vec<MobileInt8Layer>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: MobileQLayer,
    /// The head: y = (acc + bias) * dequant\[c\].
    pub fc2: MobileQLayer,
    /// The head's dequantisation per output.
    pub dequant: Vec<f32>,
}

fn decoded(l: &QLayer<'_>, depthwise: bool) -> MobileQLayer {
    let rows = l.rows;
    let weights = if depthwise {
        // File: [rows][k_pad] with 9 used columns; engine: [9][rows].
        let mut w = vec![0i8; 9 * rows];
        for c in 0..rows {
            for tap in 0..9 {
                w[tap * rows + c] = l.weights[c * l.k_pad + tap];
            }
        }
        w
    } else {
        l.weights[..rows * l.k_pad].to_vec()
    };
    let bias = (0..rows).map(|c| l.bias.i32_at(c)).collect();
    let requant = match (&l.multiplier, &l.shift) {
        (Some(m), Some(s)) => (0..rows).map(|c| Requant { multiplier: m.i32_at(c), shift: s[c] as u32 }).collect(),
        _ => Vec::new(),
    };
    MobileQLayer {
        rows,
        k_pad: if depthwise { 9 } else { l.k_pad },
        weights,
        bias,
        requant,
        output_scale: l.output_scale.unwrap_or(0.0),
    }
}

impl MobileInt8Model {
    /// Reads and validates a `homnet-int8` file of a mobile network (format, checksum, config,
    /// every tensor's dtype and shape, requantisation parameters in range, zero padding).
    pub fn from_file(f: &SafeTensors<'_>) -> Result<MobileInt8Model> {
        let bad = |detail: String| Error::InvalidArgument { op: "MobileInt8Model", detail };
        crate::format::check_format(f.meta("format"), crate::format::INT8, f.checked)?;
        let config = parse_net_config(f.meta("config").ok_or_else(|| bad("metadata 'config' is missing".into()))?)?;
        if config.arch != Arch::Mobile {
            return Err(bad("not a mobile network (the plain one runs on infer::int8)".into()));
        }
        let load = |e: super::load::LoadError| bad(format!("{e}"));
        let input_scale = f.expect("input_scale", Dtype::F32, &[1])?.f32_at(0);
        if !(input_scale > 0.0 && input_scale.is_finite()) {
            return Err(bad("tensor 'input_scale' is not a positive finite number".into()));
        }
        let mut layers = Vec::new();
        let mut side_in = config.input;
        for (i, l) in config.mobile_layers().enumerate() {
            let n = i + 1;
            let (depthwise, conv, skip) = if l.stem {
                (None, decoded(&layer(f, &format!("conv{n}"), l.cout, 9 * l.cin, false).map_err(load)?, false), None)
            } else {
                let dw = decoded(&layer(f, &format!("dw{n}"), l.cin, 9, false).map_err(load)?, true);
                let pw = decoded(&layer(f, &format!("conv{n}"), l.cout, l.cin, false).map_err(load)?, false);
                let skip = if l.residual {
                    let m = f.expect(&format!("add{n}.multiplier"), Dtype::I32, &[1])?.i32_at(0);
                    let s = f.expect(&format!("add{n}.shift"), Dtype::U8, &[1])?.bytes[0];
                    if m < 0 || !(1..=62).contains(&s) {
                        return Err(bad(format!("add{n}: the multiplier is negative or the shift outside 1..=62")));
                    }
                    Some(Requant { multiplier: m, shift: s as u32 })
                } else {
                    None
                };
                (Some(dw), pw, skip)
            };
            layers.push(MobileInt8Layer { shape: l, side_in, depthwise, conv, skip });
            side_in = l.side_out;
        }
        let fc1 = decoded(&layer(f, "fc1", config.fc, config.flat_features(), false).map_err(load)?, false);
        let head = layer(f, "fc2", config.outputs, padded(config.fc), true).map_err(load)?;
        let dq = head.dequant.expect("an output layer has its dequantisation");
        let dequant = (0..config.outputs).map(|c| dq.f32_at(c)).collect();
        let fc2 = decoded(&head, false);
        Ok(MobileInt8Model { config, input_scale, layers, fc1, fc2, dequant })
    }
}

impl MobileInt8Model {
    /// Per layer, what runs it on this CPU's fast path: (`out<n>`, e.g. "im2col + dots_int8
    /// avx2" for the stem, "depthwise rows + dots_int8 vnni" after it), then FC1 and FC2.
    pub fn layer_kernels(&self) -> Vec<(String, String)> {
        use crate::kernels::nhwc::dots_int8::kernel_name;
        let mut v: Vec<(String, String)> = self
            .layers
            .iter()
            .enumerate()
            .map(|(i, l)| {
                let what = if l.shape.stem {
                    format!("im2col + dots_int8 {}", kernel_name(false))
                } else {
                    let add = if l.skip.is_some() { " + residual add" } else { "" };
                    format!("depthwise rows + dots_int8 {}{add}", kernel_name(true))
                };
                (format!("out{}", i + 1), what)
            })
            .collect();
        v.push(("fc1".into(), format!("dots_int8 {}", kernel_name(true))));
        v.push(("fc2".into(), format!("dots_int8 {}", kernel_name(true))));
        v
    }
}

/// The arena's byte view of region `r` (`base` is the 64-byte aligned start).
fn bytes_of<'a>(base: *mut u8, r: &Region, n: usize) -> &'a mut [i8] {
    debug_assert!(n <= r.bytes);
    // SAFETY: the region lies inside the arena (the plan's arena_bytes counted it, `forward`
    // checked the arena's length); the pass never holds two views of overlapping live regions
    // (MobilePlan::live_regions_are_disjoint; tested for every preset). i8 has no invalid bits.
    unsafe { core::slice::from_raw_parts_mut(base.add(r.offset) as *mut i8, n) }
}

/// The arena's int32 view of region `r`.
fn ints_of<'a>(base: *mut u8, r: &Region, n: usize) -> &'a mut [i32] {
    debug_assert!(n * 4 <= r.bytes);
    // SAFETY: as `bytes_of`; the region starts 64-byte aligned and any bits are a valid i32.
    unsafe { core::slice::from_raw_parts_mut(base.add(r.offset) as *mut i32, n) }
}

/// What [`forward_traced`] shows each layer's output to: its name (`dw<n>`, `out<n>`, `fc1`),
/// shape (\[H, W, C\], NHWC), codes and the real value of one code.
pub type Int8Tap<'a> = dyn FnMut(&str, [usize; 3], &[i8], f32) + 'a;

/// The mobile network's int8 forward pass: `input` \[2\]\[P\]\[P\] normalised (A then B), `out` the
/// head's outputs, dequantised.
pub fn forward(
    m: &MobileInt8Model,
    plan: &MobilePlan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
) -> Result<()> {
    forward_traced(m, plan, input, arena, out, kernels, &mut |_, _, _, _| {})
}

/// [`forward`], showing `tap` every layer's output as it leaves the layer.
pub fn forward_traced(
    m: &MobileInt8Model,
    plan: &MobilePlan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
    tap: &mut Int8Tap<'_>,
) -> Result<()> {
    let cfg = &m.config;
    if plan.config != *cfg || plan.precision != Precision::Int8 {
        return Err(Error::InvalidArgument {
            op: "infer::mobile_int8",
            detail: "the plan is not this model's int8 plan".into(),
        });
    }
    let p = cfg.input;
    if input.len() != 2 * p * p || out.len() != cfg.outputs {
        return Err(Error::Shape {
            op: "infer::mobile_int8",
            expected: format!("input 2x{p}x{p} and {} outputs", cfg.outputs),
            got: format!("input {} and {} outputs", input.len(), out.len()),
        });
    }
    crate::error::check_finite("infer::mobile_int8", "input", input)?;
    if arena.len() < plan.arena_bytes {
        return Err(Error::InvalidArgument {
            op: "infer::mobile_int8",
            detail: format!("arena of {} bytes, the plan needs {}", arena.len(), plan.arena_bytes),
        });
    }
    let skip = arena.as_ptr().align_offset(ALIGN);
    let base = arena[skip..].as_mut_ptr();
    let region = |i: usize| (&plan.regions[i], plan.elements[i]);
    let cols_r = plan.region("cols").expect("planned");
    let cols = bytes_of(base, cols_r, cols_r.bytes);
    let acc_r = plan.region("acc").expect("int8 plans have one");
    let acc = ints_of(base, acc_r, acc_r.bytes / 4);
    let dot = |w: &[i8], rows: usize, x: &[i8], n: usize, kp: usize, y: &mut [i32]| match kernels {
        Kernels::Reference => dots_reference(w, rows, x, n, kp, y),
        Kernels::Fast | Kernels::FastFma => dots(w, rows, x, n, kp, y),
    };
    let epilogue = |a: &[i32], l: &MobileQLayer, y: &mut [i8]| match kernels {
        Kernels::Reference => {
            for (ap, yp) in a.chunks_exact(l.rows).zip(y.chunks_exact_mut(l.rows)) {
                requantize(ap, &l.bias, &l.requant, true, yp);
            }
        }
        Kernels::Fast | Kernels::FastFma => requantize_pixels(a, l.rows, &l.bias, &l.requant, true, y),
    };
    {
        let (r, n) = region(0);
        let x = bytes_of(base, r, n);
        quantize_pair_interleaved(&input[..p * p], &input[p * p..], m.input_scale, x);
    }
    let mut cur = 0usize;
    let mut t = 1usize;
    for l in &m.layers {
        let s = l.shape;
        let (si, so) = (l.side_in, s.side_out);
        let (ri, ni) = region(cur);
        let x: &[i8] = bytes_of(base, ri, ni);
        let src: &[i8] = match &l.depthwise {
            None => x,
            Some(dw) => {
                let (rd, nd) = region(t);
                let y = bytes_of(base, rd, nd);
                match kernels {
                    Kernels::Reference => depthwise(x, si, s.cin, s.stride, dw, y, so),
                    Kernels::Fast | Kernels::FastFma => depthwise_rows(x, si, s.cin, s.stride, dw, acc, y, so),
                }
                tap(rd.name, [so, so, s.cin], y, dw.output_scale);
                t += 1;
                y
            }
        };
        let (ro, no) = region(t);
        let y = bytes_of(base, ro, no);
        let conv = &l.conv;
        let kp = conv.k_pad;
        for oy in 0..so {
            let a = &mut acc[..so * s.cout];
            let yr = &mut y[oy * so * s.cout..(oy + 1) * so * s.cout];
            if s.stem {
                let c = &mut cols[..so * kp];
                c.fill(0);
                for ox in 0..so {
                    for ky in 0..3 {
                        let iy = (oy * s.stride + ky) as isize - 1;
                        if iy < 0 || iy >= si as isize {
                            continue;
                        }
                        for kx in 0..3 {
                            let ix = (ox * s.stride + kx) as isize - 1;
                            if ix < 0 || ix >= si as isize {
                                continue;
                            }
                            let from = (iy as usize * si + ix as usize) * s.cin;
                            let to = ox * kp + (ky * 3 + kx) * s.cin;
                            c[to..to + s.cin].copy_from_slice(&src[from..from + s.cin]);
                        }
                    }
                }
                dot(&conv.weights, s.cout, c, so, kp, a);
            } else if kp == s.cin {
                dot(&conv.weights, s.cout, &src[oy * so * s.cin..(oy + 1) * so * s.cin], so, kp, a);
            } else {
                let c = &mut cols[..so * kp];
                c.fill(0);
                for ox in 0..so {
                    let from = (oy * so + ox) * s.cin;
                    c[ox * kp..ox * kp + s.cin].copy_from_slice(&src[from..from + s.cin]);
                }
                dot(&conv.weights, s.cout, c, so, kp, a);
            }
            epilogue(a, conv, yr);
            if let Some(rq) = &l.skip {
                // `x` is the layer's input (the plan kept it live through this step), >= 0.
                let xr = &x[oy * so * s.cout..(oy + 1) * so * s.cout];
                for (v, &a) in yr.iter_mut().zip(xr) {
                    *v = (*v as i32 + rq.apply(a as i32)).min(127) as i8;
                }
            }
        }
        tap(ro.name, [so, so, s.cout], &y[..so * so * s.cout], conv.output_scale);
        cur = t;
        t += 1;
    }
    let flat = cfg.flat_features();
    let (rx, nx) = region(cur);
    let x = bytes_of(base, rx, nx);
    cols[..flat].copy_from_slice(&x[..flat]);
    cols[flat..m.fc1.k_pad].fill(0);
    let (r1, n1) = region(t);
    let h = bytes_of(base, r1, n1);
    dot(&m.fc1.weights, cfg.fc, cols, 1, m.fc1.k_pad, &mut acc[..cfg.fc]);
    requantize(&acc[..cfg.fc], &m.fc1.bias, &m.fc1.requant, true, &mut h[..cfg.fc]);
    tap("fc1", [1, 1, cfg.fc], &h[..cfg.fc], m.fc1.output_scale);
    h[cfg.fc..m.fc2.k_pad].fill(0);
    dot(&m.fc2.weights, cfg.outputs, h, 1, m.fc2.k_pad, &mut acc[..cfg.outputs]);
    for (c, o) in out.iter_mut().enumerate() {
        *o = (acc[c] as i64 + m.fc2.bias[c] as i64) as f32 * m.dequant[c];
    }
    Ok(())
}

/// [`depthwise`] a row at a time: the row's int32 sums start at the bias, each tap adds its
/// products over the whole row (contiguous channels, so the loop vectorises), then the vector
/// epilogue ([`requantize_pixels`], [`requantize`]'s bits). Integer sums are exact in any order:
/// the same bits as [`depthwise`] (tests/tests/infer_mobile_int8.rs).
#[allow(clippy::too_many_arguments)]
fn depthwise_rows(
    x: &[i8],
    si: usize,
    c: usize,
    stride: usize,
    l: &MobileQLayer,
    acc: &mut [i32],
    y: &mut [i8],
    so: usize,
) {
    let zero = [0i32; 256];
    let row = &mut acc[..so * c];
    for oy in 0..so {
        for px in row.chunks_exact_mut(c) {
            px.copy_from_slice(&l.bias[..c]);
        }
        for ky in 0..3 {
            let iy = (oy * stride + ky) as isize - 1;
            if iy < 0 || iy >= si as isize {
                continue;
            }
            let xrow = &x[iy as usize * si * c..(iy as usize + 1) * si * c];
            for kx in 0..3 {
                let wt = &l.weights[(ky * 3 + kx) * c..][..c];
                for (ox, px) in row.chunks_exact_mut(c).enumerate() {
                    let ix = (ox * stride + kx) as isize - 1;
                    if ix < 0 || ix >= si as isize {
                        continue;
                    }
                    let xi = &xrow[ix as usize * c..][..c];
                    for ((v, &a), &k) in px.iter_mut().zip(xi).zip(wt) {
                        *v = v.wrapping_add(a as i32 * k as i32);
                    }
                }
            }
        }
        let yr = &mut y[oy * so * c..(oy + 1) * so * c];
        if c <= zero.len() {
            requantize_pixels(row, c, &zero[..c], &l.requant, true, yr);
        } else {
            for (a, o) in row.chunks_exact(c).zip(yr.chunks_exact_mut(c)) {
                for c0 in (0..c).step_by(256) {
                    let n = (c - c0).min(256);
                    requantize(&a[c0..c0 + n], &zero[..n], &l.requant[c0..c0 + n], true, &mut o[c0..c0 + n]);
                }
            }
        }
    }
}

/// 3x3 depthwise convolution, padding 1, in int8: `x` \[si\]\[si\]\[c\] to `y` \[so\]\[so\]\[c\]; per
/// output value the bias, then the taps in order (ky, kx) in int32, then the channel's
/// requantisation, ReLU and the clamp to 127 (`requantize`'s arithmetic).
fn depthwise(x: &[i8], si: usize, c: usize, stride: usize, l: &MobileQLayer, y: &mut [i8], so: usize) {
    let mut acc = [0i32; 64];
    for oy in 0..so {
        for ox in 0..so {
            let o = &mut y[(oy * so + ox) * c..][..c];
            for c0 in (0..c).step_by(64) {
                let n = (c - c0).min(64);
                let a = &mut acc[..n];
                a.copy_from_slice(&l.bias[c0..c0 + n]);
                for ky in 0..3 {
                    let iy = (oy * stride + ky) as isize - 1;
                    if iy < 0 || iy >= si as isize {
                        continue;
                    }
                    for kx in 0..3 {
                        let ix = (ox * stride + kx) as isize - 1;
                        if ix < 0 || ix >= si as isize {
                            continue;
                        }
                        let xi = &x[(iy as usize * si + ix as usize) * c + c0..][..n];
                        let wt = &l.weights[(ky * 3 + kx) * c + c0..][..n];
                        for ((v, &a), &k) in a.iter_mut().zip(xi).zip(wt) {
                            *v = v.wrapping_add(a as i32 * k as i32);
                        }
                    }
                }
                let zero = [0i32; 64];
                requantize(a, &zero[..n], &l.requant[c0..c0 + n], true, &mut o[c0..c0 + n]);
            }
        }
    }
}
