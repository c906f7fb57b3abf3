//! The f32 forward pass over a planned arena: the same NHWC structure, tiling and memory plan
//! as the int8 engine, with BatchNorm folded into the convs at load. It equals the training
//! graph's eval-mode forward to float rounding (tests: 1e-5), and is what calibration observes.

use super::load::{open_in_place, LoadError, LoadErrorKind, Name, Source};
use super::plan::{as_words, check_call, conv_geometry, Carved, Plan, Precision};
use super::trace::{Point, Tap, Values};
use super::Kernels;
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors, Words};
use crate::kernels::nhwc::dots_f32::{dots, dots_reference};
use crate::kernels::nhwc::rows::{chunks, conv_layer, conv_layer_split, PAR_MIN_MACS, PAR_ROWS};
use crate::kernels::nhwc::{channels_f32, gemv_f32, padded, winograd_f32, ConvGeom};
use crate::list::List;
use crate::model::config::parse_net_config;
use crate::model::config::MAX_CONVS;
use crate::model::NetConfig;
use std::prelude::v1::*;

/// Where a model's tensors come from, by name and shape (training layout): their values, or an
/// error if one is missing, of another shape or not finite.
pub type TensorSource<'a> = dyn FnMut(&str, &[usize]) -> Result<Vec<f32>> + 'a;

/// BatchNorm's epsilon in homnet's training graph.
pub const BN_EPS: f32 = 1e-5;

/// One layer: weights \[rows\]\[k_pad\] (zero padding), bias \[rows\].
#[derive(Debug, Clone, PartialEq)]
pub struct FLayer {
    /// Output channels (rows of the weights).
    pub rows: usize,
    /// Inputs per output.
    pub k: usize,
    /// `k` rounded up to the kernels' multiple (the extra columns are zero).
    pub k_pad: usize,
    /// \[rows\]\[k_pad\], conv columns ordered (ky, kx, cin).
    pub weights: Vec<f32>,
    /// \[rows\], BatchNorm folded in.
    pub bias: Vec<f32>,
}

/// A network for the f32 engine: BatchNorm folded into the convs, weights in engine order.
#[derive(Debug, Clone, PartialEq)]
pub struct F32Model {
    /// The architecture.
    pub config: NetConfig,
    /// One layer per conv, in order.
    pub convs: Vec<FLayer>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: FLayer,
    /// The head.
    pub fc2: FLayer,
    /// Per conv layer, its weights re-laid for the fast mode ([`Kernels::FastFma`]) where this
    /// CPU has the kernel (made once at load).
    pub fast_convs: Vec<Option<channels_f32::Weights>>,
    /// Per conv layer, its Winograd weights for the fast mode where the layer is eligible and
    /// this CPU has the kernel (made once at load); the fast mode runs these before
    /// `fast_convs`. Set an entry to `None` to run that layer on the channel kernel instead.
    pub winograd_convs: Vec<Option<winograd_f32::Weights>>,
}

/// Tensor `name` of a weights file as f32 values, checked for its dtype, shape and finite values.
pub(crate) fn floats(f: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = f.expect(name, Dtype::F32, shape)?;
    let v: Vec<f32> = (0..t.len()).map(|i| t.f32_at(i)).collect();
    if let Some(i) = crate::error::first_non_finite(&v) {
        return Err(Error::InvalidArgument { op: "F32Model", detail: format!("tensor '{name}' has {} at {i}", v[i]) });
    }
    Ok(v)
}

impl F32Model {
    /// From a `homnet-weights` file (version 2, or 1 unchecked) (training layout: NCHW conv weights, BatchNorm separate):
    /// folds BatchNorm, reorders conv columns to (ky, kx, cin) and FC1's columns from NCHW to
    /// NHWC flatten order.
    pub fn from_weights_file(f: &SafeTensors) -> Result<F32Model> {
        crate::format::check_format(f.meta("format"), crate::format::WEIGHTS, f.checked)?;
        let config = parse_net_config(f.meta("config").unwrap_or(""))?;
        F32Model::from_tensors(config, &mut |name, shape| floats(f, name, shape))
    }

