//! Training pairs for a later stage of a cascade: what stage k > 1 sees at test time.
//!
//! At test time a stage k > 1 gets patch A warped by the earlier stages' estimate Ĥ (A to B;
//! black where A has no content) and patch B, and answers with the residual offsets r of the
//! pair (A', B), in the label convention of every pair (`r_i = H_{B->A'}(c_i) - c_i`). The final
//! estimate is the residual's A'-to-B homography composed after Ĥ
//! (`estimate::compose_refinement`).
//!
//! Here that is reproduced by **sampling the earlier stages' measured error**: the cascade of
//! earlier stages is run once, at the start of a run, on pairs of the training distribution
//! ([`crate::data::stage_errors::measure_residuals`]); each training pair then draws one of those measured
//! error vectors `e` (all 8 values of one pair together, so their correlations stay), forms the
//! estimate `d̂ = d + e` of its true offsets `d`, warps A by `Ĥ = a_to_b(d̂)` and takes as label
//! `r_i = Ĥ(c_i + d_i) - c_i`, with `d̂` clamped to [-rho, rho] as stage outputs are (the content at A-pixel `c_i + d_i` appears at B-pixel `c_i`,
//! and Ĥ carries it to A'-pixel `Ĥ(c_i + d_i)`). With `e = 0`, `r = 0`. The error is drawn
//! independently of the image content: an approximation (an earlier stage errs more on some
//! textures than on others), stated in docs/training.md.

use crate::error::{Error, Result};
use homnet_core::geometry::{a_to_b_from_offsets, patch_corners, Homography};
use homnet_core::Rng;

/// The earlier stages' errors measured on training pairs, at the network's input scale.
#[derive(Debug, Clone, PartialEq)]
pub struct Residuals {
    /// One row per measured pair: estimate minus truth, (du1, dv1, ..., du4, dv4).
    pub rows: Vec<[f32; 8]>,
    /// What the rows came from (the stage files and their checksums), for the run's config.
    pub source: String,
}

impl Residuals {
    /// Residual rows (estimate minus truth) measured after `source`; an error if there are none or one is not finite.
    pub fn new(rows: Vec<[f32; 8]>, source: String) -> Result<Residuals> {
        if rows.is_empty() {
            return Err(Error::Config("no measured residuals for the later stage's pairs".into()));
        }
        if let Some((i, r)) = rows.iter().enumerate().find(|(_, r)| r.iter().any(|v| !v.is_finite())) {
            return Err(Error::Config(format!("measured residual {i} is not finite: {r:?}")));
        }
        Ok(Residuals { rows, source })
    }

    /// Root mean square of the measured errors, per coordinate (pixels).
    pub fn rms(&self) -> f64 {
        let sum: f64 = self.rows.iter().flat_map(|r| r.iter()).map(|&v| (v as f64) * (v as f64)).sum();
        (sum / (8 * self.rows.len()) as f64).sqrt()
    }

    /// Mean corner error of the measured rows (what the earlier stages score on these pairs).
    pub fn mace(&self) -> f64 {
        let per: f64 = self
            .rows
            .iter()
            .map(|r| (0..4).map(|c| (r[2 * c] as f64).hypot(r[2 * c + 1] as f64)).sum::<f64>() / 4.0)
            .sum();
        per / self.rows.len() as f64
    }

    /// Turns a pair (patch `a`, `size` x `size`, true offsets `d` in [-rho, rho]) into the later
    /// stage's pair: `a` is replaced by A warped by the simulated estimate, and the residual
    /// label returned. The estimate is clamped to [-rho, rho] as the earlier stages' outputs
    /// are at test time (an error drawn from another pair can otherwise push a corner past the
    /// range, even fold the quadrilateral, which no earlier stage's estimate does).
    pub fn apply(&self, a: &mut [f32], size: usize, d: &[f64; 8], rho: f64, rng: &mut Rng) -> Result<[f64; 8]> {
        let e = &self.rows[rng.below(self.rows.len() as u64) as usize];
        let estimate: [f64; 8] = std::array::from_fn(|k| (d[k] + e[k] as f64).clamp(-rho, rho));
        let corners = patch_corners(0.0, 0.0, size as f64);
        let h = a_to_b_from_offsets(&corners, &estimate)?;
        let original = a.to_vec();
        crate::predict::warp::warp_a_by_estimate(&original, size, &h, a)?;
        residual_label(&h, d, size)
    }
}

