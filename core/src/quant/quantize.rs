//! Post-training quantisation of an [`F32Model`] (BatchNorm already folded) into a
//! `homnet-int8/2` file, with activation scales calibrated on real inputs (module docs of
//! `quant` state the rules).

use crate::error::{Error, Result};
use crate::format::safetensors::{serialize, Dtype};
use crate::infer::f32::{forward, F32Model, FLayer};
use crate::infer::int8::FORMAT;
use crate::infer::{Kernels, Plan, Precision};
use crate::kernels::nhwc::requant::{quantize_value, Requant};
use crate::model::config::Arch;
use crate::model::NetConfig;
use std::prelude::v1::*;

/// Inputs are normalised to [-1, 1]: scale 1/127.
pub const INPUT_SCALE: f32 = 1.0 / 127.0;

/// Largest activation per layer (convs, then FC1) of the f32 engine over the inputs.
pub fn calibrate(model: &F32Model, inputs: &[Vec<f32>]) -> Result<Vec<f32>> {
    if inputs.is_empty() {
        return Err(Error::Empty { op: "quant::calibrate", what: "calibration inputs" });
    }
    let plan = Plan::new(&model.config, Precision::F32)?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut out = vec![0.0; model.config.outputs];
    let mut maxima = vec![0.0f32; model.convs.len() + 1];
    for x in inputs {
        forward(model, &plan, x, &mut arena, &mut out, Some(&mut maxima), Kernels::Fast)?;
    }
    Ok(maxima)
}

pub(crate) struct QuantLayer {
    pub(crate) weights: Vec<u8>,
    pub(crate) weight_scale: Vec<f32>,
    pub(crate) bias: Vec<i32>,
}

pub(crate) fn quantize_layer(l: &FLayer, in_scale: f32) -> QuantLayer {
    let mut weights = vec![0u8; l.rows * l.k_pad];
    let mut weight_scale = Vec::with_capacity(l.rows);
    let mut bias = Vec::with_capacity(l.rows);
    for r in 0..l.rows {
        let row = &l.weights[r * l.k_pad..][..l.k];
        let max = row.iter().fold(0.0f32, |a, &b| a.max(b.abs()));
        let s = if max > 0.0 { max / 127.0 } else { 1.0 };
        for (k, &w) in row.iter().enumerate() {
            weights[r * l.k_pad + k] = quantize_value(w, s, -127, 127) as i8 as u8;
        }
        weight_scale.push(s);
        let b = l.bias[r] as f64 / (in_scale as f64 * s as f64);
        bias.push(libm::round(b).clamp(i32::MIN as f64 / 2.0, i32::MAX as f64 / 2.0) as i32);
    }
    QuantLayer { weights, weight_scale, bias }
}

pub(crate) fn le<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| f(x)).collect()
}

/// The int8 file for `model`, activation scales from `maxima` (see [`calibrate`]); `meta` is
/// added to the file's metadata (head, rho, target scale, provenance).
pub fn quantize(model: &F32Model, maxima: &[f32], meta: &[(String, String)]) -> Result<Vec<u8>> {
    let n = model.convs.len();
    if maxima.len() != n + 1 || maxima.iter().any(|m| !m.is_finite() || *m < 0.0) {
        return Err(Error::InvalidArgument {
            op: "quant::quantize",
            detail: format!("bad calibration maxima {maxima:?}"),
        });
    }
    let mut tensors: Vec<Entry> = vec![("input_scale".into(), Dtype::F32, vec![1], INPUT_SCALE.to_le_bytes().to_vec())];
    let mut in_scale = INPUT_SCALE;
    let layers: Vec<(String, &FLayer)> = model
        .convs
        .iter()
        .enumerate()
        .map(|(i, l)| (format!("conv{}", i + 1), l))
        .chain([("fc1".to_string(), &model.fc1)])
        .collect();
    for ((name, l), &mx) in layers.iter().zip(maxima) {
        let out_scale = scale_of(mx);
        hidden_tensors(&mut tensors, name, l, in_scale, out_scale)?;
        in_scale = out_scale;
    }
    head_tensors(&mut tensors, &model.fc2, in_scale);
    Ok(file_bytes(&tensors, &model.config, "max |activation| per layer over the calibration inputs / 127", meta))
}

/// A tensor list entry: name, dtype, shape, little-endian bytes.
pub(crate) type Entry = (String, Dtype, Vec<usize>, Vec<u8>);

