//! A cascade of regression stages on the forward engine (no_std; nothing allocated in the
//! pass): stage 1 estimates the homography from A to B; each later stage runs on A warped by
//! the estimate so far (bilinear, 0 outside A, as `geometry::warp`) beside B, and its residual's
//! A'-to-B homography is composed after the estimate. The same computation as homnet-train's
//! `cascade` module (which runs the training graph or this engine per stage); the tests hold
//! the two equal.
//!
//! Every stage must have the plan's network and precision. Offsets follow the label
//! convention of every pair (`d_i = H_ba(c_i) - c_i`), in pixels of the network input. The
//! steps between stages are `geometry::refine`'s, the same the host's cascades and the
//! firmware's take. The plain presets run on a [`Plan`] ([`forward`]), the mobile preset's int8
//! stages on a [`MobilePlan`] ([`forward_mobile`]).

use super::f32::{self as ef32, F32Layers, F32Model};
use super::int8::{self as ei8, Int8Model};
use super::mobile::MobilePlan;
use super::mobile_int8::{self as mi8, MobileInt8Model};
use super::{Kernels, Plan, Precision};
use crate::error::{Error, Result};
use crate::geometry::{refine, Homography};
use crate::model::heads::{normalize_input, regression_offset, u8_to_unit};
use crate::model::NetConfig;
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
    /// A mobile-preset int8 model (`infer::mobile_int8`), run by [`forward_mobile`].
    MobileInt8(&'m MobileInt8Model<'a>),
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

    fn config(&self) -> &NetConfig {
        match self.net {
            StageNet::F32(m) => &m.config,
            StageNet::F32Layers(m) => &m.config,
            StageNet::Int8(m) => &m.config,
            StageNet::MobileInt8(m) => &m.config,
        }
    }

    fn precision(&self) -> Precision {
        match self.net {
            StageNet::F32(_) | StageNet::F32Layers(_) => Precision::F32,
            StageNet::Int8(_) | StageNet::MobileInt8(_) => Precision::Int8,
        }
    }
}

/// f32 values of scratch a cascade pass needs beside the plan's arena, for input side `side`:
/// the network input (each stage's A, warped, goes straight into its first plane; B's plane is
/// made once), the head's 8 outputs and, for a [`Pair::Gray`], A as values in [0, 1].
pub fn scratch_floats(side: usize) -> usize {
    3 * side * side + 8
}

/// The two input-sized patches (side x side) a cascade pass reads.
#[derive(Debug, Clone, Copy)]
pub enum Pair<'i> {
    /// Values in [0, 1], rows packed (`side * side` each).
    Unit {
        /// Patch A.
        a: &'i [f32],
        /// Patch B.
        b: &'i [f32],
    },
    /// 8-bit grey pixels (each [`u8_to_unit`]), rows `stride` bytes apart: read where they are,
    /// so the caller keeps no f32 copy of either image (A becomes values once, in the scratch).
    Gray {
        /// Patch A.
        a: &'i [u8],
        /// Patch B.
        b: &'i [u8],
        /// Bytes from one row to the next (at least `side`).
        stride: usize,
    },
}

impl Pair<'_> {
    /// Checks the patches' lengths for input side `side`, naming what is wrong (allocates
    /// only for the error).
    fn check(&self, side: usize) -> Result<()> {
        let pp = side * side;
        let (a, b, need) = match *self {
            Pair::Unit { a, b } if a.len() == pp && b.len() == pp => return Ok(()),
            Pair::Unit { a, b } => (a.len(), b.len(), format!("{pp} values each")),
            Pair::Gray { stride, .. } if stride < side => {
                return Err(Error::InvalidArgument {
                    op: "cascade",
                    detail: format!("row stride {stride} is below the input side {side}"),
                });
            }
            Pair::Gray { a, b, stride } => {
                let span = side.checked_sub(1).map_or(0, |r| r * stride + side);
                if a.len() >= span && b.len() >= span {
                    return Ok(());
                }
                (a.len(), b.len(), format!("at least {span} bytes each (stride {stride})"))
            }
        };
        Err(Error::Shape { op: "cascade", expected: format!("A and B of {need}"), got: format!("{a} and {b}") })
    }
}

/// Checks that every stage runs on `plan`, naming the first one that does not.
pub fn check_stages(stages: &[Stage], plan: &Plan) -> Result<()> {
    check_against(stages, plan.precision, &plan.config)
}

fn check_against(stages: &[Stage], precision: Precision, config: &NetConfig) -> Result<()> {
    if stages.is_empty() {
        return Err(Error::Empty { op: "cascade", what: "the list of stages" });
    }
    for (k, s) in stages.iter().enumerate() {
        if s.precision() != precision || s.config() != config {
            return Err(Error::InvalidArgument {
                op: "cascade",
                detail: format!(
                    "stage {} is {:?} {:?}, the plan is {:?} {:?}",
                    k + 1,
                    s.precision(),
                    s.config(),
                    precision,
                    config
                ),
            });
        }
    }
    Ok(())
}

