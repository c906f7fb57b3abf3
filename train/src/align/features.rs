//! The classical start for real pairs: ORB tuned for two photographs rather than for the paper's
//! baseline. Against `orb::estimate_a_to_b` (the paper's settings: 500 features, cross-checked
//! matches, the best 25 to RANSAC) it differs in four ways, each for a reason a real pair gives:
//!
//! 1. each image's grey levels are stretched to its own 1st-99th percentile first, so that a
//!    darker or flatter exposure finds the same FAST corners (FAST's threshold is absolute);
//! 2. 3,000 features over the 8-level pyramid (two photographs share a smaller part of their
//!    content than two crops of one);
//! 3. Lowe's ratio test (nearest over second-nearest Hamming distance below 0.8) instead of the
//!    cross check, and every match that passes goes to RANSAC, not the best 25;
//! 4. RANSAC with a threshold scaled to the image (3 px per 640 px of the larger side, at least
//!    2) and up to 10,000 hypotheses; then a least-squares polish in B's pixels
//!    (Levenberg-Marquardt) on the inliers (when there are 8 or more).

use crate::orb::{detect_and_describe, hamming, Descriptor, Gray8, OrbParams};
use homnet_core::geometry::{find_homography_least_squares, find_homography_ransac, Homography, RansacParams};

/// The real-pair ORB's settings (the module docs give the defaults and why).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealOrbParams {
    /// ORB's detector and descriptor settings.
    pub orb: OrbParams,
    /// Lowe's ratio: a match is kept when its distance is below this fraction of the
    /// second-nearest's.
    pub ratio: f32,
    /// RANSAC's threshold per 640 px of the larger image side (pixels of B).
    pub threshold_per_640: f64,
    /// RANSAC's most hypotheses.
    pub max_iterations: usize,
}

impl Default for RealOrbParams {
    fn default() -> RealOrbParams {
        RealOrbParams {
            orb: OrbParams { features: 3000, ..OrbParams::default() },
            ratio: 0.8,
            threshold_per_640: 3.0,
            max_iterations: 10_000,
        }
    }
}

/// What the classical route found.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicalFit {
    /// A's pixels to B's.
    pub a_to_b: Homography,
    /// Matches that passed the ratio test.
    pub matches: usize,
    /// RANSAC's inliers among them.
    pub inliers: usize,
}

/// Why the classical route gave nothing.
#[derive(Debug, Clone, PartialEq)]
pub enum ClassicalFailure {
    /// Fewer than 4 matches passed the ratio test.
    TooFewMatches {
        /// Keypoints in A.
        keypoints_a: usize,
        /// Keypoints in B.
        keypoints_b: usize,
        /// Matches that passed.
        matches: usize,
    },
    /// RANSAC found no model.
    Ransac(String),
}

impl std::fmt::Display for ClassicalFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClassicalFailure::TooFewMatches { keypoints_a, keypoints_b, matches } => write!(
                f,
                "{matches} ORB matches passed the ratio test ({keypoints_a} and {keypoints_b} keypoints; 4 needed)"
            ),
            ClassicalFailure::Ransac(e) => write!(f, "RANSAC found no homography among the ORB matches: {e}"),
        }
    }
}

/// The image with its grey levels stretched linearly so its 1st percentile maps to 0 and its
/// 99th to 255 (unchanged when the two are closer than 8 levels: a flat image stays flat).
pub fn stretch_levels(img: &Gray8) -> Gray8 {
    let mut hist = [0usize; 256];
    for &v in &img.data {
        hist[v as usize] += 1;
    }
    let n = img.data.len();
    let level_at = |q: f64| {
        let want = (q * n as f64) as usize;
        let mut seen = 0;
        for (v, &c) in hist.iter().enumerate() {
            seen += c;
            if seen > want {
                return v;
            }
        }
        255
    };
    let (lo, hi) = (level_at(0.01), level_at(0.99));
    if hi < lo + 8 {
        return img.clone();
    }
    let scale = 255.0 / (hi - lo) as f32;
    let data = img.data.iter().map(|&v| ((v as f32 - lo as f32) * scale).round().clamp(0.0, 255.0) as u8).collect();
    Gray8 { width: img.width, height: img.height, data }
}

/// Matches of `a`'s descriptors in `b` that pass Lowe's ratio test: (index in a, index in b).
pub fn match_ratio(a: &[Descriptor], b: &[Descriptor], ratio: f32) -> Vec<(usize, usize)> {
    use rayon::prelude::*;
    a.par_iter()
        .enumerate()
        .filter_map(|(i, d)| {
            let (mut best, mut second, mut at) = (u32::MAX, u32::MAX, 0usize);
            for (j, e) in b.iter().enumerate() {
                let h = hamming(d, e);
                if h < best {
                    (second, best, at) = (best, h, j);
                } else if h < second {
                    second = h;
                }
            }
            (second != u32::MAX && (best as f32) < ratio * second as f32).then_some((i, at))
        })
        .collect()
}

/// The classical route: real-pair ORB matches of A and B, RANSAC, the homography A -> B.
pub fn classical_a_to_b(a: &Gray8, b: &Gray8, p: &RealOrbParams) -> Result<ClassicalFit, ClassicalFailure> {
    let (sa, sb) = (stretch_levels(a), stretch_levels(b));
    let ((ka, da), (kb, db)) = rayon::join(|| detect_and_describe(&sa, &p.orb), || detect_and_describe(&sb, &p.orb));
    let m = match_ratio(&da, &db, p.ratio);
    if m.len() < 4 {
        return Err(ClassicalFailure::TooFewMatches { keypoints_a: ka.len(), keypoints_b: kb.len(), matches: m.len() });
    }
    let src: Vec<[f64; 2]> = m.iter().map(|&(i, _)| [ka[i].x as f64, ka[i].y as f64]).collect();
    let dst: Vec<[f64; 2]> = m.iter().map(|&(_, j)| [kb[j].x as f64, kb[j].y as f64]).collect();
    let side = b.width.max(b.height) as f64;
    let ransac = RansacParams {
        threshold: (p.threshold_per_640 * side / 640.0).max(2.0),
        max_iterations: p.max_iterations,
        ..RansacParams::default()
    };
    let fit = find_homography_ransac(&src, &dst, &ransac).map_err(|e| ClassicalFailure::Ransac(e.to_string()))?;
    // Polish: least squares in B's pixels (Levenberg-Marquardt) on RANSAC's inliers.
    let (s_in, d_in): (Vec<[f64; 2]>, Vec<[f64; 2]>) =
        src.iter().zip(&dst).zip(&fit.inliers).filter(|(_, &k)| k).map(|((s, d), _)| (*s, *d)).unzip();
    let h = if s_in.len() >= 8 { find_homography_least_squares(&s_in, &d_in, 20).unwrap_or(fit.h) } else { fit.h };
    Ok(ClassicalFit { a_to_b: h, matches: m.len(), inliers: s_in.len() })
}
