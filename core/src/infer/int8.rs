//! The int8 forward pass over a planned arena: NHWC int8 activations, per-channel int8 weights,
//! int32 accumulation, fused bias + requantisation + ReLU + clamp, 2x2 max pool on int8
//! (exact: max commutes with the monotone requantisation), FC2 dequantised to f32.
//!
//! The model is borrowed from the weights file's bytes ([`Int8Model::from_file`]), so on a
//! board the weights stay in flash; only the small per-layer tables are allocated, once, at
//! load.

use super::load::{open_in_place, Source};
use super::plan::{as_i8, as_words, check_call, conv_geometry, Carved, Plan, Precision};
use super::trace::{Point, Tap, Values};
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors, Words};
use crate::kernels::nhwc::dots_int8::{dots, dots_reference, requantize, requantize_pixels};
use crate::kernels::nhwc::requant::{quantize_pair_interleaved, Requant};
use crate::kernels::nhwc::rows::{
    chunk_pairs, chunks, conv_layer, conv_layer_by_rows, conv_layer_pool_first, PAR_MIN_MACS, PAR_PIXELS, PAR_ROWS,
};
use crate::kernels::nhwc::{channels_int8, padded, taps, winograd, ConvGeom};
use crate::list::List;
use crate::model::config::parse_net_config;
use crate::model::config::MAX_CONVS;
use crate::model::NetConfig;
use std::prelude::v1::*;

/// The format tag of the files this engine reads.
pub const FORMAT: &str = crate::format::INT8;

/// One quantised layer, borrowed from the file.
#[derive(Debug, Clone, Copy, Default)]
pub struct QLayer<'a> {
    /// Output channels.
    pub rows: usize,
    /// Inputs per output, rounded up to the kernels' multiple.
    pub k_pad: usize,
    /// \[rows\]\[k_pad\]; conv columns ordered (ky, kx, cin), FC1 columns in NHWC flatten order.
    pub weights: &'a [i8],
    /// \[rows\] i32.
    pub bias: Words<'a>,
    /// Hidden layers: requantisation per channel (\[rows\] i32 multipliers, \[rows\] u8 shifts).
    /// Output layer: none.
    pub multiplier: Option<Words<'a>>,
    /// Hidden layers: the right shift per channel (\[rows\] u8, 1..=62).
    pub shift: Option<&'a [u8]>,
    /// Output layer: y = acc * dequant\[c\] (\[rows\] f32).
    pub dequant: Option<Words<'a>>,
    /// Hidden layers: the real value of one output code (`<name>.output_scale`; what the trace
    /// dequantises with; files without it are read, and traced without dequantised values).
    pub output_scale: Option<f32>,
}

/// A quantised network borrowed from an int8 file's bytes.
#[derive(Debug, Clone)]
pub struct Int8Model<'a> {
    /// The architecture.
    pub config: NetConfig,
    /// The real value of one input code (inputs are quantised to q = round(x / scale)).
    pub input_scale: f32,
    /// One layer per conv, in order.
    pub convs: List<QLayer<'a>, MAX_CONVS>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: QLayer<'a>,
    /// The head (dequantised to f32).
    pub fc2: QLayer<'a>,
    /// Per conv layer, how the fast kernels run it on this CPU (chosen, and any re-laid
    /// weights made, once at load). Empty (a model loaded without allocating): every conv on
    /// the dot-product kernel.
    pub fast_convs: Vec<FastConv>,
}

/// How the fast kernels run one conv layer. Every one gives the portable kernels' bits.
#[derive(Debug, Clone)]
pub enum FastConv {
    /// im2col rows and the int8 dot-product kernel ([`dots`]): any shape, any CPU.
    Dots,
    /// Exact integer Winograd F(2x2, 3x3) ([`winograd`]; x86_64 with AVX2 or AArch64 with NEON,
    /// eligible shapes).
    Winograd(winograd::Weights),
    /// Tap by tap on channel pairs, for narrow inputs ([`taps`]; x86_64 with AVX2).
    Taps(taps::Weights),
    /// im2col rows and the products vectorised over output channels ([`channels_int8`]; x86_64
    /// with AVX-512 VNNI, output channels in multiples of 16).
    Channels(channels_int8::Weights),
}

/// The fast int8 conv kernels by name: what [`FastConv::choose`] picks from, and what a test or
/// a benchmark can force ([`Int8Model::force_conv`]) to cover each one on any CPU that runs it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConvKernel {
    /// im2col rows and the int8 dot-product kernel.
    Dots,
    /// Exact integer Winograd F(2x2, 3x3).
    Winograd,
    /// Tap by tap on channel pairs.
    Taps,
    /// Products vectorised over output channels (AVX-512 VNNI).
    Channels,
}