    /// The same from tensors in the training layout given by name (`conv1.weight` [cout, cin, 3,
    /// 3], `bn1.weight`, `bn1.bias`, `bn1.running_mean`, `bn1.running_var`, ..., `fc1.weight`
    /// [fc, flat], `fc1.bias`, `fc2.weight`, `fc2.bias`): `tensor(name, shape)` returns the
    /// tensor's values, or an error if it is missing, of another shape or not finite. This is
    /// how a training checkpoint or a network in memory becomes an engine model without a file.
    pub fn from_tensors(config: NetConfig, tensor: &mut TensorSource<'_>) -> Result<F32Model> {
        if config.arch != crate::model::config::Arch::Plain {
            return Err(crate::Error::InvalidArgument {
                op: "F32Model::from_tensors",
                detail: "a mobile network runs on infer::mobile, not this engine".into(),
            });
        }
        let mut convs = Vec::new();
        for (i, g) in conv_geometry(&config).iter().enumerate() {
            let n = i + 1;
            let w = tensor(&format!("conv{n}.weight"), &[g.cout, g.cin, 3, 3])?;
            let c = [g.cout];
            let (gamma, beta) = (tensor(&format!("bn{n}.weight"), &c)?, tensor(&format!("bn{n}.bias"), &c)?);
            let (mean, var) = (tensor(&format!("bn{n}.running_mean"), &c)?, tensor(&format!("bn{n}.running_var"), &c)?);
            let (mut weights, mut bias) = (vec![0.0; g.cout * g.k_pad], vec![0.0; g.cout]);
            fill_conv(g, [&w[..], &gamma, &beta, &mean, &var], &mut weights, &mut bias);
            convs.push(FLayer { rows: g.cout, k: g.k, k_pad: g.k_pad, weights, bias });
        }
        let (fc1, fc2) = fc_layers(&config, tensor)?;
        Ok(F32Model::new(config, convs, fc1, fc2))
    }

    /// The model's layers, borrowed (what the forward pass runs on).
    pub fn layers(&self) -> F32Layers<'_> {
        let mut convs = List::new();
        let mut fast_convs = List::new();
        let mut winograd_convs = List::new();
        for (i, l) in self.convs.iter().enumerate() {
            // At most MAX_CONVS: the config was checked.
            let fits = convs.push(l.as_ref())
                && fast_convs.push(self.fast_convs.get(i).and_then(|w| w.as_ref()))
                && winograd_convs.push(self.winograd_convs.get(i).and_then(|w| w.as_ref()));
            debug_assert!(fits, "a config has at most MAX_CONVS convs");
        }
        F32Layers {
            config: self.config,
            convs,
            fc1: self.fc1.as_ref(),
            fc2: self.fc2.as_ref(),
            fast_convs,
            winograd_convs,
        }
    }

    /// A model from its folded layers (engine layout), with the fast mode's re-laid weights made
    /// where this CPU has the kernel.
    pub fn new(config: NetConfig, convs: Vec<FLayer>, fc1: FLayer, fc2: FLayer) -> F32Model {
        let fast_convs = convs
            .iter()
            .map(|l| {
                (channels_f32::available() && channels_f32::eligible(l.rows))
                    .then(|| channels_f32::Weights::new(&l.weights, &l.bias, l.rows, l.k_pad))
            })
            .collect();
        let winograd_convs = conv_geometry(&config)
            .iter()
            .zip(&convs)
            .map(|(g, l)| {
                (winograd_f32::available() && winograd_f32::eligible(g) && l.rows == g.cout && l.k_pad == g.k_pad)
                    .then(|| winograd_f32::Weights::new(&l.weights, &l.bias, g))
            })
            .collect();
        F32Model { config, convs, fc1, fc2, fast_convs, winograd_convs }
    }

    /// Per conv layer, the kernel the fast mode ([`Kernels::FastFma`]) runs it on:
    /// `"winograd_f32"`, `"channels_f32"` or `"dots_f32"` (the exact mode's, where neither fits).
    pub fn fast_kernels(&self) -> Vec<&'static str> {
        (0..self.convs.len())
            .map(|i| match (self.winograd_convs.get(i), self.fast_convs.get(i)) {
                (Some(Some(_)), _) => "winograd_f32",
                (_, Some(Some(_))) => "channels_f32",
                _ => "dots_f32",
            })
            .collect()
    }
}

