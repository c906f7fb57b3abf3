//! How well A warped by an estimate matches B: the evidence the default estimator chooses
//! between its candidates by, and part of its confidence.
//!
//! The score is the normalised cross-correlation of the two images' gradient magnitudes
//! (|dI/dx| + |dI/dy|, central differences) over the pixels of B that A covers under the
//! estimate. Gradients, not grey levels: a change of exposure, contrast or a smooth shading
//! leaves edges where they are, so the score stays high when only the light differs, and it
//! falls quickly (within a pixel or two) when the geometry is off. Images whose larger side
//! exceeds [`MAX_SIDE`] are scored at that size.

// `!(x > t)` rather than `x <= t` throughout: a NaN fails every such check, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::error::Result;
use crate::image_io::GrayImage;
use crate::predict::warp::{scaled, warp_into_frame};
use homnet_core::geometry::Homography;

/// Larger side the score is computed at, pixels.
pub const MAX_SIDE: usize = 1024;
/// Grey-level standard deviation (0..1) below which an image counts as flat.
pub const FLAT_STD: f32 = 0.01;

/// The score of one estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Normalised cross-correlation of gradient magnitudes, -1..1 (0 where nothing overlaps).
    pub correlation: f64,
    /// Share of B's pixels that A covers under the estimate, 0..1.
    pub overlap: f64,
}

/// True when the image has (next to) no texture: nothing can be aligned on it.
pub fn is_flat(img: &GrayImage) -> bool {
    let n = img.data.len() as f64;
    let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = img.data.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    (var.sqrt() as f32) < FLAT_STD
}

/// Why an A -> B estimate cannot be a photograph pair's, if it cannot: A's outline (a `w` x `h`
/// image) mapped to a folded or non-convex quadrilateral, a corner at infinity, or an area
/// changed more than a hundredfold.
pub fn degenerate(a_to_b: &Homography, w: usize, h: usize) -> Option<String> {
    let (wf, hf) = (w as f64, h as f64);
    let mut q = [[0.0; 2]; 4];
    for (k, c) in [[0.0, 0.0], [wf, 0.0], [wf, hf], [0.0, hf]].iter().enumerate() {
        // A point behind the camera (w <= 0) folds the outline.
        let m = &a_to_b.0;
        let den = m[6] * c[0] + m[7] * c[1] + m[8];
        if !(den > 0.0) {
            return Some("it sends a corner of A to or past infinity".into());
        }
        match a_to_b.apply(*c) {
            Ok(p) if p[0].is_finite() && p[1].is_finite() => q[k] = p,
            _ => return Some("it sends a corner of A to infinity".into()),
        }
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let turns: Vec<f64> = (0..4).map(|i| cross(q[i], q[(i + 1) % 4], q[(i + 2) % 4])).collect();
    if !(turns.iter().all(|&t| t > 0.0) || turns.iter().all(|&t| t < 0.0)) {
        return Some("it folds A's outline (the mapped corners are not a convex quadrilateral)".into());
    }
    let area = 0.5 * (0..4).map(|i| q[i][0] * q[(i + 1) % 4][1] - q[(i + 1) % 4][0] * q[i][1]).sum::<f64>().abs();
    let ratio = area / (wf * hf);
    if !(0.01..=100.0).contains(&ratio) {
        return Some(format!("it scales A's area by {ratio:.4} (beyond 1/100 to 100)"));
    }
    None
}

fn gradient_magnitude(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut g = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            g[i] = (v[i + 1] - v[i - 1]).abs() + (v[i + w] - v[i - w]).abs();
        }
    }
    g
}

/// A pair made ready for scoring: both images at the scoring size and B's gradient magnitudes,
/// computed once; [`Scorer::score`] then warps A by each candidate.
pub struct Scorer {
    a: GrayImage,
    na: Homography,
    nb: Homography,
    b_grad: Vec<f32>,
    w: usize,
    h: usize,
}

