//! Warping A by an estimate and composing a residual onto it: the two steps every refinement
//! (a cascade stage, an extra pass, a later stage's training pair) takes.

use crate::error::Result;
use homnet_core::geometry::warp::warp_inverse_f32;
use homnet_core::geometry::Homography;

/// The input of one refinement step: A warped into B's frame by the current A-to-B estimate
/// `h` of the network's input, A'(x) = A(H_ba(x)) (values as given; 0 outside A).
pub fn warp_a_by_estimate(a: &[f32], side: usize, h: &Homography, out: &mut [f32]) -> Result<()> {
    Ok(warp_inverse_f32(a, side, side, &h.inverse()?, out, side, side)?)
}

/// The estimate after one refinement step: the residual A' -> B composed after `h`.
pub fn compose_refinement(residual: &Homography, h: &Homography) -> Result<Homography> {
    Ok(residual.then_after(h).normalized_h33()?)
}
