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
use super::load::{open_in_place, LoadError, LoadErrorKind, Name, Source};
use super::mobile::{check_call, padded_pixels, stem_columns, MobilePlan};
use super::plan::{Precision, Region, ALIGN};
use super::Kernels;
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors, Words};
use crate::kernels::nhwc::depthwise_int8;
use crate::kernels::nhwc::dots_int8::{dots, dots_reference, requantize, requantize_pixels};
use crate::kernels::nhwc::padded;
use crate::kernels::nhwc::requant::{quantize_pair_interleaved, Requant};
use crate::list::List;
use crate::model::config::{parse_net_config, Arch, MobileLayer, MAX_CONVS};
use crate::model::NetConfig;
use std::prelude::v1::*;

/// One layer of the int8 mobile network, borrowed from the file.
#[derive(Debug, Clone, Copy, Default)]
pub struct MobileInt8Layer<'a> {
    /// The layer's shape.
    pub shape: MobileLayer,
    /// Input side.
    pub side_in: usize,
    /// The depthwise conv (not in the stem): `cin` rows over 9 taps (\[cin\]\[padded 9\] in the
    /// file; the pass lays each layer's taps out as \[9\]\[cin\] in the arena).
    pub depthwise: Option<QLayer<'a>>,
    /// The stem's 3x3 conv (columns (ky, kx, cin)) or the pointwise conv (columns cin).
    pub conv: QLayer<'a>,
    /// A residual layer's rescale of its input to the output's scale.
    pub skip: Option<Requant>,
}

/// A quantised mobile network borrowed from a `homnet-int8` file whose config says
/// `"arch":"mobile"` ([`MobileInt8Model::from_file`], or [`MobileInt8Model::from_bytes`]
/// allocating nothing, for boards).
#[derive(Debug, Clone)]
pub struct MobileInt8Model<'a> {
    /// The architecture.
    pub config: NetConfig,
    /// The real value of one input code.
    pub input_scale: f32,
    /// The stem, then the depthwise-separable layers.
    pub layers: List<MobileInt8Layer<'a>, MAX_CONVS>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: QLayer<'a>,
    /// The head: y = (acc + bias) * dequant\[c\].
    pub fc2: QLayer<'a>,
}

/// A load error naming tensor `name` (no allocation).
fn fault(name: Name, detail: &'static str) -> LoadError {
    LoadError { kind: LoadErrorKind::Tensor, detail, name }
}

/// Every layer of a mobile `config` from `f`.
fn mobile_layers<'a>(f: &dyn Source<'a>, config: NetConfig) -> core::result::Result<MobileInt8Model<'a>, LoadError> {
    if config.arch != Arch::Mobile {
        return Err(LoadError {
            kind: LoadErrorKind::Config,
            detail: "not a mobile network (the plain one runs on infer::int8)",
            name: Name::default(),
        });
    }
    let at = |n: &str| Name::of(format_args!("{n}"));
    let scale = Words(f.get(at("input_scale"), Dtype::F32, &[1])?).f32_at(0);
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(fault(at("input_scale"), "not a positive finite number"));
    }
    let mut layers = List::new();
    let mut side_in = config.input;
    for (i, l) in config.mobile_layers().enumerate() {
        let n = i + 1;
        let conv_name = Name::of(format_args!("conv{n}"));
        let (depthwise, conv, skip) = if l.stem {
            (None, layer(f, conv_name.as_str(), l.cout, 9 * l.cin, false)?, None)
        } else {
            let dw = layer(f, Name::of(format_args!("dw{n}")).as_str(), l.cin, 9, false)?;
            let pw = layer(f, conv_name.as_str(), l.cout, l.cin, false)?;
            let skip = if l.residual {
                let (mn, sn) = (Name::of(format_args!("add{n}.multiplier")), Name::of(format_args!("add{n}.shift")));
                let m = Words(f.get(mn, Dtype::I32, &[1])?).i32_at(0);
                let s = f.get(sn, Dtype::U8, &[1])?[0];
                if m < 0 || !(1..=62).contains(&s) {
                    return Err(fault(mn, "the residual rescale's multiplier is negative or its shift outside 1..=62"));
                }
                Some(Requant { multiplier: m, shift: s as u32 })
            } else {
                None
            };
            (Some(dw), pw, skip)
        };
        let fits = layers.push(MobileInt8Layer { shape: l, side_in, depthwise, conv, skip });
        debug_assert!(fits, "a config has at most MAX_CONVS layers");
        side_in = l.side_out;
    }
    let fc1 = layer(f, "fc1", config.fc, config.flat_features(), false)?;
    let fc2 = layer(f, "fc2", config.outputs, padded(config.fc), true)?;
    Ok(MobileInt8Model { config, input_scale: scale, layers, fc1, fc2 })
}