impl FLayer {
    /// The layer, borrowed.
    pub fn as_ref(&self) -> LayerRef<'_> {
        LayerRef { rows: self.rows, k: self.k, k_pad: self.k_pad, weights: &self.weights, bias: &self.bias }
    }
}

/// One layer of folded weights, borrowed: from an [`F32Model`], or from caller memory
/// ([`F32Layers::from_bytes_into`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LayerRef<'a> {
    /// Output channels (rows of the weights).
    pub rows: usize,
    /// Inputs per output.
    pub k: usize,
    /// `k` rounded up to the kernels' multiple (the extra columns are zero).
    pub k_pad: usize,
    /// \[rows\]\[k_pad\], conv columns ordered (ky, kx, cin).
    pub weights: &'a [f32],
    /// \[rows\], BatchNorm folded in.
    pub bias: &'a [f32],
}

/// A network for the f32 engine over borrowed layers, allocating nothing: what the forward pass
/// runs on. [`F32Model::layers`] borrows a model's; [`F32Layers::from_bytes_into`] folds a weights
/// file into caller memory (for boards and the C ABI).
#[derive(Debug, Clone, Copy)]
pub struct F32Layers<'a> {
    /// The architecture.
    pub config: NetConfig,
    /// One layer per conv, in order.
    pub convs: List<LayerRef<'a>, MAX_CONVS>,
    /// FC1 (columns in NHWC flatten order).
    pub fc1: LayerRef<'a>,
    /// The head.
    pub fc2: LayerRef<'a>,
    /// Per conv, the fast mode's re-laid weights where there are some.
    pub fast_convs: List<Option<&'a channels_f32::Weights>, MAX_CONVS>,
    /// Per conv, the fast mode's Winograd weights where there are some.
    pub winograd_convs: List<Option<&'a winograd_f32::Weights>, MAX_CONVS>,
}

/// Values of a tensor by index: decoded floats, or a file's little-endian bytes read in place.
trait Floats {
    fn at(&self, i: usize) -> f32;
}

impl Floats for &[f32] {
    fn at(&self, i: usize) -> f32 {
        self[i]
    }
}

impl Floats for Words<'_> {
    fn at(&self, i: usize) -> f32 {
        self.f32_at(i)
    }
}

/// Conv `g`'s weights \[cout\]\[cin\]\[3\]\[3\] folded with its BatchNorm (`t` = weight, gamma,
/// beta, running mean, running var) into `w` \[cout\]\[k_pad\] (columns (ky, kx, cin), padding
/// zero) and `b` \[cout\]: `fold::fold_batchnorm`'s arithmetic, element for element.
fn fill_conv<T: Floats>(g: &ConvGeom, t: [T; 5], w: &mut [f32], b: &mut [f32]) {
    let [wt, gamma, beta, mean, var] = t;
    w.fill(0.0);
    for co in 0..g.cout {
        let s = gamma.at(co) as f64 / libm::sqrt(var.at(co) as f64 + BN_EPS as f64);
        for ci in 0..g.cin {
            for tap in 0..9 {
                w[co * g.k_pad + tap * g.cin + ci] = (wt.at((co * g.cin + ci) * 9 + tap) as f64 * s) as f32;
            }
        }
        b[co] = (beta.at(co) as f64 - mean.at(co) as f64 * s) as f32;
    }
}

