//! The mobile network's forward pass in f32 (`Arch::Mobile`: a 3x3 stem at stride 2, then per
//! layer a 3x3 depthwise convolution and a 1x1 pointwise one, each with BatchNorm folded in and
//! ReLU, stride 2 in some depthwise layers, the layer's input added to its output where the
//! shapes match), over one caller-provided arena planned once ([`MobilePlan`]).
//!
//! Activations are NHWC. Unlike the plain network's two alternating slots, every tensor of the
//! pass gets its own region with the steps it is live for, placed first-fit beside the regions
//! live at the same time: a residual layer's input stays live until its add, so nothing
//! overwrites it while the depthwise and pointwise convolutions run
//! ([`MobilePlan::live_regions_are_disjoint`] checks the placement).
//!
//! Summation orders are fixed (the depthwise taps in order, the pointwise and FC dot products in
//! `dots_f32`'s lane order), so the exact mode gives the reference's bits on every CPU; it
//! equals the training graph's eval-mode forward to float rounding (tests: 1e-5 of the output
//! scale).

use super::plan::{as_words, Precision, Region, ALIGN};
use super::Kernels;
use crate::error::{Error, Result};
use crate::format::safetensors::SafeTensors;
use crate::kernels::nhwc::dots_f32::{dots, dots_reference};
use crate::kernels::nhwc::padded;
use crate::list::List;
use crate::model::config::{parse_net_config, Arch, MobileLayer, MAX_CONVS};
use crate::model::NetConfig;
use std::prelude::v1::*;

use super::f32::{fc_layers, floats, FLayer, TensorSource, BN_EPS};

/// One layer of the mobile network, BatchNorm folded in.
#[derive(Debug, Clone, PartialEq)]
pub struct MobileF32Layer {
    /// The layer's shape (stem or not, channels, stride, output side, residual).
    pub shape: MobileLayer,
    /// Input side.
    pub side_in: usize,
    /// The depthwise convolution (not in the stem): weights \[9\]\[cin\] (tap-major, so a pixel's
    /// channels are contiguous), bias \[cin\].
    pub depthwise: Option<(Vec<f32>, Vec<f32>)>,
    /// The stem's 3x3 convolution (columns (ky, kx, cin), padded) or the 1x1 pointwise one
    /// (columns cin, padded).
    pub conv: FLayer,
}

/// A mobile network for the f32 engine.
#[derive(Debug, Clone, PartialEq)]
pub struct MobileF32Model {
    /// The architecture (`Arch::Mobile`).
    pub config: NetConfig,
    /// The stem, then the depthwise-separable layers.
    pub layers: Vec<MobileF32Layer>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: FLayer,
    /// The head.
    pub fc2: FLayer,
}

/// BatchNorm `name` (weight, bias, running mean, running var of `c` channels) as per-channel
/// scale and shift, in the plain engine's arithmetic (f64, then f32).
fn batchnorm(tensor: &mut TensorSource<'_>, name: &str, c: usize) -> Result<(Vec<f64>, Vec<f32>)> {
    let gamma = tensor(&format!("{name}.weight"), &[c])?;
    let beta = tensor(&format!("{name}.bias"), &[c])?;
    let mean = tensor(&format!("{name}.running_mean"), &[c])?;
    let var = tensor(&format!("{name}.running_var"), &[c])?;
    let scale: Vec<f64> = (0..c).map(|i| gamma[i] as f64 / libm::sqrt(var[i] as f64 + BN_EPS as f64)).collect();
    let shift = (0..c).map(|i| (beta[i] as f64 - mean[i] as f64 * scale[i]) as f32).collect();
    Ok((scale, shift))
}

impl MobileF32Model {
    /// From a `homnet-weights` file of a mobile network (training layout).
    pub fn from_weights_file(f: &SafeTensors) -> Result<MobileF32Model> {
        crate::format::check_format(f.meta("format"), crate::format::WEIGHTS, f.checked)?;
        let config = parse_net_config(f.meta("config").unwrap_or(""))?;
        MobileF32Model::from_tensors(config, &mut |name, shape| floats(f, name, shape))
    }