impl ConvKernel {
    /// Every kernel, the portable one first.
    pub const ALL: [ConvKernel; 4] = [ConvKernel::Dots, ConvKernel::Winograd, ConvKernel::Taps, ConvKernel::Channels];

    /// The kernel's name in benchmarks and errors.
    pub fn name(self) -> &'static str {
        match self {
            ConvKernel::Dots => "dots",
            ConvKernel::Winograd => "winograd",
            ConvKernel::Taps => "taps",
            ConvKernel::Channels => "channels",
        }
    }

    /// True if this CPU runs the kernel and the layer's shape suits it.
    pub fn usable(self, g: &ConvGeom) -> bool {
        match self {
            ConvKernel::Dots => true,
            ConvKernel::Winograd => winograd::available() && winograd::eligible(g),
            ConvKernel::Taps => taps::available() && taps::eligible(g),
            ConvKernel::Channels => channels_int8::available() && channels_int8::eligible(g.cout, g.k_pad),
        }
    }
}

/// What the kernel choice knows about the CPU: which vector extensions the fast kernels use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuKernels {
    /// x86_64 AVX2 (Winograd, taps and the AVX2 dot kernel).
    pub avx2: bool,
    /// x86_64 AVX-512 F/BW/VL/VNNI (`vpdpbusd`: the channel kernel and the VNNI dot kernel).
    pub vnni: bool,
    /// AArch64 NEON (Winograd and the NEON dot kernel).
    pub neon: bool,
}

impl CpuKernels {
    /// This machine (on std builds, `HOMNET_NO_SIMD` turns every extension off).
    pub fn detect() -> CpuKernels {
        CpuKernels {
            avx2: cfg!(target_arch = "x86_64") && crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2),
            vnni: crate::kernels::simd::vnni_available(),
            neon: cfg!(all(target_arch = "aarch64", target_feature = "neon")),
        }
    }
}

/// The cost model behind [`FastConv::choose`]: the vector instructions one inference spends on a
/// layer with kernel `kind` on a CPU with `cpu`'s extensions, estimated from the layer's shape
/// (P pixels, C in, M out, K padded inner dimension), or None where the kernel cannot run. It
/// counts the inner loops' multiply-accumulate instructions and the per-output overheads:
///
/// | kernel | instructions |
/// |---|---|
/// | channels (VNNI) | P M K / 64 per `vpdpbusd` plus one broadcast per 2 of them (1 per 1 for M = 16), + im2col P K / 32 |
/// | dots, VNNI | P M (K / 64 + 10): one `vpdpbusd` per 64 bytes, then a 16-lane horizontal sum |
/// | dots, AVX2 | P M (3 K / 32 + 8): `vpmaddubsw`, `vpmaddwd`, `vpaddd` per 32 bytes, then the sum |
/// | dots, NEON | P M (K / 4 + 4) |
/// | Winograd F(2x2, 3x3) | P C M / 4 on AVX2 (16 products per `vpmaddwd`, 16 per 2x2 tile), P C M / 2 on NEON, + transforms P (C + M) / 2 |
/// | taps | P 9 (C / 2) (M / 8) x 2 (`vpmaddwd` and its add) |
/// | portable dots | P M K |
///
/// Checked against the measured per-layer times of `homnet bench int8-convs` (docs/engine.md):
/// on the AVX-512 VNNI Xeon the channel kernel beats Winograd and the dot kernel on convs 2-8 of
/// both presets, and on AVX2-only CPUs the model keeps the earlier measured choice (Winograd for
/// convs 2-8, taps for conv 1).
pub fn estimated_cost(kind: ConvKernel, g: &ConvGeom, cpu: CpuKernels) -> Option<f64> {
    let (p, c, m, k) = ((g.side * g.side) as f64, g.cin as f64, g.cout as f64, g.k_pad as f64);
    let im2col = p * k / 32.0;
    match kind {
        ConvKernel::Channels if cpu.vnni && channels_int8::eligible(g.cout, g.k_pad) => {
            let per_broadcast = if g.cout.is_multiple_of(32) { 2.0 } else { 1.0 };
            Some(p * m * k / 64.0 * (1.0 + 1.0 / per_broadcast) + im2col)
        }
        ConvKernel::Dots => Some(
            im2col
                + if cpu.vnni {
                    p * m * (k / 64.0 + 10.0)
                } else if cpu.avx2 {
                    p * m * (3.0 * k / 32.0 + 8.0)
                } else if cpu.neon {
                    p * m * (k / 4.0 + 4.0)
                } else {
                    p * m * k
                },
        ),
        ConvKernel::Winograd if (cpu.avx2 || cpu.neon) && winograd::eligible(g) => {
            let lanes = if cpu.avx2 { 4.0 } else { 2.0 };
            Some(p * c * m / lanes + p * (c + m) / 2.0)
        }
        ConvKernel::Taps if cpu.avx2 && taps::eligible(g) => Some(p * 9.0 * (c / 2.0) * (m / 8.0) * 2.0),
        _ => None,
    }
}

