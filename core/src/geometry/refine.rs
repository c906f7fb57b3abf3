//! The geometry between a cascade's stages, once for every caller (the host's cascades, the
//! training pairs of a later stage, the firmware): stage 1 sees A as it is; each later stage sees
//! A warped into B's frame by the estimate so far, A'(x) = A(H_ba(x)) (0 where A has no content);
//! the stage's offsets, read as an A'-to-B homography, are composed after the estimate; the
//! cascade's answer is the estimate read back as offsets at the patch's corners.
//!
//! Allocates nothing, so a board runs the same steps in a fixed memory budget and its results
//! equal the host's bit for bit.

use super::warp::warp_inverse_f32;
use super::{a_to_b_from_offsets, offsets_from_b_to_a, patch_corners, Homography};
use crate::error::{Error, Result};

/// A stage's A: `a` (side x side, values as given) copied into `out` for stage 1 (`estimate`
/// None), else A warped into B's frame by the A-to-B `estimate`.
pub fn stage_a(a: &[f32], side: usize, estimate: Option<&Homography>, out: &mut [f32]) -> Result<()> {
    if a.len() != side * side || out.len() != side * side {
        return Err(Error::InvalidArgument {
            op: "refine::stage_a",
            detail: alloc::format!("A of {} and output of {} values for side {side}", a.len(), out.len()),
        });
    }
    match estimate {
        None => {
            out.copy_from_slice(a);
            Ok(())
        }
        Some(h) => warp_inverse_f32(a, side, side, &h.inverse()?, out, side, side),
    }
}

/// The estimate after a stage: its offsets (pixels of the side x side input, label convention)
/// as an A'-to-B homography, composed after `estimate` (None for stage 1) and normalised to
/// h33 = 1.
pub fn refined(estimate: Option<&Homography>, offsets: &[f32; 8], side: usize) -> Result<Homography> {
    let corners = patch_corners(0.0, 0.0, side as f64);
    let step = a_to_b_from_offsets(&corners, &offsets.map(|v| v as f64))?;
    match estimate {
        None => Ok(step),
        Some(prev) => step.then_after(prev).normalized_h33(),
    }
}

/// The cascade's answer: the A-to-B `estimate` as offsets at the side x side patch's corners,
/// clamped to [-rho, rho] (a non-finite offset, from an estimate that folds the square, is 0).
pub fn estimate_offsets(estimate: &Homography, side: usize, rho: f64) -> Result<[f32; 8]> {
    let corners = patch_corners(0.0, 0.0, side as f64);
    let d = offsets_from_b_to_a(&estimate.inverse()?, &corners)?;
    Ok(d.map(|v| if v.is_finite() { v.clamp(-rho, rho) as f32 } else { 0.0 }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_stage_reads_back_its_own_offsets_and_a_second_composes() {
        let d = [3.0f32, -2.0, 1.5, 4.0, -2.5, 0.5, 1.0, -1.0];
        let h = refined(None, &d, 128).unwrap();
        let back = estimate_offsets(&h, 128, 32.0).unwrap();
        for (x, y) in back.iter().zip(&d) {
            assert!((x - y).abs() < 1e-4, "{back:?} vs {d:?}");
        }
        // A second stage that sees nothing left (zero offsets) changes nothing.
        let h2 = refined(Some(&h), &[0.0; 8], 128).unwrap();
        let again = estimate_offsets(&h2, 128, 32.0).unwrap();
        for (x, y) in again.iter().zip(&back) {
            assert!((x - y).abs() < 1e-5);
        }
        // Clamped to rho.
        assert!(estimate_offsets(&h, 128, 1.0).unwrap().iter().all(|v| v.abs() <= 1.0));
    }

    #[test]
    fn stage_1_sees_a_and_later_stages_a_moved_by_the_estimate() {
        let side = 16;
        let a: alloc::vec::Vec<f32> = (0..side * side).map(|i| (i % side) as f32).collect();
        let mut out = alloc::vec![0.0; side * side];
        stage_a(&a, side, None, &mut out).unwrap();
        assert_eq!(out, a);
        // A's pixel (x + 2, y) is B's (x, y): the estimate moves A by -2 in x, so A' at x is A at x + 2.
        let h = Homography([1.0, 0.0, -2.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        stage_a(&a, side, Some(&h), &mut out).unwrap();
        assert_eq!(out[5 * side + 3], a[5 * side + 5]);
        assert!(stage_a(&a, side, None, &mut out[1..]).is_err());
    }
}