    /// From tensors in the training layout given by name (`conv1.weight` [16, 2, 3, 3], `bn1.*`;
    /// per later layer `dw<n>.weight` [cin, 1, 3, 3], `dwbn<n>.*`, `conv<n>.weight` [cout, cin,
    /// 1, 1], `bn<n>.*`; `fc1.*`, `fc2.*`), BatchNorm folded.
    pub fn from_tensors(config: NetConfig, tensor: &mut TensorSource<'_>) -> Result<MobileF32Model> {
        config.validate()?;
        if config.arch != Arch::Mobile {
            return Err(Error::InvalidArgument {
                op: "MobileF32Model::from_tensors",
                detail: "not a mobile network (the plain one runs on infer::f32)".into(),
            });
        }
        let mut layers = Vec::new();
        let mut side_in = config.input;
        for (i, l) in config.mobile_layers().enumerate() {
            let n = i + 1;
            let (cin, cout) = (l.cin, l.cout);
            let (depthwise, conv) = if l.stem {
                let w = tensor(&format!("conv{n}.weight"), &[cout, cin, 3, 3])?;
                let (scale, shift) = batchnorm(tensor, &format!("bn{n}"), cout)?;
                let (k, k_pad) = (9 * cin, padded(9 * cin));
                let mut weights = vec![0.0; cout * k_pad];
                for co in 0..cout {
                    for ci in 0..cin {
                        for tap in 0..9 {
                            weights[co * k_pad + tap * cin + ci] =
                                (w[(co * cin + ci) * 9 + tap] as f64 * scale[co]) as f32;
                        }
                    }
                }
                (None, FLayer { rows: cout, k, k_pad, weights, bias: shift })
            } else {
                let dw = tensor(&format!("dw{n}.weight"), &[cin, 1, 3, 3])?;
                let (dscale, dshift) = batchnorm(tensor, &format!("dwbn{n}"), cin)?;
                let mut dww = vec![0.0; 9 * cin];
                for c in 0..cin {
                    for tap in 0..9 {
                        dww[tap * cin + c] = (dw[c * 9 + tap] as f64 * dscale[c]) as f32;
                    }
                }
                let w = tensor(&format!("conv{n}.weight"), &[cout, cin, 1, 1])?;
                let (scale, shift) = batchnorm(tensor, &format!("bn{n}"), cout)?;
                let k_pad = padded(cin);
                let mut weights = vec![0.0; cout * k_pad];
                for co in 0..cout {
                    for ci in 0..cin {
                        weights[co * k_pad + ci] = (w[co * cin + ci] as f64 * scale[co]) as f32;
                    }
                }
                (Some((dww, dshift)), FLayer { rows: cout, k: cin, k_pad, weights, bias: shift })
            };
            layers.push(MobileF32Layer { shape: l, side_in, depthwise, conv });
            side_in = l.side_out;
        }
        let (fc1, fc2) = fc_layers(&config, tensor)?;
        Ok(MobileF32Model { config, layers, fc1, fc2 })
    }
}

/// Most tensors of a mobile pass: the input, two per layer, FC1's output.
pub const MAX_TENSORS: usize = 2 * MAX_CONVS + 3;

/// Where every tensor of a mobile forward pass lives in the caller's arena: one region per
/// tensor (`first_layer` / `last_layer` are the steps it is live for: written at the first,
/// last read at the last), plus the column scratch of the stem and the pointwise convolutions
/// (`cols`, live throughout) and, for int8, the int32 sums of one output row (`acc`).
#[derive(Debug, Clone, PartialEq)]
pub struct MobilePlan {
    /// The network planned for.
    pub config: NetConfig,
    /// The engine planned for: f32 ([`forward`]) or int8 (`infer::mobile_int8`).
    pub precision: Precision,
    /// Per tensor, its region (in pass order: the input `input`, then per layer `dw<n>` (not the
    /// stem) and `out<n>`, then `fc1`), then the `cols` scratch and, for int8, `params` and `acc`.
    pub regions: List<Region, { MAX_TENSORS + 4 }>,
    /// Elements of each tensor (same order as `regions`, without `cols`).
    pub elements: List<usize, MAX_TENSORS>,
    /// Bytes the caller must provide (the regions plus up to 63 bytes to align the start).
    pub arena_bytes: usize,
}

/// The most channels any one layer of `cfg` has (inputs or outputs, FC1, the head): the size of
/// the int8 pass's per-layer tables.
pub fn params_channels(cfg: &NetConfig) -> usize {
    cfg.mobile_layers().map(|l| l.cin.max(l.cout)).max().unwrap_or(0).max(cfg.fc).max(cfg.outputs)
}