/// FC1's weights \[fc\]\[flat\] (NCHW flatten order) into `w` \[fc\]\[k_pad\] in NHWC order.
fn fill_fc1<T: Floats>(config: &NetConfig, wt: T, w: &mut [f32]) {
    let (flat, k1) = (config.flat_features(), padded(config.flat_features()));
    let (side, ch) = (config.final_side(), *config.convs.last().expect("validated"));
    w.fill(0.0);
    for r in 0..config.fc {
        for c in 0..ch {
            for y in 0..side {
                for x in 0..side {
                    w[r * k1 + (y * side + x) * ch + c] = wt.at(r * flat + (c * side + y) * side + x);
                }
            }
        }
    }
}

/// FC2's weights \[outputs\]\[fc\] into `w` \[outputs\]\[k_pad\].
fn fill_fc2<T: Floats>(config: &NetConfig, wt: T, w: &mut [f32]) {
    let k2 = padded(config.fc);
    w.fill(0.0);
    for r in 0..config.outputs {
        for c in 0..config.fc {
            w[r * k2 + c] = wt.at(r * config.fc + c);
        }
    }
}

/// FC1 (columns reordered from NCHW to NHWC flatten order) and FC2 of either architecture, from
/// tensors in the training layout.
pub(crate) fn fc_layers(config: &NetConfig, tensor: &mut TensorSource<'_>) -> Result<(FLayer, FLayer)> {
    let flat = config.flat_features();
    let w1 = tensor("fc1.weight", &[config.fc, flat])?;
    let k1 = padded(flat);
    let mut fc1w = vec![0.0; config.fc * k1];
    fill_fc1(config, &w1[..], &mut fc1w);
    let fc1 = FLayer { rows: config.fc, k: flat, k_pad: k1, weights: fc1w, bias: tensor("fc1.bias", &[config.fc])? };
    let w2 = tensor("fc2.weight", &[config.outputs, config.fc])?;
    let k2 = padded(config.fc);
    let mut fc2w = vec![0.0; config.outputs * k2];
    fill_fc2(config, &w2[..], &mut fc2w);
    let fc2 = FLayer {
        rows: config.outputs,
        k: config.fc,
        k_pad: k2,
        weights: fc2w,
        bias: tensor("fc2.bias", &[config.outputs])?,
    };
    Ok((fc1, fc2))
}

/// Floats of caller memory [`F32Layers::from_bytes_into`] fills for a network.
pub fn storage_floats(config: &NetConfig) -> usize {
    let convs: usize = conv_geometry(config).iter().map(|g| g.cout * g.k_pad + g.cout).sum();
    convs + config.fc * padded(config.flat_features()) + config.fc + config.outputs * padded(config.fc) + config.outputs
}

impl<'a> F32Layers<'a> {
    /// [`storage_floats`] for the network of a `homnet-weights` file, read in place (its
    /// layout, checksum, format and config checked; the tensors are checked when it is loaded).
    pub fn storage_floats_for(bytes: &[u8]) -> core::result::Result<usize, LoadError> {
        let (_, config) =
            open_in_place(bytes, crate::format::WEIGHTS, "metadata 'format' is not homnet-weights/2 (or /1)")?;
        Ok(storage_floats(&config))
    }

