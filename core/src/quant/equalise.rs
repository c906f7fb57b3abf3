//! Channel equalisation of a mobile network before quantisation: an outlier channel of a layer
//! output, one whose values run far above its tensor's other channels, is scaled down by a power
//! of two, and what reads it scaled up by the same power, so that one per-tensor activation scale
//! fits every channel.
//!
//! Why: the int8 engine has one scale per activation tensor (module docs of `quant`). One channel
//! ten times larger than the rest sets that scale and leaves the others a few codes (the board
//! network's longer stage 1: channel 217 of layer 8's output, 16 times its tensor's 0.9-quantile
//! channel maximum; docs/checks/board-equalise-dev-2026-12-22.txt).
//!
//! The rewrite. ReLU commutes with a positive scale, so dividing a layer's pointwise (or stem)
//! row `c` and its bias by `s` divides that output channel by `s`. What reads channel `c`: the
//! next layer's depthwise taps for `c` (multiplied by `s`: their output is unchanged), FC1's
//! columns of `c` after the last layer, and a residual add. Because a
//! residual layer adds its input to its output, the layers a residual chain joins (a layer and
//! the residual layers after it) share one factor per channel: each of their rows `c` is
//! divided, and the depthwise taps of `c` of every layer reading a chain tensor multiplied. The
//! chain FC1 reads is left as it is: FC1's weights are quantised per output row across all its
//! columns, so some columns scaled up would coarsen the rest (and on the trained board stages the
//! last layer's "outliers" are the few live channels of a mostly silent tensor). With
//! powers of two every product and sum is scaled exactly, so the equalised network's f32 pass
//! gives the same output bits as the original's (tested), barring underflow to subnormals.
//!
//! The rule: per output tensor, its limit is [`OUTLIER_FACTOR`] times the 0.9 quantile of its
//! channels' maxima over the calibration inputs; a channel's factor is the smallest power of two
//! bringing it under the limit of every tensor of its chain (1 for the channels already under),
//! for every chain but FC1's.

use crate::error::{Error, Result};
use crate::infer::mobile::{forward_traced, MobileF32Model, MobilePlan};
use crate::infer::Kernels;
use std::prelude::v1::*;

/// A channel whose maximum exceeds this many times its tensor's 0.9-quantile channel maximum is
/// scaled down.
pub const OUTLIER_FACTOR: f32 = 2.0;

/// The largest factor applied (2^12): beyond it a channel's values would be better clipped.
pub const MAX_FACTOR: f32 = 4096.0;

/// Per layer output (`out1` ... `outN`), each channel's largest value over `inputs` (each
/// \[2\]\[P\]\[P\] normalised), from the f32 engine's traced pass.
pub fn channel_maxima(model: &MobileF32Model, inputs: &[Vec<f32>]) -> Result<Vec<Vec<f32>>> {
    if inputs.is_empty() {
        return Err(Error::Empty { op: "quant::equalise::channel_maxima", what: "calibration inputs" });
    }
    let plan = MobilePlan::new(&model.config)?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut out = vec![0.0; model.config.outputs];
    let mut mx: Vec<Vec<f32>> = model.layers.iter().map(|l| vec![0.0; l.shape.cout]).collect();
    for x in inputs {
        forward_traced(model, &plan, x, &mut arena, &mut out, Kernels::Fast, &mut |name, shape, v| {
            let Some(k) = name.strip_prefix("out").and_then(|k| k.parse::<usize>().ok()) else { return };
            let c = shape[2];
            if let Some(m) = mx.get_mut(k.wrapping_sub(1)).filter(|m| m.len() == c) {
                for px in v.chunks_exact(c) {
                    m.iter_mut().zip(px).for_each(|(a, b)| *a = a.max(*b));
                }
            }
        })?;
    }
    Ok(mx)
}

/// One channel scaled down: the layers of its chain (1-based, first to last) and the factor.
#[derive(Debug, Clone, PartialEq)]
pub struct Scaled {
    /// The chain's first layer.
    pub first: usize,
    /// The chain's last layer.
    pub last: usize,
    /// The channel.
    pub channel: usize,
    /// Its largest value before (over the chain's tensors, each relative to the largest allowed).
    pub ratio: f32,
    /// The power of two it was divided by.
    pub factor: f32,
}

/// The chains of layers sharing a per-channel factor: each non-residual layer starts one, and
/// the residual layers after it join it. 0-based (first, last) layer indices.
pub fn chains(model: &MobileF32Model) -> Vec<(usize, usize)> {
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (i, l) in model.layers.iter().enumerate() {
        match out.last_mut() {
            Some(last) if l.shape.residual => last.1 = i,
            _ => out.push((i, i)),
        }
    }
    out
}

/// The 0.9 quantile of `v` (the value at rank (len - 1) * 9 / 10 of the sorted values; 0 for an
/// empty `v`).
pub fn quantile90(v: &[f32]) -> f32 {
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s.get(s.len().saturating_sub(1) * 9 / 10).copied().unwrap_or(0.0)
}

/// `model` with its outlier channels scaled down ([module docs](self)), from `maxima`
/// ([`channel_maxima`] of the same model), and the channels it scaled.
pub fn equalise(model: &MobileF32Model, maxima: &[Vec<f32>]) -> Result<(MobileF32Model, Vec<Scaled>)> {
    let bad = |detail: String| Error::InvalidArgument { op: "quant::equalise", detail };
    if maxima.len() != model.layers.len() || maxima.iter().zip(&model.layers).any(|(m, l)| m.len() != l.shape.cout) {
        return Err(bad("channel maxima do not match the network's layers".into()));
    }
    if maxima.iter().flatten().any(|m| !m.is_finite() || *m < 0.0) {
        return Err(bad("channel maxima must be finite and not negative".into()));
    }
    let limits: Vec<f32> = maxima.iter().map(|m| OUTLIER_FACTOR * quantile90(m)).collect();
    let mut m = model.clone();
    let mut scaled = Vec::new();
    let n = m.layers.len();
    for (first, last) in chains(model) {
        if last + 1 == n {
            // FC1 reads the last chain: its weights are quantised per output row across all
            // columns, so columns scaled up would coarsen the others; and there, outliers are
            // often the few live channels of a mostly silent tensor.
            continue;
        }
        let channels = model.layers[first].shape.cout;
        for c in 0..channels {
            let ratio =
                (first..=last).filter(|&t| limits[t] > 0.0).map(|t| maxima[t][c] / limits[t]).fold(0.0f32, f32::max);
            if ratio <= 1.0 {
                continue;
            }
            let mut factor = 1.0f32;
            while factor < ratio && factor < MAX_FACTOR {
                factor *= 2.0;
            }
            // Rows of the chain's layers: divided.
            for l in &mut m.layers[first..=last] {
                let kp = l.conv.k_pad;
                l.conv.weights[c * kp..(c + 1) * kp].iter_mut().for_each(|w| *w /= factor);
                l.conv.bias[c] /= factor;
            }
            // Readers of the chain's tensors: the depthwise taps of the chain's residual layers
            // and of the layer after it.
            for l in &mut m.layers[first + 1..last + 2] {
                let (w, _) =
                    l.depthwise.as_mut().ok_or_else(|| bad("a layer after the stem has no depthwise conv".into()))?;
                let cin = l.shape.cin;
                (0..9).for_each(|tap| w[tap * cin + c] *= factor);
            }
            scaled.push(Scaled { first: first + 1, last: last + 1, channel: c, ratio, factor });
        }
    }
    Ok((m, scaled))
}