/// Region names of the mobile pass (static strings, so a plan allocates nothing).
const DW_NAMES: [&str; MAX_CONVS] = [
    "dw1", "dw2", "dw3", "dw4", "dw5", "dw6", "dw7", "dw8", "dw9", "dw10", "dw11", "dw12", "dw13", "dw14", "dw15",
    "dw16",
];
const OUT_NAMES: [&str; MAX_CONVS] = [
    "out1", "out2", "out3", "out4", "out5", "out6", "out7", "out8", "out9", "out10", "out11", "out12", "out13",
    "out14", "out15", "out16",
];

impl MobilePlan {
    /// The f32 plan of a mobile network.
    pub fn new(cfg: &NetConfig) -> Result<MobilePlan> {
        MobilePlan::for_precision(cfg, Precision::F32)
    }

    /// The plan of a mobile network for the f32 or the int8 engine (elements of 4 bytes or 1;
    /// int8 adds the `acc` region of int32 sums for one output row of the widest layer).
    pub fn for_precision(cfg: &NetConfig, precision: Precision) -> Result<MobilePlan> {
        cfg.validate()?;
        if cfg.arch != Arch::Mobile {
            return Err(Error::InvalidArgument { op: "MobilePlan::new", detail: "not a mobile network".into() });
        }
        // Steps: 0 the stem, then per later layer its depthwise (2i - 1) and pointwise (2i)
        // convolution, then FC1 and FC2. (name, elements, written at, last read at)
        let mut tensors: List<(&'static str, usize, usize, usize), MAX_TENSORS> = List::new();
        let mut fits = tensors.push(("input", 2 * cfg.input * cfg.input, 0, 0));
        let mut step = 0usize;
        let mut cols = 0usize;
        let mut last_out = 0usize; // index in `tensors` of the latest layer output
        for (i, l) in cfg.mobile_layers().enumerate() {
            let side = l.side_out;
            if l.stem {
                cols = cols.max(side * padded(9 * l.cin));
                fits &= tensors.push((OUT_NAMES[i], side * side * l.cout, step, step + 1));
            } else {
                let block_in = last_out;
                step += 1;
                fits &= tensors.push((DW_NAMES[i], side * side * l.cin, step, step + 1));
                step += 1;
                if l.residual {
                    // The add runs in the pointwise step: the layer's input is read there.
                    tensors[block_in].3 = step;
                }
                if padded(l.cin) != l.cin {
                    cols = cols.max(side * padded(l.cin));
                }
                fits &= tensors.push((OUT_NAMES[i], side * side * l.cout, step, step + 1));
            }
            last_out = tensors.len() - 1;
        }
        cols = cols.max(padded(cfg.flat_features()));
        // FC1 reads the last output (copied into `cols`) and FC2 reads FC1's; FC2 writes the
        // caller's output.
        step += 1;
        fits &= tensors.push(("fc1", padded(cfg.fc), step, step + 1));
        step += 1;
        if !fits {
            return Err(Error::InvalidArgument { op: "MobilePlan::new", detail: "too many layers".into() });
        }
        // First fit: each tensor at the lowest aligned offset clear of every placed region live
        // at the same time as it.
        let es = match precision {
            Precision::F32 => 4,
            Precision::Int8 => 1,
        };
        let mut regions: List<Region, { MAX_TENSORS + 4 }> = List::new();
        let mut elements: List<usize, MAX_TENSORS> = List::new();
        let mut end = 0usize;
        for &(name, n, first, last) in tensors.iter() {
            let bytes = (n * es).div_ceil(ALIGN) * ALIGN;
            let mut offset = 0usize;
            loop {
                let clash = regions.iter().find(|r| {
                    r.first_layer <= last
                        && first <= r.last_layer
                        && r.offset < offset + bytes
                        && offset < r.offset + r.bytes
                });
                match clash {
                    Some(r) => offset = (r.offset + r.bytes).div_ceil(ALIGN) * ALIGN,
                    None => break,
                }
            }
            // Capacities: one region and one count per tensor, checked when `tensors` filled.
            let placed = regions.push(Region { name, offset, bytes, first_layer: first, last_layer: last });
            let counted = elements.push(n);
            debug_assert!(placed && counted);
            end = end.max(offset + bytes);
        }
        let cols_bytes = (cols * es).div_ceil(ALIGN) * ALIGN;
        let placed =
            regions.push(Region { name: "cols", offset: end, bytes: cols_bytes, first_layer: 0, last_layer: step });
        debug_assert!(placed, "one more region than tensors");
        end += cols_bytes;
        if precision == Precision::Int8 {
            // One layer's decoded bias and requantisation (12 bytes a channel) and depthwise taps
            // laid out [9][c] (9 bytes a channel).
            let bytes = (21 * params_channels(cfg)).div_ceil(ALIGN) * ALIGN;
            let placed = regions.push(Region { name: "params", offset: end, bytes, first_layer: 0, last_layer: step });
            debug_assert!(placed, "three more regions than tensors");
            end += bytes;
            // One output row's int32 sums (the widest row of any layer), or FC1's / the head's.
            let row = cfg.mobile_layers().map(|l| l.side_out * l.cout.max(l.cin)).max().unwrap_or(0);
            let acc = row.max(cfg.fc).max(cfg.outputs);
            let bytes = (acc * 4).div_ceil(ALIGN) * ALIGN;
            let placed = regions.push(Region { name: "acc", offset: end, bytes, first_layer: 0, last_layer: step });
            debug_assert!(placed, "two more regions than tensors");
            end += bytes;
            // One output row's inputs laid out for the SMLAD pointwise kernel
            // (`kernels::nhwc::quads_int8`, used on Arm cores with the DSP extension; planned on
            // every target so that every target's plan is the board's).
            let entries = cfg
                .mobile_layers()
                .map(|l| {
                    crate::kernels::nhwc::quads_int8::scratch_len(l.side_out, if l.stem { 9 * l.cin } else { l.cin })
                })
                .max()
                .unwrap_or(0);
            let bytes = (entries * 8).div_ceil(ALIGN) * ALIGN;
            let placed = regions.push(Region { name: "quads", offset: end, bytes, first_layer: 0, last_layer: step });
            debug_assert!(placed, "one more region than tensors");
            end += bytes;
        }
        Ok(MobilePlan { config: *cfg, precision, regions, elements, arena_bytes: end + ALIGN - 1 })
    }

    /// True if no two regions live at the same step share a byte.
    pub fn live_regions_are_disjoint(&self) -> bool {
        let r: &[Region] = &self.regions;
        r.iter().enumerate().all(|(i, a)| {
            r[i + 1..].iter().all(|b| {
                let together = a.first_layer <= b.last_layer && b.first_layer <= a.last_layer;
                let overlap = a.offset < b.offset + b.bytes && b.offset < a.offset + a.bytes;
                !(together && overlap && a.bytes > 0 && b.bytes > 0)
            })
        })
    }

    /// The region named `name`.
    pub fn region(&self, name: &str) -> Option<&Region> {
        self.regions.iter().find(|r| r.name == name)
    }
}

/// The arena's f32 view of region `r` (`base` is the 64-byte aligned start).
///
/// The regions handed out at one time must be disjoint: the forward pass takes each tensor's
/// region while it is live, and the plan keeps live regions apart.
fn words<'a>(base: *mut u8, r: &Region, n: usize) -> &'a mut [f32] {
    debug_assert!(n * 4 <= r.bytes);
    // SAFETY: the region lies inside the arena (the plan's arena_bytes counted it, `run`
    // checked the arena's length), is 64-byte aligned, and the pass never holds two views of
    // overlapping live regions (live_regions_are_disjoint; tested for every preset).
    as_words(unsafe { core::slice::from_raw_parts_mut(base.add(r.offset), n * 4) })
}

/// The mobile network's f32 forward pass (`input` \[2\]\[P\]\[P\] normalised, `out` the head's
/// outputs). `Reference` and `Fast` give the same bits (`Fast` runs the dot products on the AVX2
/// kernel where there is one); `FastFma` is `Fast` here.
pub fn forward(
    m: &MobileF32Model,
    plan: &MobilePlan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
) -> Result<()> {
    forward_traced(m, plan, input, arena, out, kernels, &mut |_, _, _| {})
}

/// What [`forward_traced`] shows each layer's output to: its name, shape and values.
pub type LayerTap<'a> = dyn FnMut(&str, [usize; 3], &[f32]) + 'a;

/// [`forward`], showing `tap` every layer's output as it leaves the layer: its name (`dw<n>`,
/// `out<n>`, `fc1`, `fc2`), its shape (\[H, W, C\], NHWC) and its values.
pub fn forward_traced(
    m: &MobileF32Model,
    plan: &MobilePlan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
    tap: &mut LayerTap<'_>,
) -> Result<()> {
    let cfg = &m.config;
    check_call("infer::mobile", cfg, plan, Precision::F32, input, out.len(), arena.len())?;
    let p = cfg.input;
    let skip = arena.as_ptr().align_offset(ALIGN);
    let base = arena[skip..].as_mut_ptr();
    let region = |i: usize| (&plan.regions[i], plan.elements[i]);
    let cols_r = plan.region("cols").expect("planned");
    let cols = words(base, cols_r, cols_r.bytes / 4);
    let dot = |w: &[f32], rows: usize, x: &[f32], n: usize, kp: usize, b: &[f32], y: &mut [f32]| match kernels {
        Kernels::Reference => dots_reference(w, rows, x, n, kp, b, y),
        Kernels::Fast | Kernels::FastFma => dots(w, rows, x, n, kp, b, y),
    };
    {
        let (r, n) = region(0);
        let x = words(base, r, n);
        for y in 0..p {
            for xx in 0..p {
                for c in 0..2 {
                    x[(y * p + xx) * 2 + c] = input[c * p * p + y * p + xx];
                }
            }
        }
    }
    let mut cur = 0usize; // index of the current layer input's region
    let mut t = 1usize; // next region to write
    for l in &m.layers {
        let s = l.shape;
        let (si, so) = (l.side_in, s.side_out);
        let (ri, ni) = region(cur);
        let x = words(base, ri, ni);
        let x: &[f32] = x;
        let src: &[f32] = match &l.depthwise {
            None => x,
            Some((dw, db)) => {
                let (rd, nd) = region(t);
                let y = words(base, rd, nd);
                depthwise(x, si, s.cin, s.stride, dw, db, y, so);
                tap(rd.name, [so, so, s.cin], y);
                t += 1;
                y
            }
        };
        let (ro, no) = region(t);
        let y = words(base, ro, no);
        let conv = &l.conv;
        if s.stem {
            // The stem: per output row, its pixels' 3x3 columns, then one dot-product call.
            let kp = conv.k_pad;
            for oy in 0..so {
                let c = &mut cols[..so * kp];
                stem_columns(src, si, &s, oy, kp, c);
                dot(&conv.weights, s.cout, c, so, kp, &conv.bias, &mut y[oy * so * s.cout..(oy + 1) * so * s.cout]);
            }
        } else if conv.k_pad == s.cin {
            dot(&conv.weights, s.cout, &src[..so * so * s.cin], so * so, s.cin, &conv.bias, &mut y[..so * so * s.cout]);
        } else {
            // Channels not a multiple of the kernels' lanes: each row's pixels copied padded.
            let kp = conv.k_pad;
            for oy in 0..so {
                let c = &mut cols[..so * kp];
                padded_pixels(src, so, oy, s.cin, kp, c);
                dot(&conv.weights, s.cout, c, so, kp, &conv.bias, &mut y[oy * so * s.cout..(oy + 1) * so * s.cout]);
            }
        }
        let y = &mut y[..so * so * s.cout];
        y.iter_mut().for_each(|v| *v = v.max(0.0));
        if s.residual {
            // `x` is the layer's input (the plan kept it live through this step).
            y.iter_mut().zip(x.iter()).for_each(|(v, a)| *v += *a);
        }
        tap(ro.name, [so, so, s.cout], y);
        cur = t;
        t += 1;
    }
    let flat = cfg.flat_features();
    let (rx, nx) = region(cur);
    let x = words(base, rx, nx);
    cols[..flat].copy_from_slice(&x[..flat]);
    cols[flat..m.fc1.k_pad].fill(0.0);
    let (r1, n1) = region(t);
    let h = words(base, r1, n1);
    dot(&m.fc1.weights, cfg.fc, cols, 1, m.fc1.k_pad, &m.fc1.bias, &mut h[..cfg.fc]);
    h[..cfg.fc].iter_mut().for_each(|v| *v = v.max(0.0));
    h[cfg.fc..m.fc2.k_pad].fill(0.0);
    tap("fc1", [1, 1, cfg.fc], &h[..cfg.fc]);
    dot(&m.fc2.weights, cfg.outputs, h, 1, m.fc2.k_pad, &m.fc2.bias, out);
    tap("fc2", [1, 1, cfg.outputs], out);
    Ok(())
}

/// The checks both mobile engines make before a pass: the plan is this network's for
/// `precision`, the input is 2 x P x P finite values, `out` has the head's outputs, the arena is
/// large enough.
#[allow(clippy::too_many_arguments)]
pub(super) fn check_call(
    op: &'static str,
    cfg: &NetConfig,
    plan: &MobilePlan,
    precision: Precision,
    input: &[f32],
    outputs: usize,
    arena: usize,
) -> Result<()> {
    if plan.config != *cfg || plan.precision != precision {
        let which = if precision == Precision::F32 { "f32" } else { "int8" };
        return Err(Error::InvalidArgument { op, detail: format!("the plan is not this model's {which} plan") });
    }
    let p = cfg.input;
    if input.len() != 2 * p * p || outputs != cfg.outputs {
        return Err(Error::Shape {
            op,
            expected: format!("input 2x{p}x{p} and {} outputs", cfg.outputs),
            got: format!("input {} and {outputs} outputs", input.len()),
        });
    }
    crate::error::check_finite(op, "input", input)?;
    if arena < plan.arena_bytes {
        return Err(Error::InvalidArgument {
            op,
            detail: format!("arena of {arena} bytes, the plan needs {}", plan.arena_bytes),
        });
    }
    Ok(())
}

/// The stem's im2col rows for output row `oy`: per output pixel its 3x3 window of `l.cin`
/// channels in (ky, kx, cin) order, `kp` columns a pixel, zero outside the image and in the
/// padding columns.
///
/// A window row's taps inside the image are one contiguous run of the input (NHWC), copied at
/// once; a whole row of the stem's two channels is a copy of 6 values, which the compiler
/// inlines (a copy per tap called `memcpy` 9 times a pixel: about 600 instructions a pixel on
/// the Cortex-M7).
pub(super) fn stem_columns<T: Copy + Default>(
    src: &[T],
    si: usize,
    l: &MobileLayer,
    oy: usize,
    kp: usize,
    c: &mut [T],
) {
    c.fill(T::default());
    let cin = l.cin;
    for ox in 0..l.side_out {
        // The window's columns ox * stride - 1 + kx, kx in lo..hi, inside 0..si.
        let x0 = ox * l.stride;
        let lo = usize::from(x0 == 0);
        let hi = (si + 1).saturating_sub(x0).min(3);
        if lo >= hi {
            continue;
        }
        let n = (hi - lo) * cin;
        for ky in 0..3 {
            let iy = (oy * l.stride + ky) as isize - 1;
            if iy < 0 || iy >= si as isize {
                continue;
            }
            let from = (iy as usize * si + x0 + lo - 1) * cin;
            let to = ox * kp + (ky * 3 + lo) * cin;
            let (s, d) = (&src[from..from + n], &mut c[to..to + n]);
            if n == 6 {
                d[..6].copy_from_slice(&s[..6]);
            } else {
                d.copy_from_slice(s);
            }
        }
    }
}

/// Row `oy`'s `so` pixels of `cin` channels copied into rows of `kp` (zero padding columns), for
/// a pointwise conv whose channels are not a multiple of the kernels' lanes.
pub(super) fn padded_pixels<T: Copy + Default>(src: &[T], so: usize, oy: usize, cin: usize, kp: usize, c: &mut [T]) {
    c.fill(T::default());
    for ox in 0..so {
        let from = (oy * so + ox) * cin;
        c[ox * kp..ox * kp + cin].copy_from_slice(&src[from..from + cin]);
    }
}

/// 3x3 depthwise convolution, padding 1, then ReLU: `x` \[si\]\[si\]\[c\] to `y` \[so\]\[so\]\[c\];
/// per output value the bias, then the taps in order (ky, kx).
#[allow(clippy::too_many_arguments)]
fn depthwise(x: &[f32], si: usize, c: usize, stride: usize, w: &[f32], b: &[f32], y: &mut [f32], so: usize) {
    for oy in 0..so {
        for ox in 0..so {
            let o = &mut y[(oy * so + ox) * c..][..c];
            o.copy_from_slice(&b[..c]);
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
                    let xi = &x[(iy as usize * si + ix as usize) * c..][..c];
                    let wt = &w[(ky * 3 + kx) * c..][..c];
                    for ((v, a), k) in o.iter_mut().zip(xi).zip(wt) {
                        *v += *a * *k;
                    }
                }
            }
            o.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
}
