//! The one error type of homnet-core. Every public function that can meet bad input returns
//! `Result<T, Error>`; messages name the operation and the offending shapes or values.

use std::fmt;
use std::prelude::v1::*;

/// Everything that can go wrong inside the core. Plain enum (no `thiserror`: the crate is no_std).
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// Shapes that do not fit together.
    Shape {
        /// The operation that found them.
        op: &'static str,
        /// What it needed, as a human-readable shape description.
        expected: String,
        /// What it was given.
        got: String,
    },
    /// A tensor with no elements where the op needs at least one.
    Empty {
        /// The operation.
        op: &'static str,
        /// Which of its inputs was empty.
        what: &'static str,
    },
    /// A NaN or infinite value where only finite values make sense.
    NonFinite {
        /// The operation.
        op: &'static str,
        /// Which of its inputs or outputs.
        what: &'static str,
        /// The first such value's flat index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A parameter outside its valid range (stride 0, dropout p = 1, ...).
    InvalidArgument {
        /// The operation (or the reader, the format, the config).
        op: &'static str,
        /// What is wrong, naming the values.
        detail: String,
    },
    /// A class label outside `0..classes`.
    Label {
        /// The operation.
        op: &'static str,
        /// The label's position.
        index: usize,
        /// The label.
        label: u32,
        /// Number of classes.
        classes: usize,
    },
    /// A `Var` or parameter id that does not belong to this tape / store.
    UnknownVar {
        /// The operation.
        op: &'static str,
        /// The index that was not found.
        index: usize,
    },
    /// Geometry that has no well-defined answer: collinear or coincident corners, a singular or
    /// non-finite matrix, a point mapped to infinity.
    Degenerate {
        /// The operation.
        op: &'static str,
        /// The points or matrix concerned.
        detail: String,
    },
    /// A gradient (or parameter) that turned NaN/Inf, named by the parameter.
    NonFiniteParam {
        /// The operation (the optimiser step).
        op: &'static str,
        /// The parameter's name.
        param: String,
        /// The first such value's flat index.
        index: usize,
        /// The value.
        value: f32,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Shape { op, expected, got } => {
                write!(f, "{op}: shape mismatch: expected {expected}, got {got}")
            }
            Error::Empty { op, what } => write!(f, "{op}: {what} is empty"),
            Error::NonFinite { op, what, index, value } => {
                write!(f, "{op}: {what} holds the non-finite value {value} at flat index {index}")
            }
            Error::InvalidArgument { op, detail } => write!(f, "{op}: invalid argument: {detail}"),
            Error::Label { op, index, label, classes } => {
                write!(f, "{op}: label {label} at index {index} is outside 0..{classes}")
            }
            Error::NonFiniteParam { op, param, index, value } => {
                write!(f, "{op}: parameter '{param}' holds the non-finite value {value} at flat index {index}")
            }
            Error::Degenerate { op, detail } => write!(f, "{op}: degenerate geometry: {detail}"),
            Error::UnknownVar { op, index } => {
                write!(f, "{op}: variable {index} does not belong to this tape or store")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for Error {}

/// The core's result type.
pub type Result<T> = core::result::Result<T, Error>;

/// Formats a shape as `[a, b, c]` for error messages.
pub fn shape_str(shape: &[usize]) -> String {
    format!("{shape:?}")
}

/// Fails with `Error::Shape` unless `got == expected`.
pub fn expect_shape(op: &'static str, got: &[usize], expected: &[usize]) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::Shape { op, expected: shape_str(expected), got: shape_str(got) })
    }
}

/// The index of the first NaN or infinity in `data`, if any. Blocks of 256 are screened with a
/// branch-free test that vectorises (exponent bits all ones), and only a flagged block is
/// searched: a parameter or gradient scan of FC1's 33.5 M floats is a memory pass, not 33.5 M
/// early-exit comparisons.
pub fn first_non_finite(data: &[f32]) -> Option<usize> {
    const EXP: u32 = 0x7f80_0000;
    for (b, block) in data.chunks(256).enumerate() {
        if block.iter().fold(false, |bad, v| bad | (v.to_bits() & EXP == EXP)) {
            return block.iter().position(|v| !v.is_finite()).map(|i| b * 256 + i);
        }
    }
    None
}

/// Fails with `Error::NonFinite` naming the first NaN/Inf in `data`.
pub fn check_finite(op: &'static str, what: &'static str, data: &[f32]) -> Result<()> {
    match first_non_finite(data) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite { op, what, index, value: data[index] }),
    }
}

#[cfg(test)]
mod first_non_finite_tests {
    use super::first_non_finite;
    use std::prelude::v1::*;

    #[test]
    fn finds_the_first_in_any_block() {
        let mut v = vec![1.0f32; 1000];
        assert_eq!(first_non_finite(&v), None);
        v[700] = f32::NEG_INFINITY;
        v[900] = f32::NAN;
        assert_eq!(first_non_finite(&v), Some(700));
        v[3] = f32::NAN;
        assert_eq!(first_non_finite(&v), Some(3));
        assert_eq!(first_non_finite(&[f32::MAX, f32::MIN_POSITIVE, -0.0, f32::MIN]), None);
        assert_eq!(first_non_finite(&[]), None);
    }
}