    /// The network of a `homnet-weights` file (version 2, or 1 unchecked), read in place and
    /// folded into `storage` (at least [`storage_floats`] of its config), allocating nothing:
    /// the same checks as [`F32Model::from_weights_file`] (format, checksum, config, every
    /// tensor's dtype and shape, finite values) and, under [`Kernels::Fast`], the same bits.
    /// The fast mode's re-laid weights are not made (every conv runs the exact kernels).
    pub fn from_bytes_into(bytes: &'a [u8], storage: &'a mut [f32]) -> core::result::Result<F32Layers<'a>, LoadError> {
        let (h, config) =
            open_in_place(bytes, crate::format::WEIGHTS, "metadata 'format' is not homnet-weights/2 (or /1)")?;
        if storage.len() < storage_floats(&config) {
            return Err(LoadError {
                kind: LoadErrorKind::Storage,
                detail: "smaller than the network needs",
                name: Name::default(),
            });
        }
        let f: &dyn Source<'a> = &h;
        let get = |name: Name, shape: &[usize]| -> core::result::Result<Words<'a>, LoadError> {
            let w = Words(f.get(name, Dtype::F32, shape)?);
            match (0..w.len()).any(|i| !w.f32_at(i).is_finite()) {
                true => Err(LoadError { kind: LoadErrorKind::Tensor, detail: "a value is not finite", name }),
                false => Ok(w),
            }
        };
        let take = |rest: &mut &'a mut [f32], n: usize| -> &'a mut [f32] {
            let (head, tail) = core::mem::take(rest).split_at_mut(n);
            *rest = tail;
            head
        };
        let mut rest: &'a mut [f32] = storage;
        let mut convs = List::new();
        for (i, g) in conv_geometry(&config).iter().enumerate() {
            let at =
                |what: &str| Name::of(format_args!("{}{}.{what}", if what == "weight" { "conv" } else { "bn" }, i + 1));
            let c = [g.cout];
            let t = [
                get(at("weight"), &[g.cout, g.cin, 3, 3])?,
                get(Name::of(format_args!("bn{}.weight", i + 1)), &c)?,
                get(at("bias"), &c)?,
                get(at("running_mean"), &c)?,
                get(at("running_var"), &c)?,
            ];
            let (w, b) = (take(&mut rest, g.cout * g.k_pad), take(&mut rest, g.cout));
            fill_conv(g, t, w, b);
            let fits = convs.push(LayerRef { rows: g.cout, k: g.k, k_pad: g.k_pad, weights: w, bias: b });
            debug_assert!(fits, "a config has at most MAX_CONVS convs");
        }
        let (flat, fc, outputs) = (config.flat_features(), config.fc, config.outputs);
        let (k1, k2) = (padded(flat), padded(fc));
        let w1 = get(Name::of(format_args!("fc1.weight")), &[fc, flat])?;
        let b1 = get(Name::of(format_args!("fc1.bias")), &[fc])?;
        let w2 = get(Name::of(format_args!("fc2.weight")), &[outputs, fc])?;
        let b2 = get(Name::of(format_args!("fc2.bias")), &[outputs])?;
        let (fw1, fb1) = (take(&mut rest, fc * k1), take(&mut rest, fc));
        fill_fc1(&config, w1, fw1);
        fb1.iter_mut().enumerate().for_each(|(i, v)| *v = b1.f32_at(i));
        let (fw2, fb2) = (take(&mut rest, outputs * k2), take(&mut rest, outputs));
        fill_fc2(&config, w2, fw2);
        fb2.iter_mut().enumerate().for_each(|(i, v)| *v = b2.f32_at(i));
        Ok(F32Layers {
            config,
            convs,
            fc1: LayerRef { rows: fc, k: flat, k_pad: k1, weights: fw1, bias: fb1 },
            fc2: LayerRef { rows: outputs, k: fc, k_pad: k2, weights: fw2, bias: fb2 },
            fast_convs: List::new(),
            winograd_convs: List::new(),
        })
    }
}

/// The f32 forward pass (`input` \[2\]\[P\]\[P\] normalised, `out` the head's outputs). With
/// `observe`, records per layer (convs, then FC1) the largest output value, for calibration.
pub fn forward(
    m: &F32Model,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    observe: Option<&mut [f32]>,
    kernels: Kernels,
) -> Result<()> {
    run(&m.layers(), plan, input, arena, out, observe, kernels, None)
}

/// [`forward`] on borrowed layers (a model read into caller memory).
pub fn forward_layers(
    m: &F32Layers<'_>,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
) -> Result<()> {
    run(m, plan, input, arena, out, None, kernels, None)
}

