//! The two heads' conventions, and the model's input and label normalisation, in one place.
//!
//! - **Input**: patches in [0, 1] (u8 / 255) enter the network as 2 (v - 0.5), in [-1, 1].
//! - **Regression head** (8 outputs): the target is the offsets divided by a target scale
//!   (pixels per output unit), the prediction multiplied by it. The default scale is 1: the
//!   network regresses pixels, as the paper's Caffe Euclidean loss did. This matters for SGD:
//!   with targets divided by rho = 32 the same recipe (lr 0.005) never left the predict-the-mean
//!   plateau in our runs, while pixel targets learn from the first hundred iterations
//!   (docs/training.md has the experiment).
//! - **Classification head** (8 x `bins` logits, coordinate-major: logit c * bins + b is
//!   coordinate c = (du1, dv1, ..., dv4), bin b): bin b is centred at
//!   -rho + b * 2 rho / (bins - 1), so the first and last bins sit on -rho and rho and the middle
//!   one on 0 (21 bins for rho 32: 3.2 px apart). The label of an offset is its nearest bin
//!   centre. Decoding: the most likely bin (the paper), or the expected value under the softmax;
//!   a corner's confidence is the product of its two coordinates' top probabilities.

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// The model's input value for a patch value in [0, 1].
#[inline]
pub fn normalize_input(v: f32) -> f32 {
    2.0 * (v - 0.5)
}

/// A u8 pixel as a patch value in [0, 1].
#[inline]
pub fn u8_to_unit(p: u8) -> f32 {
    p as f32 / 255.0
}

/// The network input of one pair, appended to `out`: \[2\]\[S\]\[S\], channel 0 = patch A, channel 1
/// = patch B, every value (in [0, 1]) through [`normalize_input`]. The one place the input is
/// built: the trainer, evaluation, `estimate`, the demo and the firmware all call it (or
/// [`normalize_input`] per pixel on a board that streams its input).
pub fn push_pair_input(a: &[f32], b: &[f32], out: &mut Vec<f32>) {
    out.extend(a.iter().chain(b).map(|&v| normalize_input(v)));
}

/// [`push_pair_input`] into a caller's buffer of `a.len() + b.len()` values (no allocation).
pub fn pair_input_into(a: &[f32], b: &[f32], out: &mut [f32]) {
    for (o, &v) in out.iter_mut().zip(a.iter().chain(b)) {
        *o = normalize_input(v);
    }
}

/// The regression target for an offset in pixels (`scale`: pixels per output unit).
#[inline]
pub fn regression_target(offset: f32, scale: f32) -> f32 {
    offset / scale
}

/// The offset in pixels for a regression output (`scale`: pixels per output unit).
#[inline]
pub fn regression_offset(output: f32, scale: f32) -> f32 {
    output * scale
}

/// Bin layout of the classification head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bins {
    /// Bins per coordinate.
    pub count: usize,
    /// The bins cover [-rho, rho], centres evenly spaced.
    pub rho: f32,
}

impl Bins {
    /// The paper's: 21 bins over [-rho, rho].
    pub fn paper(rho: f32) -> Bins {
        Bins { count: 21, rho }
    }

    fn check(&self) -> Result<()> {
        if self.count < 2 || !(self.rho > 0.0 && self.rho.is_finite()) {
            return Err(Error::InvalidArgument {
                op: "Bins",
                detail: format!("need >= 2 bins and rho > 0, got {} and {}", self.count, self.rho),
            });
        }
        Ok(())
    }

    /// Spacing of bin centres, pixels.
    pub fn step(&self) -> f32 {
        2.0 * self.rho / (self.count - 1) as f32
    }

    /// Centre of bin b, pixels.
    pub fn centre(&self, b: usize) -> f32 {
        -self.rho + b as f32 * self.step()
    }

    /// The nearest bin to an offset (clamped to the range). Fails on NaN.
    pub fn label(&self, offset: f32) -> Result<u32> {
        self.check()?;
        if !offset.is_finite() {
            return Err(Error::NonFinite { op: "Bins::label", what: "offset", index: 0, value: offset });
        }
        let b = libm::roundf((offset + self.rho) / self.step());
        Ok(b.clamp(0.0, (self.count - 1) as f32) as u32)
    }
}

/// One sample's decoded classification output.
#[derive(Debug, Clone, PartialEq)]
pub struct Decoded {
    /// The most likely bin's centre per coordinate (the paper's decoding), pixels.
    pub argmax: [f32; 8],
    /// The expected offset under the softmax per coordinate, pixels.
    pub expected: [f32; 8],
    /// Per corner: product of its two coordinates' top probabilities.
    pub corner_confidence: [f32; 4],
    /// The softmax of every coordinate, 8 x bins (coordinate-major): corner k's joint
    /// distribution over (du, dv) bins is the outer product of rows 2k and 2k + 1.
    pub probabilities: Vec<f32>,
}

/// Decodes one sample's 8 x `bins.count` logits.
pub fn decode_classification(logits: &[f32], bins: Bins) -> Result<Decoded> {
    bins.check()?;
    let k = bins.count;
    if logits.len() != 8 * k {
        return Err(Error::Shape {
            op: "decode_classification",
            expected: format!("{} logits (8 x {k})", 8 * k),
            got: format!("{}", logits.len()),
        });
    }
    crate::error::check_finite("decode_classification", "logits", logits)?;
    let mut out =
        Decoded { argmax: [0.0; 8], expected: [0.0; 8], corner_confidence: [1.0; 4], probabilities: vec![0.0; 8 * k] };
    for c in 0..8 {
        let z = &logits[c * k..(c + 1) * k];
        let mx = z.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        let e: f64 = z.iter().map(|&v| libm::exp((v - mx) as f64)).sum();
        let (mut best, mut best_p, mut mean) = (0usize, 0.0f64, 0.0f64);
        for (b, &v) in z.iter().enumerate() {
            let p = libm::exp((v - mx) as f64) / e;
            out.probabilities[c * k + b] = p as f32;
            mean += p * bins.centre(b) as f64;
            if p > best_p {
                best_p = p;
                best = b;
            }
        }
        out.argmax[c] = bins.centre(best);
        out.expected[c] = mean as f32;
        out.corner_confidence[c / 2] *= best_p as f32;
    }
    Ok(out)
}