/// The kernel of least [`estimated_cost`] for a layer on a CPU with `cpu`'s extensions (the
/// dot kernel, which runs everywhere, on ties).
pub fn choose_kernel(g: &ConvGeom, cpu: CpuKernels) -> ConvKernel {
    let mut best = (ConvKernel::Dots, estimated_cost(ConvKernel::Dots, g, cpu).unwrap_or(f64::INFINITY));
    for kind in ConvKernel::ALL {
        if let Some(c) = estimated_cost(kind, g, cpu) {
            if c < best.1 {
                best = (kind, c);
            }
        }
    }
    best.0
}

impl FastConv {
    /// The cheapest kernel for a layer on this CPU by [`estimated_cost`].
    pub fn choose(w: &[i8], g: &ConvGeom) -> FastConv {
        let kind = choose_kernel(g, CpuKernels::detect());
        FastConv::with(kind, w, g).unwrap_or(FastConv::Dots)
    }

    /// `kind` for this layer, with its weights re-laid; an error naming the kernel when this CPU
    /// cannot run it or the shape does not suit it.
    pub fn with(kind: ConvKernel, w: &[i8], g: &ConvGeom) -> Result<FastConv> {
        if !kind.usable(g) {
            return Err(Error::InvalidArgument {
                op: "FastConv::with",
                detail: format!(
                    "the {} kernel cannot run a {}x{} conv from {} to {} channels on this CPU",
                    kind.name(),
                    g.side,
                    g.side,
                    g.cin,
                    g.cout
                ),
            });
        }
        Ok(match kind {
            ConvKernel::Dots => FastConv::Dots,
            ConvKernel::Winograd => FastConv::Winograd(winograd::Weights::new(w, g)),
            ConvKernel::Taps => FastConv::Taps(taps::Weights::new(w, g)),
            ConvKernel::Channels => FastConv::Channels(channels_int8::Weights::for_conv(w, g.cin, g.cout, g.k_pad)),
        })
    }

    /// Which kernel this is.
    pub fn kind(&self) -> ConvKernel {
        match self {
            FastConv::Dots => ConvKernel::Dots,
            FastConv::Winograd(_) => ConvKernel::Winograd,
            FastConv::Taps(_) => ConvKernel::Taps,
            FastConv::Channels(_) => ConvKernel::Channels,
        }
    }
}

pub use super::load::{LoadError, LoadErrorKind, Name};
pub use super::Kernels;

/// One layer's tensors, found and checked: dtypes and shapes for `rows` outputs over `k`
/// inputs, requantisation parameters in range, zero padding columns, finite dequantisation.
pub(super) fn layer<'a>(
    f: &dyn Source<'a>,
    name: &str,
    rows: usize,
    k: usize,
    output: bool,
) -> core::result::Result<QLayer<'a>, LoadError> {
    let k_pad = padded(k);
    let at = |what: &str| Name::of(format_args!("{name}.{what}"));
    let fault = |what: &str, detail: &'static str| LoadError { kind: LoadErrorKind::Tensor, detail, name: at(what) };
    let w = f.get(at("weight_q"), Dtype::I8, &[rows, k_pad])?;
    // SAFETY: i8 and u8 have the same size, alignment and validity.
    let weights: &'a [i8] = unsafe { core::slice::from_raw_parts(w.as_ptr() as *const i8, w.len()) };
    let bias = Words(f.get(at("bias_q"), Dtype::I32, &[rows])?);
    // The padding columns must be zero (the kernels sum them).
    if k_pad > k && (0..rows).any(|r| weights[r * k_pad + k..(r + 1) * k_pad].iter().any(|&v| v != 0)) {
        return Err(fault("weight_q", "non-zero padding weights"));
    }
    if output {
        let dequant = Words(f.get(at("dequant"), Dtype::F32, &[rows])?);
        if (0..rows).any(|c| !dequant.f32_at(c).is_finite()) {
            return Err(fault("dequant", "not finite"));
        }
        let l = QLayer { rows, k_pad, weights, bias, dequant: Some(dequant), ..QLayer::default() };
        return Ok(l);
    }
    let multiplier = Words(f.get(at("multiplier"), Dtype::I32, &[rows])?);
    let shift = f.get(at("shift"), Dtype::U8, &[rows])?;
    if (0..rows).any(|c| multiplier.i32_at(c) < 0 || !(1..=62).contains(&shift[c])) {
        return Err(fault("multiplier", "a channel's multiplier is negative or its shift outside 1..=62"));
    }
    let output_scale = if f.has(at("output_scale")) {
        let s = Words(f.get(at("output_scale"), Dtype::F32, &[1])?).f32_at(0);
        if !(s > 0.0 && s.is_finite()) {
            return Err(fault("output_scale", "not a positive finite number"));
        }
        Some(s)
    } else {
        None
    };
    Ok(QLayer {
        rows,
        k_pad,
        weights,
        bias,
        multiplier: Some(multiplier),
        shift: Some(shift),
        dequant: None,
        output_scale,
    })
}