/// `r_i = Ĥ(c_i + d_i) - c_i` over the patch corners `c_i` (module docs).
pub fn residual_label(h: &Homography, d: &[f64; 8], size: usize) -> Result<[f64; 8]> {
    let corners = patch_corners(0.0, 0.0, size as f64);
    let mut r = [0.0; 8];
    for (i, c) in corners.iter().enumerate() {
        let p = h.apply([c[0] + d[2 * i], c[1] + d[2 * i + 1]])?;
        r[2 * i] = p[0] - c[0];
        r[2 * i + 1] = p[1] - c[1];
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predict::warp::compose_refinement;
    use homnet_core::geometry::b_to_a_from_offsets;

    /// A smooth test image: varied enough that a wrong warp shows.
    fn pattern(size: usize) -> Vec<f32> {
        (0..size * size)
            .map(|i| {
                let (x, y) = ((i % size) as f32, (i / size) as f32);
                0.5 + 0.25 * (x * 0.21).sin() * (y * 0.17).cos() + 0.2 * ((x + 2.0 * y) * 0.05).sin()
            })
            .collect()
    }

    #[test]
    fn a_perfect_later_stage_recovers_the_truth_and_its_label_points_the_right_way() {
        let size = 64;
        let d = [5.0, -3.0, -4.0, 2.5, 3.0, 4.0, -2.0, -5.0];
        let e = [2.0f32, 1.0, -1.5, 2.0, 0.5, -2.0, 1.0, 1.5];
        let res = Residuals::new(vec![e], "test".into()).unwrap();
        // B is A warped by the true homography: B(p) = A(H_ba p), as the pair generator makes it.
        let big = pattern(size);
        let corners = patch_corners(0.0, 0.0, size as f64);
        let h_ba = b_to_a_from_offsets(&corners, &d).unwrap();
        let mut b = vec![0.0f32; size * size];
        homnet_core::geometry::warp::warp_inverse_f32(&big, size, size, &h_ba, &mut b, size, size).unwrap();
        let mut a = big.clone();
        let r = res.apply(&mut a, size, &d, 16.0, &mut Rng::new(1)).unwrap();
        // The estimate the stage saw, then the residual composed after it: exactly the truth.
        let est = a_to_b_from_offsets(&corners, &std::array::from_fn(|k| d[k] + e[k] as f64)).unwrap();
        let fin = compose_refinement(&a_to_b_from_offsets(&corners, &r).unwrap(), &est).unwrap();
        let truth = a_to_b_from_offsets(&corners, &d).unwrap();
        for c in corners {
            let (p, q) = (fin.apply(c).unwrap(), truth.apply(c).unwrap());
            assert!((p[0] - q[0]).abs() < 1e-6 && (p[1] - q[1]).abs() < 1e-6, "{p:?} vs {q:?}");
        }
        // Direction: A' warped by the residual's A'-to-B homography looks like B inside the
        // patch; the inverted residual does not.
        let diff = |h: &Homography| -> f64 {
            let mut out = vec![0.0f32; size * size];
            crate::predict::warp::warp_a_by_estimate(&a, size, h, &mut out).unwrap();
            let (mut s, mut n) = (0.0, 0);
            for y in 12..size - 12 {
                for x in 12..size - 12 {
                    s += (out[y * size + x] - b[y * size + x]).abs() as f64;
                    n += 1;
                }
            }
            s / n as f64
        };
        let right = diff(&a_to_b_from_offsets(&corners, &r).unwrap());
        let wrong = diff(&a_to_b_from_offsets(&corners, &r.map(|v| -v)).unwrap());
        assert!(right < 0.01 && wrong > 3.0 * right, "residual {right}, inverted {wrong}");
        // No error, no residual.
        let zero = Residuals::new(vec![[0.0; 8]], "zero".into()).unwrap();
        let mut a0 = big.clone();
        let r0 = zero.apply(&mut a0, size, &d, 16.0, &mut Rng::new(2)).unwrap();
        // The estimate stays in range: an error that would push corners past rho is clipped, so
        // the label is the residual of the clipped estimate and stays bounded.
        let far = Residuals::new(vec![[40.0; 8]], "far".into()).unwrap();
        let mut a1 = big.clone();
        let r1 = far.apply(&mut a1, size, &d, 8.0, &mut Rng::new(3)).unwrap();
        let clipped = a_to_b_from_offsets(&corners, &std::array::from_fn(|k| (d[k] + 40.0).clamp(-8.0, 8.0))).unwrap();
        assert_eq!(r1, residual_label(&clipped, &d, size).unwrap());
        assert!(r1.iter().all(|v| v.abs() < 20.0), "{r1:?}");
        assert!(r0.iter().all(|v| v.abs() < 1e-9), "{r0:?}");
    }

    #[test]
    fn empty_or_non_finite_residuals_are_refused() {
        assert!(Residuals::new(Vec::new(), "x".into()).is_err());
        let e = Residuals::new(vec![[0.0; 8], [f32::NAN; 8]], "x".into()).unwrap_err().to_string();
        assert!(e.contains("residual 1"), "{e}");
    }
}
