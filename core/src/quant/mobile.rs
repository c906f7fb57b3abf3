//! Post-training quantisation of a mobile network ([`MobileF32Model`], BatchNorm folded) into a
//! `homnet-int8/2` file for `infer::mobile_int8`, by the rules of the plain network's (module
//! docs of `quant`): per-channel weights, int32 biases, fixed-point requantisation, and
//! per-tensor activation scales from a high value each tensor takes over the calibration
//! inputs: the largest over the inputs of each input's 0.999 quantile ([`CALIBRATION_QUANTILE`];
//! the rarer values saturate at code 127). Measured on the trained mobile network over 500
//! development pairs (docs/checks/mobile-int8-calibration-2026-12-21.txt): f32 19.84 px; int8
//! with the plain network's maximum rule 20.97, with the 0.9999 / 0.999 / 0.99 quantile 20.50 /
//! 19.99 / 25.92.
//!
//! Per layer n after the stem, the file holds `dw<n>.*` (the depthwise conv, its weights
//! \[cin\]\[padded 9\], requantised to the depthwise output's scale) and `conv<n>.*` (the
//! pointwise conv, requantised to the layer output's scale, which for a residual layer is the
//! scale of the sum); a residual layer also `add<n>.multiplier` / `add<n>.shift`, its input's
//! rescale to that scale.

use super::quantize::{file_bytes, head_tensors, hidden_tensors, scale_of, Entry, INPUT_SCALE};
use crate::error::{Error, Result};
use crate::format::safetensors::Dtype;
use crate::infer::f32::FLayer;
use crate::infer::mobile::{forward_traced, MobileF32Model, MobilePlan};
use crate::infer::Kernels;
use crate::kernels::nhwc::padded;
use crate::kernels::nhwc::requant::Requant;
use std::prelude::v1::*;

/// The calibrated high value of every tensor of the mobile pass ([`calibrate`]): per layer its
/// depthwise output (0 for the stem) and its output, then FC1's.
#[derive(Debug, Clone, PartialEq)]
pub struct MobileMaxima {
    /// Per layer: the depthwise output's maximum (the stem: 0).
    pub depthwise: Vec<f32>,
    /// Per layer: the output's maximum (after the residual add).
    pub output: Vec<f32>,
    /// FC1's output.
    pub fc1: f32,
}

/// [`MobileMaxima`] of `model` over `inputs` (each \[2\]\[P\]\[P\] normalised), from the f32
/// engine's traced pass: per tensor, the largest over the inputs of each input's
/// [`CALIBRATION_QUANTILE`] quantile.
pub fn calibrate(model: &MobileF32Model, inputs: &[Vec<f32>]) -> Result<MobileMaxima> {
    if inputs.is_empty() {
        return Err(Error::Empty { op: "quant::mobile::calibrate", what: "calibration inputs" });
    }
    let plan = MobilePlan::new(&model.config)?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut out = vec![0.0; model.config.outputs];
    let n = model.layers.len();
    let mut mx = MobileMaxima { depthwise: vec![0.0; n], output: vec![0.0; n], fc1: 0.0 };
    for x in inputs {
        forward_traced(model, &plan, x, &mut arena, &mut out, Kernels::Fast, &mut |name, _, v| {
            let top = high_value(v);
            let at = |prefix: &str| name.strip_prefix(prefix).and_then(|k| k.parse::<usize>().ok());
            if let Some(k) = at("dw") {
                mx.depthwise[k - 1] = mx.depthwise[k - 1].max(top);
            } else if let Some(k) = at("out") {
                mx.output[k - 1] = mx.output[k - 1].max(top);
            } else if name == "fc1" {
                mx.fc1 = mx.fc1.max(top);
            }
        })?;
    }
    Ok(mx)
}

/// The share of one input's values of a tensor at or below its calibrated value: values above it
/// (rare outliers of one input) saturate at code 127 instead of coarsening every other code.
pub const CALIBRATION_QUANTILE: f64 = 0.999;

/// The [`CALIBRATION_QUANTILE`] quantile of one input's tensor (its maximum for tensors of fewer
/// than 10,000 values).
fn high_value(v: &[f32]) -> f32 {
    let drop = ((v.len() as f64) * (1.0 - CALIBRATION_QUANTILE)) as usize;
    if drop == 0 {
        return v.iter().fold(0.0f32, |a, &b| a.max(b));
    }
    let mut top: Vec<f32> = v.to_vec();
    let k = top.len() - 1 - drop;
    let (_, kth, _) = top.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    kth.max(0.0)
}

/// The int8 file of a mobile `model`, activation scales from `maxima` ([`calibrate`]); `meta` is
/// added to the file's metadata.
pub fn quantize(model: &MobileF32Model, maxima: &MobileMaxima, meta: &[(String, String)]) -> Result<Vec<u8>> {
    let n = model.layers.len();
    let all = maxima.depthwise.iter().chain(&maxima.output).chain([&maxima.fc1]);
    if maxima.depthwise.len() != n || maxima.output.len() != n || all.clone().any(|m| !m.is_finite() || *m < 0.0) {
        return Err(Error::InvalidArgument {
            op: "quant::mobile::quantize",
            detail: format!("bad calibration maxima {maxima:?}"),
        });
    }
    let mut tensors: Vec<Entry> = vec![("input_scale".into(), Dtype::F32, vec![1], INPUT_SCALE.to_le_bytes().to_vec())];
    let mut s_in = INPUT_SCALE;
    for (i, l) in model.layers.iter().enumerate() {
        let k = i + 1;
        let s_out = scale_of(maxima.output[i]);
        let conv_in = match &l.depthwise {
            None => s_in,
            Some((w, b)) => {
                // The depthwise weights as a layer of `cin` rows over 9 taps.
                let c = l.shape.cin;
                let kp = padded(9);
                let mut weights = vec![0.0; c * kp];
                for ch in 0..c {
                    for tap in 0..9 {
                        weights[ch * kp + tap] = w[tap * c + ch];
                    }
                }
                let dw = FLayer { rows: c, k: 9, k_pad: kp, weights, bias: b.clone() };
                let s_dw = scale_of(maxima.depthwise[i]);
                hidden_tensors(&mut tensors, &format!("dw{k}"), &dw, s_in, s_dw)?;
                s_dw
            }
        };
        hidden_tensors(&mut tensors, &format!("conv{k}"), &l.conv, conv_in, s_out)?;
        if l.shape.residual {
            let m = s_in as f64 / s_out as f64;
            let r = Requant::from_real(m).ok_or_else(|| Error::InvalidArgument {
                op: "quant::mobile",
                detail: format!("add{k}: rescale {m} out of range"),
            })?;
            tensors.push((format!("add{k}.multiplier"), Dtype::I32, vec![1], r.multiplier.to_le_bytes().to_vec()));
            tensors.push((format!("add{k}.shift"), Dtype::U8, vec![1], vec![r.shift as u8]));
        }
        s_in = s_out;
    }
    let s_fc1 = scale_of(maxima.fc1);
    hidden_tensors(&mut tensors, "fc1", &model.fc1, s_in, s_fc1)?;
    head_tensors(&mut tensors, &model.fc2, s_fc1);
    let rule = "per tensor the largest over the calibration inputs of each input's 0.999 quantile, / 127";
    Ok(file_bytes(&tensors, &model.config, rule, meta))
}