/// Every layer of `config` from `f`, and the input scale.
fn layers<'a>(f: &dyn Source<'a>, config: NetConfig) -> core::result::Result<Int8Model<'a>, LoadError> {
    if config.arch != crate::model::config::Arch::Plain {
        return Err(LoadError {
            kind: LoadErrorKind::Config,
            detail: "a mobile network's int8 file (it runs on infer::mobile_int8, not this engine)",
            name: Name::default(),
        });
    }
    let scale = Words(f.get(Name::of(format_args!("input_scale")), Dtype::F32, &[1])?).f32_at(0);
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(LoadError {
            kind: LoadErrorKind::Tensor,
            detail: "not a positive finite number",
            name: Name::of(format_args!("input_scale")),
        });
    }
    let mut convs = List::new();
    for (i, g) in conv_geometry(&config).iter().enumerate() {
        let name = Name::of(format_args!("conv{}", i + 1));
        let fits = convs.push(layer(f, name.as_str(), g.cout, g.k, false)?);
        debug_assert!(fits, "a config has at most MAX_CONVS convs");
    }
    let fc1 = layer(f, "fc1", config.fc, config.flat_features(), false)?;
    let fc2 = layer(f, "fc2", config.outputs, padded(config.fc), true)?;
    Ok(Int8Model { config, input_scale: scale, convs, fc1, fc2, fast_convs: Vec::new() })
}