impl<'a> MobileInt8Model<'a> {
    /// Reads and validates a `homnet-int8` file of a mobile network (format, checksum, config,
    /// every tensor's dtype and shape, requantisation parameters in range, zero padding).
    pub fn from_file(f: &SafeTensors<'a>) -> Result<MobileInt8Model<'a>> {
        let bad = |detail: String| Error::InvalidArgument { op: "MobileInt8Model", detail };
        crate::format::check_format(f.meta("format"), crate::format::INT8, f.checked)?;
        let config = parse_net_config(f.meta("config").ok_or_else(|| bad("metadata 'config' is missing".into()))?)?;
        mobile_layers(f, config).map_err(|e| bad(format!("{e}")))
    }

    /// [`MobileInt8Model::from_file`] on the file's bytes, allocating nothing (for boards and the
    /// C ABI): the header read in place ([`crate::format::scan`]), the same checks, with
    /// [`LoadError`]s.
    pub fn from_bytes(bytes: &'a [u8]) -> core::result::Result<MobileInt8Model<'a>, LoadError> {
        let (h, config) = open_in_place(bytes, crate::format::INT8, "metadata 'format' is not homnet-int8/2 (or /1)")?;
        mobile_layers(&h, config)
    }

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

/// A layer's bias and requantisation, decoded into the arena's tables for one layer's pass.
struct Tables<'t> {
    bias: &'t mut [i32],
    rq: &'t mut [Requant],
}

impl Tables<'_> {
    /// Decodes `l` (its `rows` channels) into the first `l.rows` entries.
    fn load(&mut self, l: &QLayer<'_>) {
        for c in 0..l.rows {
            self.bias[c] = l.bias.i32_at(c);
            if let (Some(m), Some(s)) = (&l.multiplier, &l.shift) {
                self.rq[c] = Requant { multiplier: m.i32_at(c), shift: s[c] as u32 };
            }
        }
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
    m: &MobileInt8Model<'_>,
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
    m: &MobileInt8Model<'_>,
    plan: &MobilePlan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
    tap: &mut Int8Tap<'_>,
) -> Result<()> {
    let cfg = &m.config;
    check_call("infer::mobile_int8", cfg, plan, Precision::Int8, input, out.len(), arena.len())?;
    let p = cfg.input;
    let skip = arena.as_ptr().align_offset(ALIGN);
    let base = arena[skip..].as_mut_ptr();
    let region = |i: usize| (&plan.regions[i], plan.elements[i]);
    let cols_r = plan.region("cols").expect("planned");
    let cols = bytes_of(base, cols_r, cols_r.bytes);
    let acc_r = plan.region("acc").expect("int8 plans have one");
    let acc = ints_of(base, acc_r, acc_r.bytes / 4);
    let params = plan.region("params").expect("int8 plans have one");
    let r = super::mobile::params_channels(cfg);
    let bias = ints_of(base, params, r);
    // SAFETY: inside the `params` region after the r biases (4-byte aligned: the region is
    // 64-byte aligned and 4 r bytes precede), r Requants of 8 bytes; any bits are valid.
    let rq: &mut [Requant] =
        unsafe { core::slice::from_raw_parts_mut(base.add(params.offset + 4 * r) as *mut Requant, r) };
    let taps = bytes_of(base, &Region { offset: params.offset + 12 * r, ..*params }, 9 * r);
    let quads_r = plan.region("quads").expect("int8 plans have one");
    // SAFETY: as `ints_of` (64-byte aligned, so 8-byte aligned too); any bits are a valid u64.
    let quads: &mut [u64] =
        unsafe { core::slice::from_raw_parts_mut(base.add(quads_r.offset) as *mut u64, quads_r.bytes / 8) };
    let mut tables = Tables { bias, rq };
    let dot = |w: &[i8], rows: usize, x: &[i8], n: usize, kp: usize, y: &mut [i32]| match kernels {
        Kernels::Reference => dots_reference(w, rows, x, n, kp, y),
        Kernels::Fast | Kernels::FastFma => dots(w, rows, x, n, kp, y),
    };
    let epilogue = |a: &[i32], rows: usize, t: &Tables<'_>, y: &mut [i8]| match kernels {
        Kernels::Reference => {
            for (ap, yp) in a.chunks_exact(rows).zip(y.chunks_exact_mut(rows)) {
                requantize(ap, &t.bias[..rows], &t.rq[..rows], true, yp);
            }
        }
        Kernels::Fast | Kernels::FastFma => requantize_pixels(a, rows, &t.bias[..rows], &t.rq[..rows], true, y),
    };
    {
        let (r, n) = region(0);
        let x = bytes_of(base, r, n);
        quantize_pair_interleaved(&input[..p * p], &input[p * p..], m.input_scale, x);
    }
    let mut cur = 0usize;
    let mut t = 1usize;
    for l in m.layers.iter() {
        let s = l.shape;
        let (si, so) = (l.side_in, s.side_out);
        let (ri, ni) = region(cur);
        let x: &[i8] = bytes_of(base, ri, ni);
        let src: &[i8] = match &l.depthwise {
            None => x,
            Some(dw) => {
                let (rd, nd) = region(t);
                let y = bytes_of(base, rd, nd);
                let c = s.cin;
                tables.load(dw);
                // The SMLABB kernel reads the taps group by group, every other loop tap by tap.
                let grouped = !matches!(kernels, Kernels::Reference) && dsp_depthwise(c);
                for ch in 0..c {
                    for k in 0..9 {
                        let at = if grouped { depthwise_int8::grouped_index(k, ch) } else { k * c + ch };
                        taps[at] = dw.weights[ch * dw.k_pad + k];
                    }
                }
                let w = Depthwise { taps: &taps[..9 * c], bias: &tables.bias[..c], rq: &tables.rq[..c] };
                match kernels {
                    Kernels::Reference => depthwise(x, si, c, s.stride, &w, y, so),
                    Kernels::Fast | Kernels::FastFma => depthwise_rows(x, si, c, s.stride, &w, acc, y, so),
                }
                tap(rd.name, [so, so, c], y, dw.output_scale.unwrap_or(0.0));
                t += 1;
                y
            }
        };
        let (ro, no) = region(t);
        let y = bytes_of(base, ro, no);
        let conv = &l.conv;
        tables.load(conv);
        let kp = conv.k_pad;
        // The residual input's rescale, `rq.apply(a)`, for each of the 256 int8 codes, once per
        // layer: a table lookup per value instead of a 64-bit multiply and rounding shift.
        let skip: Option<[i32; 256]> =
            l.skip.as_ref().map(|rq| core::array::from_fn(|a| rq.apply(a as u8 as i8 as i32)));
        for oy in 0..so {
            let a = &mut acc[..so * s.cout];
            let yr = &mut y[oy * so * s.cout..(oy + 1) * so * s.cout];
            if s.stem {
                let c = &mut cols[..so * kp];
                stem_columns(src, si, &s, oy, kp, c);
                let g = RowShape { rows: s.cout, kp, k: 9 * s.cin, stride: kp, n: so };
                pointwise(kernels, conv.weights, &g, c, &mut [], quads, a);
            } else {
                let x = &src[oy * so * s.cin..(oy + 1) * so * s.cin];
                let g = RowShape { rows: s.cout, kp, k: s.cin, stride: s.cin, n: so };
                pointwise(kernels, conv.weights, &g, x, cols, quads, a);
            }
            epilogue(a, s.cout, &tables, yr);
            if let Some(skip) = &skip {
                // `x` is the layer's input (the plan kept it live through this step).
                let xr = &x[oy * so * s.cout..(oy + 1) * so * s.cout];
                for (v, &a) in yr.iter_mut().zip(xr) {
                    *v = (*v as i32 + skip[a as u8 as usize]).min(127) as i8;
                }
            }
        }
        tap(ro.name, [so, so, s.cout], &y[..so * so * s.cout], conv.output_scale.unwrap_or(0.0));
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
    tables.load(&m.fc1);
    dot(m.fc1.weights, cfg.fc, cols, 1, m.fc1.k_pad, &mut acc[..cfg.fc]);
    requantize(&acc[..cfg.fc], &tables.bias[..cfg.fc], &tables.rq[..cfg.fc], true, &mut h[..cfg.fc]);
    tap("fc1", [1, 1, cfg.fc], &h[..cfg.fc], m.fc1.output_scale.unwrap_or(0.0));
    h[cfg.fc..m.fc2.k_pad].fill(0);
    dot(m.fc2.weights, cfg.outputs, h, 1, m.fc2.k_pad, &mut acc[..cfg.outputs]);
    let dq = m.fc2.dequant.as_ref().expect("an output layer has its dequantisation");
    for (c, o) in out.iter_mut().enumerate() {
        *o = (acc[c] as i64 + m.fc2.bias.i32_at(c) as i64) as f32 * dq.f32_at(c);
    }
    Ok(())
}

/// The shape of one row's pointwise products: `rows` outputs of `k` inputs each (weights
/// padded to `kp` columns), `n` pixels `stride` bytes apart (`kp` for the stem's columns, `k`
/// for a layer's input pixels).
struct RowShape {
    rows: usize,
    kp: usize,
    k: usize,
    stride: usize,
    n: usize,
}

/// The pointwise products of one row of pixels into `y` (\[n\]\[rows\]): on an Arm core with the
/// DSP extension the SMLAD kernel over the inputs laid out once in `quads`
/// ([`crate::kernels::nhwc::quads_int8`]; only `k` of each pixel's inputs read), elsewhere the
/// dot kernel on columns padded to `kp` (copied into `pad` by `padded_pixels` where the pixels are not `kp` apart).
fn pointwise(kernels: Kernels, w: &[i8], g: &RowShape, x: &[i8], pad: &mut [i8], quads: &mut [u64], y: &mut [i32]) {
    let RowShape { rows, kp, k, stride, n } = *g;
    #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
    if kernels != Kernels::Reference {
        crate::kernels::nhwc::quads_int8::expand(x, stride, k, n, quads);
        crate::kernels::nhwc::quads_int8::sums(w, rows, kp, k, quads, n, y);
        return;
    }
    let _ = quads;
    let c: &[i8] = if stride == kp {
        &x[..n * kp]
    } else {
        debug_assert_eq!(stride, k, "pixels are kp or k apart");
        let c = &mut pad[..n * kp];
        padded_pixels(x, n, 0, k, kp, c);
        c
    };
    match kernels {
        Kernels::Reference => dots_reference(w, rows, c, n, kp, y),
        Kernels::Fast | Kernels::FastFma => dots(w, rows, c, n, kp, y),
    }
}

/// Whether the fast pass runs a depthwise layer of `c` channels on the SMLABB / SMLATT kernel
/// (`kernels::nhwc::depthwise_int8`, taps grouped by 4 channels): on Arm cores with the DSP
/// extension, for the channel counts it takes.
fn dsp_depthwise(c: usize) -> bool {
    cfg!(all(target_arch = "arm", feature = "arm-dsp")) && c.is_multiple_of(4) && c <= 256
}

/// A depthwise layer as the pass runs it: taps \[9\]\[c\] (grouped \[c / 4\]\[9\]\[4\] where
/// [`dsp_depthwise`] holds), bias and requantisation per channel.
struct Depthwise<'w> {
    taps: &'w [i8],
    bias: &'w [i32],
    rq: &'w [Requant],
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
    l: &Depthwise<'_>,
    acc: &mut [i32],
    y: &mut [i8],
    so: usize,
) {
    let zero = [0i32; 256];
    let row = &mut acc[..so * c];
    if dsp_depthwise(c) {
        // The SMLABB/SMLATT kernel: 4 channels' sums in registers across the taps.
        for oy in 0..so {
            depthwise_int8::row_sums(x, si, c, stride, l.taps, l.bias, oy, so, row);
            requantize_pixels(row, c, &zero[..c], l.rq, true, &mut y[oy * so * c..(oy + 1) * so * c]);
        }
        return;
    }
    for oy in 0..so {
        for px in row.chunks_exact_mut(c) {
            px.copy_from_slice(l.bias);
        }
        for ky in 0..3 {
            let iy = (oy * stride + ky) as isize - 1;
            if iy < 0 || iy >= si as isize {
                continue;
            }
            let xrow = &x[iy as usize * si * c..(iy as usize + 1) * si * c];
            for kx in 0..3 {
                let wt = &l.taps[(ky * 3 + kx) * c..][..c];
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
            requantize_pixels(row, c, &zero[..c], l.rq, true, yr);
        } else {
            for (a, o) in row.chunks_exact(c).zip(yr.chunks_exact_mut(c)) {
                for c0 in (0..c).step_by(256) {
                    let n = (c - c0).min(256);
                    requantize(&a[c0..c0 + n], &zero[..n], &l.rq[c0..c0 + n], true, &mut o[c0..c0 + n]);
                }
            }
        }
    }
}

/// 3x3 depthwise convolution, padding 1, in int8: `x` \[si\]\[si\]\[c\] to `y` \[so\]\[so\]\[c\]; per
/// output value the bias plus the taps' plain sum (`depthwise_int8::reference_sum`) in int32,
/// then the channel's requantisation, ReLU and the clamp to 127 (`requantize`'s arithmetic).
fn depthwise(x: &[i8], si: usize, c: usize, stride: usize, l: &Depthwise<'_>, y: &mut [i8], so: usize) {
    for oy in 0..so {
        for ox in 0..so {
            let o = &mut y[(oy * so + ox) * c..][..c];
            for ch in 0..c {
                let a = l.bias[ch].wrapping_add(depthwise_int8::reference_sum(x, si, c, stride, l.taps, (oy, ox, ch)));
                requantize(&[a], &[0], &l.rq[ch..ch + 1], true, &mut o[ch..ch + 1]);
            }
        }
    }
}