impl Scorer {
    /// Prepares the pair (A, B) at full resolution.
    pub fn new(a: &GrayImage, b: &GrayImage) -> Result<Scorer> {
        let s = (MAX_SIDE as f64 / a.width.max(a.height).max(b.width).max(b.height) as f64).min(1.0);
        let ((la, na), (lb, nb)) = (scaled(a, s)?, scaled(b, s)?);
        let b_grad = gradient_magnitude(&lb.data, lb.width, lb.height);
        Ok(Scorer { a: la, na, nb, b_grad, w: lb.width, h: lb.height })
    }

    /// The score of `a_to_b` (A's pixels to B's, full resolution) (module docs).
    pub fn score(&self, a_to_b: &Homography) -> Result<Match> {
        let (w, hh) = (self.w, self.h);
        let h = self.nb.then_after(&a_to_b.then_after(&self.na.inverse()?)).normalized_h33()?;
        let (warped, covered) = warp_into_frame(&self.a, &h.inverse()?, w, hh)?;
        let (ga, gb) = (gradient_magnitude(&warped, w, hh), &self.b_grad);
        // A pixel counts when it and its four neighbours are covered (its gradient is A's own).
        let mut idx = Vec::new();
        let mut inside = 0usize;
        for y in 1..hh.saturating_sub(1) {
            for x in 1..w.saturating_sub(1) {
                let i = y * w + x;
                if covered[i] {
                    inside += 1;
                    if covered[i - 1] && covered[i + 1] && covered[i - w] && covered[i + w] {
                        idx.push(i);
                    }
                }
            }
        }
        let overlap = inside as f64 / ((w.saturating_sub(2)) * (hh.saturating_sub(2))).max(1) as f64;
        if idx.len() < 16 {
            return Ok(Match { correlation: 0.0, overlap });
        }
        let n = idx.len() as f64;
        let (ma, mb) =
            (idx.iter().map(|&i| ga[i] as f64).sum::<f64>() / n, idx.iter().map(|&i| gb[i] as f64).sum::<f64>() / n);
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for &i in &idx {
            let (da, db) = (ga[i] as f64 - ma, gb[i] as f64 - mb);
            sab += da * db;
            saa += da * da;
            sbb += db * db;
        }
        let correlation = if saa > 0.0 && sbb > 0.0 { sab / (saa * sbb).sqrt() } else { 0.0 };
        Ok(Match { correlation, overlap })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(w: usize, h: usize) -> GrayImage {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.5 + 0.2 * (x * 0.31).sin() * (y * 0.23).cos() + 0.15 * ((x * 0.07 + y * 0.11).sin())
            })
            .collect();
        GrayImage::new(w, h, data).unwrap()
    }

    #[test]
    fn the_truth_scores_highest_and_a_shift_lower_even_under_a_change_of_light() {
        let a = texture(200, 150);
        let darker = GrayImage::new(200, 150, a.data.iter().map(|v| v * 0.5 + 0.1).collect()).unwrap();
        let id = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let shifted = Homography([1.0, 0.0, 2.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
        let scorer = Scorer::new(&a, &darker).unwrap();
        let right = scorer.score(&id).unwrap();
        let wrong = scorer.score(&shifted).unwrap();
        assert!(right.correlation > 0.99, "{right:?}");
        assert!(wrong.correlation < right.correlation - 0.2, "{wrong:?} vs {right:?}");
        assert!((right.overlap - 1.0).abs() < 1e-9);
        let away = Homography([1.0, 0.0, 500.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        let none = scorer.score(&away).unwrap();
        assert_eq!((none.correlation, none.overlap), (0.0, 0.0));
    }

    #[test]
    fn a_flat_image_is_flat() {
        assert!(is_flat(&GrayImage::new(40, 40, vec![0.3; 1600]).unwrap()));
        assert!(!is_flat(&texture(40, 40)));
    }
}
