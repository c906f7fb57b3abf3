//! The f32 forward pass over a planned arena: the same NHWC structure, tiling and memory plan
//! as the int8 engine, with BatchNorm folded into the convs at load. It equals the training
//! graph's eval-mode forward to float rounding (tests: 1e-5), and is what calibration observes.

use super::fold::fold_batchnorm;
use super::plan::{as_words, check_call, conv_geometry, Carved, Plan, Precision};
use super::trace::{Point, Tap, Values};
use super::Kernels;
use crate::error::{Error, Result};
use crate::format::safetensors::{Dtype, SafeTensors};
use crate::kernels::nhwc::dots_f32::{dots, dots_reference};
use crate::kernels::nhwc::rows::{chunks, conv_layer, PAR_PIXELS, PAR_ROWS};
use crate::kernels::nhwc::{channels_f32, padded};
use crate::model::config::parse_net_config;
use crate::model::NetConfig;
use std::prelude::v1::*;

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
}

fn floats(f: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
    let t = f.expect(name, Dtype::F32, shape)?;
    let v: Vec<f32> = (0..t.len()).map(|i| t.f32_at(i)).collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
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
        let mut convs = Vec::new();
        for (i, g) in conv_geometry(&config).iter().enumerate() {
            let n = i + 1;
            let w = floats(f, &format!("conv{n}.weight"), &[g.cout, g.cin, 3, 3])?;
            let c = [g.cout];
            let (gamma, beta) = (floats(f, &format!("bn{n}.weight"), &c)?, floats(f, &format!("bn{n}.bias"), &c)?);
            let (mean, var) =
                (floats(f, &format!("bn{n}.running_mean"), &c)?, floats(f, &format!("bn{n}.running_var"), &c)?);
            let (wf, bias) = fold_batchnorm(&w, g.cout, &gamma, &beta, &mean, &var, BN_EPS);
            let mut weights = vec![0.0; g.cout * g.k_pad];
            for co in 0..g.cout {
                for ci in 0..g.cin {
                    for t in 0..9 {
                        weights[co * g.k_pad + t * g.cin + ci] = wf[(co * g.cin + ci) * 9 + t];
                    }
                }
            }
            convs.push(FLayer { rows: g.cout, k: g.k, k_pad: g.k_pad, weights, bias });
        }
        let flat = config.flat_features();
        let (side, ch) = (config.final_side(), *config.convs.last().expect("validated"));
        let w1 = floats(f, "fc1.weight", &[config.fc, flat])?;
        let k1 = padded(flat);
        let mut fc1w = vec![0.0; config.fc * k1];
        for r in 0..config.fc {
            for c in 0..ch {
                for y in 0..side {
                    for x in 0..side {
                        fc1w[r * k1 + (y * side + x) * ch + c] = w1[r * flat + (c * side + y) * side + x];
                    }
                }
            }
        }
        let fc1 =
            FLayer { rows: config.fc, k: flat, k_pad: k1, weights: fc1w, bias: floats(f, "fc1.bias", &[config.fc])? };
        let w2 = floats(f, "fc2.weight", &[config.outputs, config.fc])?;
        let k2 = padded(config.fc);
        let mut fc2w = vec![0.0; config.outputs * k2];
        for r in 0..config.outputs {
            fc2w[r * k2..r * k2 + config.fc].copy_from_slice(&w2[r * config.fc..(r + 1) * config.fc]);
        }
        let fc2 = FLayer {
            rows: config.outputs,
            k: config.fc,
            k_pad: k2,
            weights: fc2w,
            bias: floats(f, "fc2.bias", &[config.outputs])?,
        };
        Ok(F32Model::new(config, convs, fc1, fc2))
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
        F32Model { config, convs, fc1, fc2, fast_convs }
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
    run(m, plan, input, arena, out, observe, kernels, None)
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
    run(m, plan, input, arena, out, None, kernels, Some(tap))
}

#[allow(clippy::too_many_arguments)]
fn run(
    m: &F32Model,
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
    let mut record = |layer: usize, v: &[f32]| {
        if let Some(o) = observe.as_deref_mut() {
            o[layer] = v.iter().fold(o[layer], |a, &b| a.max(b));
        }
    };
    for (li, (g, l)) in plan.geometry.iter().zip(&m.convs).enumerate() {
        let (co, kp) = (g.cout, g.k_pad);
        let pixels = |cols: &[f32], n: usize, y: &mut [f32], fast: bool| {
            if fast {
                dots(&l.weights, co, cols, n, kp, &l.bias, y)
            } else {
                dots_reference(&l.weights, co, cols, n, kp, &l.bias, y)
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
        conv_layer(g, src, dst, cols, rows, |cols, n, y| {
            match (kernels, fma) {
                (Kernels::Reference, _) => pixels(cols, n, y, false),
                (_, Some(wl)) => chunks(y, PAR_PIXELS * co, |i, o| {
                    let n = o.len() / co;
                    channels_f32::dots(wl, &cols[i * PAR_PIXELS * kp..][..n * kp], n, o);
                    o.iter_mut().for_each(|v| *v = v.max(0.0));
                }),
                (Kernels::Fast | Kernels::FastFma, None) => chunks(y, PAR_PIXELS * co, |i, o| {
                    let n = o.len() / co;
                    pixels(&cols[i * PAR_PIXELS * kp..][..n * kp], n, o, true)
                }),
            }
            record(li, y);
        });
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

/// y = W x + b for one column `x` (k_pad long); the fast path splits the rows over threads.
fn linear(l: &FLayer, x: &[f32], y: &mut [f32], kernels: Kernels) {
    let kp = l.k_pad;
    match kernels {
        Kernels::Reference => dots_reference(&l.weights, l.rows, x, 1, kp, &l.bias, y),
        Kernels::Fast | Kernels::FastFma => chunks(y, PAR_ROWS, |i, o| {
            let r0 = i * PAR_ROWS;
            dots(&l.weights[r0 * kp..][..o.len() * kp], o.len(), &x[..kp], 1, kp, &l.bias[r0..][..o.len()], o)
        }),
    }
}