/// [`forward`], showing `tap` the input and every layer's output as it leaves the layer
/// ([`super::trace`]).
pub fn forward_traced(
    m: &F32Model,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    kernels: Kernels,
    tap: &mut dyn FnMut(Tap<'_>),
) -> Result<()> {
    run(&m.layers(), plan, input, arena, out, None, kernels, Some(tap))
}

#[allow(clippy::too_many_arguments)]
fn run(
    m: &F32Layers<'_>,
    plan: &Plan,
    input: &[f32],
    arena: &mut [u8],
    out: &mut [f32],
    mut observe: Option<&mut [f32]>,
    kernels: Kernels,
    mut tap: Option<&mut dyn FnMut(Tap<'_>)>,
) -> Result<()> {
    let cfg = &m.config;
    let p = cfg.input;
    check_call("infer::f32", plan, cfg, Precision::F32, input, out)?;
    let mut carved = Carved::new(plan, arena)?;
    let mut src: &mut [f32] = as_words(carved.take("act0"));
    let mut dst: &mut [f32] = as_words(carved.take("act1"));
    let cols: &mut [f32] = as_words(carved.take("cols"));
    let rows: &mut [f32] = as_words(carved.take("rows"));
    for y in 0..p {
        for x in 0..p {
            for c in 0..2 {
                src[(y * p + x) * 2 + c] = input[c * p * p + y * p + x];
            }
        }
    }
    let mut show = |point: Point, shape: [usize; 3], v: &[f32]| {
        if let Some(t) = tap.as_deref_mut() {
            t(Tap { point, shape, values: Values::F32(&v[..shape.iter().product::<usize>()]) });
        }
    };
    show(Point::Input, [p, p, 2], src);
    let observing = observe.is_some();
    let mut record = |layer: usize, v: &[f32]| {
        if let Some(o) = observe.as_deref_mut() {
            o[layer] = v.iter().fold(o[layer], |a, &b| a.max(b));
        }
    };
    for (li, (g, l)) in plan.geometry.iter().zip(&m.convs).enumerate() {
        let (co, kp) = (g.cout, g.k_pad);
        let pixels = |cols: &[f32], n: usize, y: &mut [f32], fast: bool| {
            if fast {
                dots(l.weights, co, cols, n, kp, l.bias, y)
            } else {
                dots_reference(l.weights, co, cols, n, kp, l.bias, y)
            }
            y.iter_mut().for_each(|v| *v = v.max(0.0));
        };
        // A model built without re-laid weights (or for another CPU) runs the exact kernels.
        let fma = match (kernels, m.fast_convs.get(li)) {
            (Kernels::FastFma, Some(Some(wl))) if channels_f32::available() && wl.rows == co && wl.k_pad == kp => {
                Some(wl)
            }
            _ => None,
        };
        // Winograd in the fast mode, except in a calibration pass (which records each layer's
        // maximum through `conv_layer`).
        let winograd = match (kernels, m.winograd_convs.get(li)) {
            (Kernels::FastFma, Some(Some(wl)))
                if !observing
                    && winograd_f32::available()
                    && winograd_f32::eligible(g)
                    && wl.cin == g.cin
                    && wl.cout == co =>
            {
                Some(wl)
            }
            _ => None,
        };
        match (kernels, winograd, fma, observing) {
            // The fast mode's Winograd layers: a tile row per work item.
            (_, Some(wl), _, _) => winograd_f32::layer(g, wl, src, dst, cols, PAR_MIN_MACS),
            // The reference, and a calibration pass (it records each layer's maximum in order).
            (Kernels::Reference, _, _, _) | (_, _, _, true) => conv_layer(g, src, dst, cols, rows, |cols, n, y| {
                match (kernels, fma) {
                    (Kernels::Reference, _) => pixels(cols, n, y, false),
                    (_, Some(wl)) => {
                        channels_f32::dots(wl, cols, n, y);
                        y.iter_mut().for_each(|v| *v = v.max(0.0));
                    }
                    (_, None) => pixels(cols, n, y, true),
                }
                record(li, y);
            }),
            // The fast kernels: each layer one parallel region, a row pair per work item.
            (_, None, Some(wl), false) => conv_layer_split(g, src, dst, cols, rows, PAR_MIN_MACS, |cols, n, y| {
                channels_f32::dots(wl, cols, n, y);
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }),
            (_, None, None, false) => {
                conv_layer_split(g, src, dst, cols, rows, PAR_MIN_MACS, |cols, n, y| pixels(cols, n, y, true))
            }
        }
        show(Point::Conv(li), [g.out_side(), g.out_side(), co], dst);
        core::mem::swap(&mut src, &mut dst);
    }
    let flat = cfg.flat_features();
    cols[..flat].copy_from_slice(&src[..flat]);
    cols[flat..m.fc1.k_pad].fill(0.0);
    linear(&m.fc1, cols, &mut dst[..cfg.fc], kernels);
    dst[..cfg.fc].iter_mut().for_each(|v| *v = v.max(0.0));
    record(m.convs.len(), &dst[..cfg.fc]);
    show(Point::Fc1, [1, 1, cfg.fc], dst);
    dst[cfg.fc..m.fc2.k_pad].fill(0.0);
    linear(&m.fc2, dst, out, kernels);
    show(Point::Fc2, [1, 1, cfg.outputs], out);
    Ok(())
}

/// y = W x + b for one column `x` (k_pad long); the fast paths split the rows over threads (the
/// exact mode's order, or in the fast mode `gemv_f32`'s).
fn linear(l: &LayerRef<'_>, x: &[f32], y: &mut [f32], kernels: Kernels) {
    let kp = l.k_pad;
    match kernels {
        Kernels::Reference => dots_reference(l.weights, l.rows, x, 1, kp, l.bias, y),
        Kernels::FastFma if gemv_f32::available() && kp.is_multiple_of(32) => chunks(y, PAR_ROWS, |i, o| {
            let r0 = i * PAR_ROWS;
            gemv_f32::gemv(&l.weights[r0 * kp..][..o.len() * kp], o.len(), kp, x, &l.bias[r0..][..o.len()], o)
        }),
        Kernels::Fast | Kernels::FastFma => chunks(y, PAR_ROWS, |i, o| {
            let r0 = i * PAR_ROWS;
            dots(&l.weights[r0 * kp..][..o.len() * kp], o.len(), &x[..kp], 1, kp, &l.bias[r0..][..o.len()], o)
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The loaders' folding is `fold_batchnorm` followed by the (ky, kx, cin) re-layout, bit for bit.
    #[test]
    fn fill_conv_is_fold_batchnorm_re_laid() {
        let g = ConvGeom { side: 4, cin: 3, cout: 2, pool: false, k: 27, k_pad: padded(27) };
        let mut rng = crate::rng::Rng::new(5);
        let w: Vec<f32> = (0..2 * 27).map(|_| rng.normal()).collect();
        let (gamma, beta, mean, var) = ([1.5f32, -0.7], [0.1f32, 0.2], [0.3f32, -0.4], [2.0f32, 0.5]);
        let (wf, bf) = super::super::fold::fold_batchnorm(&w, 2, &gamma, &beta, &mean, &var, BN_EPS);
        let (mut lw, mut lb) = (vec![9.0; 2 * g.k_pad], vec![0.0; 2]);
        fill_conv(&g, [&w[..], &gamma[..], &beta[..], &mean[..], &var[..]], &mut lw, &mut lb);
        for co in 0..2 {
            for ci in 0..3 {
                for t in 0..9 {
                    assert_eq!(lw[co * g.k_pad + t * 3 + ci].to_bits(), wf[(co * 3 + ci) * 9 + t].to_bits());
                }
            }
            assert!(lw[co * g.k_pad + 27..(co + 1) * g.k_pad].iter().all(|&v| v == 0.0));
            assert_eq!(lb[co].to_bits(), bf[co].to_bits());
        }
    }
}
