//! A cascade of regression stages on the forward engine (no_std; nothing allocated in the
//! pass): stage 1 estimates the homography from A to B; each later stage runs on A warped by
//! the estimate so far (bilinear, 0 outside A, as `geometry::warp`) beside B, and its residual's
//! A'-to-B homography is composed after the estimate. The same computation as homnet-train's
//! `cascade` module (which runs the training graph or this engine per stage); the tests hold
//! the two equal.
//!
//! Every stage must have the plan's network and precision. Offsets follow the label
//! convention of every pair (`d_i = H_ba(c_i) - c_i`), in pixels of the network input.

use super::f32::{self as ef32, F32Layers, F32Model};
use super::int8::{self as ei8, Int8Model};
use super::{Kernels, Plan, Precision};
use crate::error::{Error, Result};
use crate::geometry::{a_to_b_from_offsets, offsets_from_b_to_a, patch_corners, warp::warp_inverse_f32, Homography};
use crate::model::heads::{pair_input_into, regression_offset};
use std::prelude::v1::*;

/// One stage's network.
#[derive(Debug, Clone, Copy)]
pub enum StageNet<'m, 'a> {
    /// An f32 engine model.
    F32(&'m F32Model),
    /// An f32 network over borrowed layers (read into caller memory).
    F32Layers(&'m F32Layers<'a>),
    /// An int8 engine model.
    Int8(&'m Int8Model<'a>),
}

/// One regression stage: its network and how its outputs become offsets.
#[derive(Debug, Clone, Copy)]
pub struct Stage<'m, 'a> {
    /// The stage's network.
    pub net: StageNet<'m, 'a>,
    /// Pixels per output unit (metadata `target_scale`).
    pub target_scale: f32,
    /// Offsets are clamped to [-rho, rho] (metadata `rho`, the trained range).
    pub rho: f32,
}

impl<'m, 'a> Stage<'m, 'a> {
    /// A stage from its network and its file's metadata (`head` must be `regression`; `rho`
    /// and `target_scale` positive numbers; files without `target_scale` predict offset / rho).
    pub fn from_metadata(net: StageNet<'m, 'a>, meta: &dyn Fn(&str) -> Option<&'a str>) -> Result<Stage<'m, 'a>> {
        let bad = |detail: String| Error::InvalidArgument { op: "cascade stage", detail };
        if meta("head") != Some("regression") {
            return Err(bad(format!("metadata 'head' is {:?}; a cascade stage is a regression head", meta("head"))));
        }
        let number = |key: &str| -> Result<Option<f32>> {
            match meta(key) {
                None => Ok(None),
                Some(v) => match v.trim().parse::<f32>() {
                    Ok(x) if x > 0.0 && x.is_finite() => Ok(Some(x)),
                    _ => Err(bad(format!("metadata '{key}' is '{v}'"))),
                },
            }
        };
        let rho = number("rho")?.ok_or_else(|| bad("metadata 'rho' is missing".into()))?;
        let target_scale = number("target_scale")?.unwrap_or(rho);
        Ok(Stage { net, target_scale, rho })
    }

    fn config(&self) -> &crate::model::NetConfig {
        match self.net {
            StageNet::F32(m) => &m.config,
            StageNet::F32Layers(m) => &m.config,
            StageNet::Int8(m) => &m.config,
        }
    }

    fn precision(&self) -> Precision {
        match self.net {
            StageNet::F32(_) | StageNet::F32Layers(_) => Precision::F32,
            StageNet::Int8(_) => Precision::Int8,
        }
    }
}

/// f32 values of scratch a cascade pass needs beside the plan's arena, for input side `side`:
/// the warped A, the network input and the head's 8 outputs.
pub fn scratch_floats(side: usize) -> usize {
    3 * side * side + 8
}

/// Checks that every stage runs on `plan`, naming the first one that does not.
pub fn check_stages(stages: &[Stage], plan: &Plan) -> Result<()> {
    if stages.is_empty() {
        return Err(Error::Empty { op: "cascade", what: "the list of stages" });
    }
    for (k, s) in stages.iter().enumerate() {
        if s.precision() != plan.precision || *s.config() != plan.config {
            return Err(Error::InvalidArgument {
                op: "cascade",
                detail: format!(
                    "stage {} is {:?} {:?}, the plan is {:?} {:?}",
                    k + 1,
                    s.precision(),
                    s.config(),
                    plan.precision,
                    plan.config
                ),
            });
        }
    }
    Ok(())
}

/// The cascade's A-to-B estimate for one pair: `a` and `b` are the input-sized patches with
/// values in [0, 1] (\[side\]\[side\] each); returns the offsets (label convention, input pixels,
/// each clamped to stage 1's rho) and the homography. `scratch` holds at least
/// [`scratch_floats`] values; `arena` is the plan's.
pub fn forward(
    stages: &[Stage],
    plan: &Plan,
    a: &[f32],
    b: &[f32],
    scratch: &mut [f32],
    arena: &mut [u8],
    kernels: Kernels,
) -> Result<([f32; 8], Homography)> {
    check_stages(stages, plan)?;
    let side = plan.config.input;
    let pp = side * side;
    if a.len() != pp || b.len() != pp || scratch.len() < scratch_floats(side) {
        return Err(Error::Shape {
            op: "cascade",
            expected: format!("A and B of {pp} values and {} of scratch", scratch_floats(side)),
            got: format!("{}, {} and {}", a.len(), b.len(), scratch.len()),
        });
    }
    let (warped, rest) = scratch.split_at_mut(pp);
    let (input, rest) = rest.split_at_mut(2 * pp);
    let out = &mut rest[..8];
    let corners = patch_corners(0.0, 0.0, side as f64);
    let mut estimate: Option<Homography> = None;
    let mut offsets = [0.0f32; 8];
    for s in stages {
        let src: &[f32] = match &estimate {
            None => a,
            Some(h) => {
                warp_inverse_f32(a, side, side, &h.inverse()?, warped, side, side)?;
                warped
            }
        };
        pair_input_into(src, b, input);
        match s.net {
            StageNet::F32(m) => ef32::forward(m, plan, input, arena, out, None, kernels)?,
            StageNet::F32Layers(m) => ef32::forward_layers(m, plan, input, arena, out, kernels)?,
            StageNet::Int8(m) => ei8::forward(m, plan, input, arena, out, kernels)?,
        }
        let d: [f64; 8] =
            core::array::from_fn(|k| regression_offset(out[k], s.target_scale).clamp(-s.rho, s.rho) as f64);
        let step = a_to_b_from_offsets(&corners, &d)?;
        estimate = Some(match estimate {
            None => step,
            Some(prev) => step.then_after(&prev).normalized_h33()?,
        });
        offsets = d.map(|v| v as f32);
    }
    let h = estimate.expect("at least one stage ran");
    if stages.len() > 1 {
        let rho = stages[0].rho as f64;
        let d = offsets_from_b_to_a(&h.inverse()?, &corners)?;
        offsets = d.map(|v| if v.is_finite() { v.clamp(-rho, rho) as f32 } else { 0.0 });
    }
    Ok((offsets, h))
}