/// The scale of an activation tensor whose calibrated high value is `max` (a tensor that never
/// fired: 1/127; any value works, its codes are 0).
pub(crate) fn scale_of(max: f32) -> f32 {
    if max > 0.0 {
        max / 127.0
    } else {
        1.0 / 127.0
    }
}

/// Pushes hidden layer `name`'s tensors: `l` quantised for input scale `s_in`, requantised to
/// `s_out` per output channel.
pub(crate) fn hidden_tensors(tensors: &mut Vec<Entry>, name: &str, l: &FLayer, s_in: f32, s_out: f32) -> Result<()> {
    let q = quantize_layer(l, s_in);
    let mut mult = Vec::with_capacity(l.rows);
    let mut shift = Vec::with_capacity(l.rows);
    for &ws in &q.weight_scale {
        let m = s_in as f64 * ws as f64 / s_out as f64;
        let r = Requant::from_real(m).ok_or_else(|| Error::InvalidArgument {
            op: "quant::quantize",
            detail: format!("{name}: requantisation multiplier {m} out of range"),
        })?;
        mult.push(r.multiplier);
        shift.push(r.shift as u8);
    }
    tensors.push((format!("{name}.weight_q"), Dtype::I8, vec![l.rows, l.k_pad], q.weights));
    tensors.push((format!("{name}.bias_q"), Dtype::I32, vec![l.rows], le(&q.bias, i32::to_le_bytes)));
    tensors.push((format!("{name}.multiplier"), Dtype::I32, vec![l.rows], le(&mult, i32::to_le_bytes)));
    tensors.push((format!("{name}.shift"), Dtype::U8, vec![l.rows], shift));
    tensors.push((format!("{name}.weight_scale"), Dtype::F32, vec![l.rows], le(&q.weight_scale, f32::to_le_bytes)));
    tensors.push((format!("{name}.output_scale"), Dtype::F32, vec![1], s_out.to_le_bytes().to_vec()));
    Ok(())
}

/// Pushes the head's tensors (`fc2`, its int32 sums dequantised to f32 per output).
pub(crate) fn head_tensors(tensors: &mut Vec<Entry>, l: &FLayer, s_in: f32) {
    let q = quantize_layer(l, s_in);
    let dequant: Vec<f32> = q.weight_scale.iter().map(|&ws| s_in * ws).collect();
    tensors.push(("fc2.weight_q".into(), Dtype::I8, vec![l.rows, l.k_pad], q.weights));
    tensors.push(("fc2.bias_q".into(), Dtype::I32, vec![l.rows], le(&q.bias, i32::to_le_bytes)));
    tensors.push(("fc2.dequant".into(), Dtype::F32, vec![l.rows], le(&dequant, f32::to_le_bytes)));
    tensors.push(("fc2.weight_scale".into(), Dtype::F32, vec![l.rows], le(&q.weight_scale, f32::to_le_bytes)));
}

/// The `config` metadata of an int8 file (`"arch"` written only for a non-plain network, so the
/// plain network's files read as they always have).
fn config_text(c: &NetConfig) -> String {
    let list = |v: &[usize]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(",");
    let arch = if c.arch == Arch::Plain { String::new() } else { format!("\"arch\":\"{}\",", c.arch.name()) };
    format!(
        "{{{arch}\"input\":{},\"convs\":[{}],\"pool_after\":[{}],\"fc\":{},\"outputs\":{},\"dropout\":{}}}",
        c.input,
        list(&c.convs),
        list(&c.pool_after),
        c.fc,
        c.outputs,
        c.dropout
    )
}

/// The int8 file: `tensors`, the format tag, the network's `config`, the calibration rule, the
/// rounding, then `meta` (its own `format` and `config` entries ignored).
pub(crate) fn file_bytes(
    tensors: &[Entry],
    config: &NetConfig,
    calibration: &str,
    meta: &[(String, String)],
) -> Vec<u8> {
    let mut metadata = vec![
        ("format".to_string(), FORMAT.to_string()),
        ("config".to_string(), config_text(config)),
        ("calibration".to_string(), calibration.to_string()),
        ("rounding".to_string(), "half away from zero".to_string()),
    ];
    metadata.extend(meta.iter().filter(|(k, _)| !["format", "config"].contains(&k.as_str())).cloned());
    serialize(tensors, &metadata)
}
