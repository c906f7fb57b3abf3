//! Mean Average Corner Error: the mean over the 4 corners of the L2 distance between the true
//! and the estimated corner positions (equivalently, between true and estimated offsets).

use super::Offsets;
use crate::error::{Error, Result};
use std::prelude::v1::*;

/// Per-corner L2 distances between two offset vectors.
pub fn corner_errors(truth: &Offsets, estimate: &Offsets) -> Result<[f64; 4]> {
    if truth.iter().chain(estimate).any(|v| !v.is_finite()) {
        return Err(Error::Degenerate {
            op: "corner_errors",
            detail: format!("non-finite offsets: truth {truth:?}, estimate {estimate:?}"),
        });
    }
    let mut e = [0.0; 4];
    for (i, v) in e.iter_mut().enumerate() {
        *v = libm::hypot(truth[2 * i] - estimate[2 * i], truth[2 * i + 1] - estimate[2 * i + 1]);
    }
    Ok(e)
}

/// The mean of `corner_errors`.
pub fn mean_corner_error(truth: &Offsets, estimate: &Offsets) -> Result<f64> {
    Ok(corner_errors(truth, estimate)?.iter().sum::<f64>() / 4.0)
}