/// The cascade's A-to-B estimate for one pair of input-sized patches; returns the offsets
/// (label convention, input pixels, each clamped to stage 1's rho) and the homography.
/// `scratch` holds at least [`scratch_floats`] values; `arena` is the plan's.
pub fn forward(
    stages: &[Stage],
    plan: &Plan,
    pair: Pair<'_>,
    scratch: &mut [f32],
    arena: &mut [u8],
    kernels: Kernels,
) -> Result<([f32; 8], Homography)> {
    check_stages(stages, plan)?;
    run(stages, plan.config.input, pair, scratch, &mut |s, input, out| match s.net {
        StageNet::F32(m) => ef32::forward(m, plan, input, arena, out, None, kernels),
        StageNet::F32Layers(m) => ef32::forward_layers(m, plan, input, arena, out, kernels),
        StageNet::Int8(m) => ei8::forward(m, plan, input, arena, out, kernels),
        StageNet::MobileInt8(_) => Err(Error::InvalidArgument {
            op: "cascade",
            detail: "a mobile stage runs on a mobile plan (cascade::forward_mobile)".into(),
        }),
    })
}

/// [`forward`] for stages of the mobile preset in int8 ([`StageNet::MobileInt8`]) on their
/// [`MobilePlan`]: the same steps between stages, the same arguments.
pub fn forward_mobile(
    stages: &[Stage],
    plan: &MobilePlan,
    pair: Pair<'_>,
    scratch: &mut [f32],
    arena: &mut [u8],
    kernels: Kernels,
) -> Result<([f32; 8], Homography)> {
    check_against(stages, plan.precision, &plan.config)?;
    run(stages, plan.config.input, pair, scratch, &mut |s, input, out| match s.net {
        StageNet::MobileInt8(m) => mi8::forward(m, plan, input, arena, out, kernels),
        _ => Err(Error::InvalidArgument {
            op: "cascade",
            detail: "a stage of a plain preset runs on its own plan (cascade::forward)".into(),
        }),
    })
}

/// The network of one stage: its normalised input \[2\]\[side\]\[side\] to its head's 8 outputs.
type RunStage<'f> = dyn FnMut(&Stage, &[f32], &mut [f32]) -> Result<()> + 'f;

/// The stages in order on one pair (checked against the plan by the caller), the steps between
/// them `geometry::refine`'s.
fn run(
    stages: &[Stage],
    side: usize,
    pair: Pair<'_>,
    scratch: &mut [f32],
    net: &mut RunStage<'_>,
) -> Result<([f32; 8], Homography)> {
    let pp = side * side;
    pair.check(side)?;
    if scratch.len() < scratch_floats(side) {
        return Err(Error::Shape {
            op: "cascade",
            expected: format!("{} values of scratch", scratch_floats(side)),
            got: format!("{}", scratch.len()),
        });
    }
    let (input, rest) = scratch.split_at_mut(2 * pp);
    let (out, rest) = rest.split_at_mut(8);
    // B's plane of the input once (no stage changes it); A as values, where stages warp it from.
    let plane_b = &mut input[pp..];
    let a: &[f32] = match pair {
        Pair::Unit { a, b } => {
            for (o, &v) in plane_b.iter_mut().zip(b) {
                *o = normalize_input(v);
            }
            a
        }
        Pair::Gray { a, b, stride } => {
            let unit_a = &mut rest[..pp];
            for y in 0..side {
                for x in 0..side {
                    unit_a[y * side + x] = u8_to_unit(a[y * stride + x]);
                    plane_b[y * side + x] = normalize_input(u8_to_unit(b[y * stride + x]));
                }
            }
            unit_a
        }
    };
    let mut estimate: Option<Homography> = None;
    let mut offsets = [0.0f32; 8];
    for s in stages {
        let plane_a = &mut input[..pp];
        refine::stage_a(a, side, estimate.as_ref(), plane_a)?;
        for v in plane_a.iter_mut() {
            *v = normalize_input(*v);
        }
        net(s, input, out)?;
        offsets = core::array::from_fn(|k| regression_offset(out[k], s.target_scale).clamp(-s.rho, s.rho));
        estimate = Some(refine::refined(estimate.as_ref(), &offsets, side)?);
    }
    let h = estimate.ok_or(Error::Empty { op: "cascade", what: "the list of stages" })?;
    if stages.len() > 1 {
        offsets = refine::estimate_offsets(&h, side, stages[0].rho as f64)?;
    }
    Ok((offsets, h))
}
