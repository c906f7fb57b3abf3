//! What the engines show an auditor: every layer's output as it leaves the layer, through a
//! callback ([`super::f32::forward_traced`], [`super::int8::forward_traced`]). The engines'
//! layer is the fused block the arena holds: conv, folded BatchNorm, ReLU and, where the
//! network pools, the 2x2 max pool; then FC1 (with its ReLU) and FC2 (the head's outputs).
//! Values are borrowed from the arena for the duration of the call; nothing is copied unless
//! the callback copies it.

use std::prelude::v1::*;

/// Where in the network a traced tensor was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Point {
    /// The network input as the engine holds it: \[P\]\[P\]\[2\] (A, B per pixel).
    Input,
    /// Conv block `i` (0-based) after BatchNorm, ReLU and its pool, if any: \[side\]\[side\]\[cout\].
    Conv(usize),
    /// FC1 after its ReLU: \[1\]\[1\]\[fc\].
    Fc1,
    /// The head's outputs: \[1\]\[1\]\[outputs\] (f32 in both engines).
    Fc2,
}

impl Point {
    /// `input`, `conv1` ... `convN`, `fc1`, `fc2`: the names of the weights they follow.
    pub fn name(self) -> String {
        match self {
            Point::Input => "input".into(),
            Point::Conv(i) => format!("conv{}", i + 1),
            Point::Fc1 => "fc1".into(),
            Point::Fc2 => "fc2".into(),
        }
    }
}

/// The values at a [`Point`].
#[derive(Debug, Clone, Copy)]
pub enum Values<'a> {
    /// f32 values.
    F32(&'a [f32]),
    /// Integer codes; the real value of a code q is `q * scale`.
    Int8 {
        /// The codes.
        codes: &'a [i8],
        /// The real value of one code (NaN when the file has no output scale).
        scale: f32,
    },
}

/// One traced tensor: NHWC with `shape` = [height, width, channels].
#[derive(Debug, Clone, Copy)]
pub struct Tap<'a> {
    /// Where it was taken.
    pub point: Point,
    /// [height, width, channels].
    pub shape: [usize; 3],
    /// The values, borrowed for the callback's duration.
    pub values: Values<'a>,
}