impl<'a> Int8Model<'a> {
    /// Reads and validates a `homnet-int8` file (version 2, or 1 unchecked): format, checksum, config, every tensor's dtype and
    /// shape against the config, requantisation parameters in range; chooses each conv's fast
    /// kernel for this CPU (re-laying its weights where the kernel needs it): on std builds by
    /// timing the candidates ([`tune`]; `HOMNET_KERNEL_CHOICE=static` for the cost
    /// model), without std by the cost model ([`FastConv::choose`]).
    pub fn from_file(f: &SafeTensors<'a>) -> Result<Int8Model<'a>> {
        let bad = |detail: String| Error::InvalidArgument { op: "Int8Model", detail };
        crate::format::check_format(f.meta("format"), FORMAT, f.checked)?;
        let config = parse_net_config(f.meta("config").ok_or_else(|| bad("metadata 'config' is missing".into()))?)?;
        let mut m = layers(f, config).map_err(|e| bad(format!("{e}")))?;
        #[cfg(feature = "std")]
        tune::choose(&mut m, tune::KernelChoice::from_env())?;
        #[cfg(not(feature = "std"))]
        {
            let geo = conv_geometry(&m.config);
            m.fast_convs = geo.iter().zip(m.convs.iter()).map(|(g, l)| FastConv::choose(l.weights, g)).collect();
        }
        Ok(m)
    }

    /// [`Int8Model::from_file`] on the file's bytes, allocating nothing (for boards and the C
    /// ABI): the header is read in place ([`crate::format::scan`]), and every conv runs on the
    /// dot-product kernel (the kernels that need re-laid weights are not used). The same checks
    /// as `from_file`, with [`LoadError`]s.
    pub fn from_bytes(bytes: &'a [u8]) -> core::result::Result<Int8Model<'a>, LoadError> {
        let (h, config) = open_in_place(bytes, FORMAT, "metadata 'format' is not homnet-int8/2 (or /1)")?;
        layers(&h, config)
    }

    /// Runs conv layer `layer` (0-based) with `kind` on the fast path from now on (every kernel
    /// gives the portable kernels' bits, so this changes speed only).
    pub fn force_conv(&mut self, layer: usize, kind: ConvKernel) -> Result<()> {
        let geo = conv_geometry(&self.config);
        let (g, l) = geo.get(layer).zip(self.convs.get(layer)).ok_or_else(|| Error::InvalidArgument {
            op: "Int8Model::force_conv",
            detail: format!("layer {layer} out of range ({} convs)", self.convs.len()),
        })?;
        self.fast_convs[layer] = FastConv::with(kind, l.weights, g)?;
        Ok(())
    }

    /// The kernel each conv layer runs on the fast path.
    pub fn conv_kernels(&self) -> Vec<ConvKernel> {
        self.fast_convs.iter().map(FastConv::kind).collect()
    }

    /// Per conv layer, whether the fast path reads its input in place (the channel kernel:
    /// `channels_int8::conv_first_direct` on the first layer's 2 channels,
    /// `channels_int8::conv_pixels_direct` after it) rather than through im2col rows
    /// (for files whose requantisation multipliers are non-negative, as `homnet quantize` writes).
    pub fn conv_reads_in_place(&self) -> Vec<bool> {
        let geo = conv_geometry(&self.config);
        self.fast_convs
            .iter()
            .zip(&geo)
            .enumerate()
            .map(|(i, (f, g))| {
                matches!(f, FastConv::Channels(_))
                    && if i == 0 {
                        channels_int8::first_direct_eligible(g.cin, g.cout, g.k_pad)
                    } else {
                        channels_int8::direct_eligible(g.cin, g.cout, g.k_pad)
                    }
            })
            .collect()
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
            p.rq[c] = Requant { multiplier: m.i32_at(c), shift: s[c] as u32 };
        }
    }
}

/// The int8 forward pass: `input` is \[2\]\[P\]\[P\] (A then B), normalised as the training input
/// (`model::heads::normalize_input`); `out` receives the head's outputs, dequantised.
/// `Kernels::FastFma` is `Kernels::Fast` here (integer sums are exact in any order).
pub fn forward(
    m: &Int8Model,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
) -> Result<()> {
    forward_traced(m, plan, input, arena, out, kernels, &mut |_| {})
}

/// [`forward`], showing `tap` the quantised input and every layer's output codes with their
/// scales as they leave the layer ([`super::trace`]; a scale is NaN where the file has none).
pub fn forward_traced(
    m: &Int8Model,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
    tap: &mut dyn FnMut(Tap<'_>),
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

    quantize_pair_interleaved(&input[..p * p], &input[p * p..2 * p * p], m.input_scale, &mut src[..2 * p * p]);
    let mut show = |point: Point, shape: [usize; 3], codes: &[i8], scale: Option<f32>| {
        let codes = &codes[..shape.iter().product::<usize>()];
        tap(Tap { point, shape, values: Values::Int8 { codes, scale: scale.unwrap_or(f32::NAN) } });
    };
    show(Point::Input, [p, p, 2], src, Some(m.input_scale));
    for (i, (g, l)) in plan.geometry.iter().zip(&m.convs).enumerate() {
        decode(l, &mut tab);
        let (co, kp) = (g.cout, g.k_pad);
        let (bias, rq) = (&tab.bias[..co], &tab.rq[..co]);
        match (kernels, m.fast_convs.get(i).unwrap_or(&FastConv::Dots)) {
            (Kernels::Fast | Kernels::FastFma, FastConv::Winograd(wl)) => {
                winograd::layer(g, wl, src, dst, cols, acc, bias, rq)
            }
            (Kernels::Fast | Kernels::FastFma, FastConv::Taps(wl)) => {
                let s = g.side;
                conv_layer_by_rows(g, dst, rows, |y0, n, out| {
                    chunk_pairs(&mut acc[..n * s * co], PAR_PIXELS * co, out, PAR_PIXELS * co, |j, a, o| {
                        taps::pixel_sums(g, wl, src, y0 * s + j * PAR_PIXELS, a.len() / co, a);
                        requantize_pixels(a, co, bias, rq, true, o);
                    })
                });
            }
            // With non-negative multipliers the epilogue (bias, requantisation, ReLU, clamp) is
            // monotone in the sum, so pooled layers pool the int32 sums first and requantise a
            // quarter of them (`conv_layer_pool_first`; the same bits).
            (Kernels::Fast | Kernels::FastFma, FastConv::Channels(wl)) if rq.iter().all(|r| r.multiplier >= 0) => {
                // After the first layer (a ReLU's output, 0..=127) the common widths read their
                // input in place (`conv_pixels_direct`), without the im2col copy; so does the
                // first layer's 2 channels (`conv_first_direct`).
                let direct = i > 0 && channels_int8::direct_eligible(g.cin, co, kp);
                let first_direct = i == 0 && !wl.first_taps.is_empty();
                conv_layer_pool_first(
                    g,
                    src,
                    dst,
                    cols,
                    acc,
                    !(direct || first_direct),
                    PAR_MIN_MACS,
                    |x, first, n, a| {
                        if direct {
                            channels_int8::conv_pixels_direct(wl, src, g.side, g.cin, first, n, a)
                        } else if first_direct {
                            channels_int8::conv_first_direct(wl, src, g.side, first, n, a)
                        } else if i == 0 {
                            // The first reads the quantised image (both signs).
                            channels_int8::dots_any_sign(wl, x, n, a)
                        } else {
                            channels_int8::dots_after_relu(wl, x, n, a)
                        }
                    },
                    |a, o| requantize_pixels(a, co, bias, rq, true, o),
                )
            }
            (Kernels::Fast | Kernels::FastFma, FastConv::Dots) if rq.iter().all(|r| r.multiplier >= 0) => {
                conv_layer_pool_first(
                    g,
                    src,
                    dst,
                    cols,
                    acc,
                    true,
                    PAR_MIN_MACS,
                    |x, _, n, a| dots(l.weights, co, x, n, kp, a),
                    |a, o| requantize_pixels(a, co, bias, rq, true, o),
                )
            }
            (Kernels::Fast | Kernels::FastFma, FastConv::Channels(wl)) => {
                conv_layer(g, src, dst, cols, rows, |cols, n, y| {
                    chunk_pairs(&mut acc[..n * co], PAR_PIXELS * co, y, PAR_PIXELS * co, |i, a, o| {
                        let n = a.len() / co;
                        channels_int8::dots(wl, &cols[i * PAR_PIXELS * kp..][..n * kp], n, a);
                        requantize_pixels(a, co, bias, rq, true, o);
                    })
                })
            }
            (Kernels::Fast | Kernels::FastFma, FastConv::Dots) => conv_layer(g, src, dst, cols, rows, |cols, n, y| {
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
        show(Point::Conv(i), [g.out_side(), g.out_side(), co], dst, l.output_scale);
        core::mem::swap(&mut src, &mut dst);
    }
    // FC1 on the NHWC-flattened features (its columns were permuted to this order).
    let flat = cfg.flat_features();
    cols[..flat].copy_from_slice(&src[..flat]);
    cols[flat..m.fc1.k_pad].fill(0);
    decode(&m.fc1, &mut tab);
    linear(&m.fc1, cols, &mut acc[..cfg.fc], kernels);
    requantize(&acc[..cfg.fc], &tab.bias[..cfg.fc], &tab.rq[..cfg.fc], true, &mut dst[..cfg.fc]);
    show(Point::Fc1, [1, 1, cfg.fc], dst, m.fc1.output_scale);
    dst[cfg.fc..m.fc2.k_pad].fill(0);
    linear(&m.fc2, dst, &mut acc[..cfg.outputs], kernels);
    let dq = m.fc2.dequant.as_ref().expect("output layer");
    for (c, o) in out.iter_mut().enumerate() {
        *o = (acc[c] as i64 + m.fc2.bias.i32_at(c) as i64) as f32 * dq.f32_at(c);
    }
    tap(Tap { point: Point::Fc2, shape: [1, 1, cfg.outputs], values: Values::F32(out) });
    Ok(())
}

/// acc = W x for one column `x` (k_pad long); the fast path splits the rows over threads.
fn linear(l: &QLayer, x: &[i8], acc: &mut [i32], kernels: Kernels) {
    let kp = l.k_pad;
    match kernels {
        Kernels::Reference => dots_reference(l.weights, l.rows, x, 1, kp, acc),
        Kernels::Fast | Kernels::FastFma => chunks(acc, PAR_ROWS, |i, a| {
            dots(&l.weights[i * PAR_ROWS * kp..][..a.len() * kp], a.len(), &x[..kp], 1, kp, a)
        }),
    }
}

#[cfg(feature = "std")]
pub mod tune {
    //! Kernel choice by measurement (std builds): which fast int8 conv kernel runs each layer is
    //! decided by timing every kernel this CPU can run on it, not by a cost model tuned on another
    //! machine. Every candidate gives the portable kernels' bits (tests/tests/infer.rs holds each to
    //! the reference), so the choice changes speed only; a variant whose outputs differ from the
    //! dot kernel's in the measurement itself is dropped and named.
    //!
    //! How: one model copy per kernel, with that kernel on every layer it suits (the dot kernel on
    //! the others); [`ROUNDS`] interleaved rounds of one traced forward pass per copy, on a
    //! deterministic input, over the calling thread's rayon pool and a plan for as many workers;
    //! a layer's time is the span between the trace's calls before and after it (the callback only
    //! reads the clock); each layer keeps the kernel of least minimum time. The result is kept
    //! for the process, per layer shape and thread count, so a cascade's stages, or a model
    //! loaded again, are measured once.
    //!
    //! `HOMNET_KERNEL_CHOICE=static` (or [`KernelChoice::Static`]) keeps the cost model's choice
    //! ([`super::choose_kernel`]), the same on every run of one kind of CPU: for timings that
    //! must be reproducible.

    use super::super::plan::{conv_geometry, Plan, Precision};
    use super::super::trace::Point;
    use super::{choose_kernel, forward_traced, ConvKernel, CpuKernels, FastConv, Int8Model, Kernels};
    use crate::error::Result;
    use crate::kernels::nhwc::ConvGeom;
    use std::prelude::v1::*;
    use std::sync::Mutex;
    use std::time::Instant;

    /// Timed rounds per kernel (the minimum is kept: the least disturbed run).
    pub const ROUNDS: usize = 3;

    /// How each conv layer's fast int8 kernel is chosen at load.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum KernelChoice {
        /// The cost model ([`choose_kernel`]): reproducible, the same on every run of one kind of
        /// CPU.
        Static,
        /// Timed on this CPU, once per process, layer shape and thread count (the default).
        Measured,
    }

    impl KernelChoice {
        /// `Static` where the environment says `HOMNET_KERNEL_CHOICE=static`, else `Measured`.
        pub fn from_env() -> KernelChoice {
            match std::env::var("HOMNET_KERNEL_CHOICE") {
                Ok(v) if v.eq_ignore_ascii_case("static") => KernelChoice::Static,
                _ => KernelChoice::Measured,
            }
        }

        /// `static` or `measured`.
        pub fn name(self) -> &'static str {
            match self {
                KernelChoice::Static => "static",
                KernelChoice::Measured => "measured",
            }
        }
    }

    /// What the choice found for one conv layer.
    #[derive(Debug, Clone, PartialEq)]
    pub struct LayerChoice {
        /// The kernel the layer runs.
        pub kernel: ConvKernel,
        /// How it was chosen: `static` (the cost model), `measured` (timed now), `remembered`
        /// (timed earlier in this process for the same shape and thread count) or `only` (one
        /// kernel suits the layer on this CPU).
        pub how: &'static str,
        /// The cost model's kernel, for comparison.
        pub static_kernel: ConvKernel,
        /// Each timed kernel's least time for the layer, in microseconds (empty unless timed).
        pub micros: Vec<(ConvKernel, f64)>,
        /// Kernels dropped because their outputs differed from the dot kernel's (none expected).
        pub dropped: Vec<ConvKernel>,
    }

    /// A shape the process has timed: the layer's geometry, whether its multipliers allow the
    /// pool-first path, and the thread count.
    type Key = (ConvGeom, bool, usize);

    static REMEMBERED: Mutex<Vec<(Key, LayerChoice)>> = Mutex::new(Vec::new());

    /// Chooses every conv layer's fast kernel for `m` by `how`, re-laying the weights the chosen
    /// kernels need, and returns what was found per layer.
    pub fn choose(m: &mut Int8Model<'_>, how: KernelChoice) -> Result<Vec<LayerChoice>> {
        let geo = conv_geometry(&m.config);
        let cpu = CpuKernels::detect();
        let statics: Vec<ConvKernel> = geo.iter().map(|g| choose_kernel(g, cpu)).collect();
        let candidates: Vec<Vec<ConvKernel>> =
            geo.iter().map(|g| ConvKernel::ALL.into_iter().filter(|k| k.usable(g)).collect()).collect();
        let fixed = |kernel: ConvKernel, how: &'static str, i: usize| LayerChoice {
            kernel,
            how,
            static_kernel: statics[i],
            micros: Vec::new(),
            dropped: Vec::new(),
        };
        let mut found: Vec<Option<LayerChoice>> = (0..geo.len())
            .map(|i| match how {
                KernelChoice::Static => Some(fixed(statics[i], "static", i)),
                KernelChoice::Measured if candidates[i].len() < 2 => Some(fixed(statics[i], "only", i)),
                KernelChoice::Measured => None,
            })
            .collect();
        if found.iter().any(Option::is_none) {
            // Only where something is to be timed: asking rayon for its thread count starts its
            // global pool.
            let threads = crate::kernels::par::threads();
            let pool_first = m.convs.iter().map(|l| l.multiplier.map(|w| (0..l.rows).all(|c| w.i32_at(c) >= 0)));
            let keys: Vec<Key> = geo.iter().zip(pool_first).map(|(g, p)| (*g, p.unwrap_or(false), threads)).collect();
            for (slot, key) in found.iter_mut().zip(&keys).filter(|(s, _)| s.is_none()) {
                if let Some((_, c)) = remembered().iter().find(|(k, _)| k == key) {
                    *slot = Some(LayerChoice { how: "remembered", ..c.clone() });
                }
            }
            if found.iter().any(Option::is_none) {
                let timed = time_layers(m, &geo, &candidates, &found)?;
                for (i, (micros, dropped)) in timed.into_iter().enumerate() {
                    if found[i].is_none() {
                        let kernel =
                            micros.iter().min_by(|a, b| a.1.total_cmp(&b.1)).map(|&(k, _)| k).unwrap_or(statics[i]);
                        let c = LayerChoice { kernel, how: "measured", static_kernel: statics[i], micros, dropped };
                        remembered().push((keys[i], c.clone()));
                        found[i] = Some(c);
                    }
                }
            }
        }
        let found: Vec<LayerChoice> = found.into_iter().map(|c| c.expect("every layer chosen")).collect();
        m.fast_convs = geo
            .iter()
            .zip(m.convs.iter())
            .zip(&found)
            .map(|((g, l), c)| FastConv::with(c.kernel, l.weights, g).unwrap_or(FastConv::Dots))
            .collect();
        Ok(found)
    }

    fn remembered() -> std::sync::MutexGuard<'static, Vec<(Key, LayerChoice)>> {
        // A panic while the lock was held cannot leave the list half-written (push is the only
        // change), so a poisoned lock is still usable.
        REMEMBERED.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Per layer still to choose (None in `found`): each candidate's least time in microseconds,
    /// and the candidates dropped for differing bits.
    #[allow(clippy::type_complexity)]
    fn time_layers(
        m: &Int8Model<'_>,
        geo: &[ConvGeom],
        candidates: &[Vec<ConvKernel>],
        found: &[Option<LayerChoice>],
    ) -> Result<Vec<(Vec<(ConvKernel, f64)>, Vec<ConvKernel>)>> {
        let layers = geo.len();
        // One copy per kernel that some undecided layer can run, that kernel wherever it suits.
        let mut variants: Vec<(ConvKernel, Int8Model<'_>)> = Vec::new();
        for kind in ConvKernel::ALL {
            if !(0..layers).any(|i| found[i].is_none() && candidates[i].contains(&kind)) {
                continue;
            }
            let mut v = m.clone();
            v.fast_convs = geo
                .iter()
                .zip(m.convs.iter())
                .map(|(g, l)| FastConv::with(kind, l.weights, g).unwrap_or(FastConv::Dots))
                .collect();
            variants.push((kind, v));
        }
        let cfg = &m.config;
        let plan = Plan::for_workers(cfg, Precision::Int8, crate::kernels::par::threads())?;
        let mut arena = vec![0u8; plan.arena_bytes];
        let p = cfg.input;
        // A deterministic input with the spread of a normalised image pair.
        let input: Vec<f32> = (0..2 * p * p).map(|j| ((j * 7919 % 251) as f32 / 125.0) - 1.0).collect();
        let mut out = vec![0.0f32; cfg.outputs];
        let mut want: Option<Vec<u32>> = None;
        let mut best = vec![vec![f64::INFINITY; layers]; variants.len()];
        let mut differs = vec![false; variants.len()];
        let mut stamps: Vec<Instant> = Vec::with_capacity(layers + 4);
        // One untimed pass each first (pages, caches), then the timed rounds, interleaved.
        for round in 0..=ROUNDS {
            for (v, (_, model)) in variants.iter().enumerate() {
                stamps.clear();
                forward_traced(model, &plan, &input, &mut arena, &mut out, Kernels::Fast, &mut |t| {
                    if matches!(t.point, Point::Input | Point::Conv(_)) {
                        stamps.push(Instant::now());
                    }
                })?;
                if round == 0 {
                    let bits: Vec<u32> = out.iter().map(|o| o.to_bits()).collect();
                    match &want {
                        None => want = Some(bits),
                        Some(w) => differs[v] = *w != bits,
                    }
                    continue;
                }
                for (i, b) in best[v].iter_mut().enumerate() {
                    if let (Some(a), Some(z)) = (stamps.get(i), stamps.get(i + 1)) {
                        *b = b.min(z.duration_since(*a).as_secs_f64() * 1e6);
                    }
                }
            }
        }
        Ok((0..layers)
            .map(|i| {
                let mut micros = Vec::new();
                let mut dropped = Vec::new();
                for (v, (kind, _)) in variants.iter().enumerate() {
                    if !candidates[i].contains(kind) {
                        continue;
                    }
                    if differs[v] {
                        dropped.push(*kind);
                    } else {
                        micros.push((*kind, best[v][i]));
                    }
                }
                (micros, dropped)
            })
            .collect())
    }
}
