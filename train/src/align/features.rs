//! The classical start for real pairs: local features matched between the two photographs,
//! RANSAC and a least-squares polish. Two detectors, each optional, pool their matches into one
//! fit: real-pair ORB (corners, binary tests: cheap, exact on sharp texture) and blobs of the
//! difference of Gaussians with gradient-histogram descriptors ([`super::dog_features`]: hold
//! under blur, zoom and wide viewpoint changes). Against `orb::estimate_a_to_b` (the paper's
//! settings: 500 features, cross-checked matches, the best 25 to RANSAC) it differs in these ways,
//! each for a reason a real pair gives:
//!
//! 1. each image's grey levels are stretched to its own 1st-99th percentile first, so that a
//!    darker or flatter exposure finds the same corners and blobs (both thresholds are absolute);
//! 2. 3,000 ORB features over the 8-level pyramid and up to 4,000 blobs (two photographs share a
//!    smaller part of their content than two crops of one);
//! 3. Lowe's ratio test (nearest over second-nearest distance below 0.8) instead of the cross
//!    check, and every match that passes goes to RANSAC, not the best 25;
//! 4. RANSAC with a threshold scaled to the image (3 px per 640 px of the larger side, at least
//!    2) and up to 10,000 hypotheses; then a least-squares polish in B's pixels
//!    (Levenberg-Marquardt) on the inliers (when there are 8 or more).

use super::dog_features::{self, DogParams};
use crate::orb::{detect_and_describe, hamming, Descriptor, Gray8, OrbParams};
use homnet_core::geometry::{find_homography_least_squares, find_homography_ransac, Homography, RansacParams};

/// The classical route's settings (the module docs give the defaults and why).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureParams {
    /// ORB's detector and descriptor settings (None: no ORB matches).
    pub orb: Option<OrbParams>,
    /// The blob detector's settings (None: no blob matches).
    pub dog: Option<DogParams>,
    /// Lowe's ratio: a match is kept when its distance is below this fraction of the
    /// second-nearest's.
    pub ratio: f32,
    /// RANSAC's threshold per 640 px of the larger image side (pixels of B).
    pub threshold_per_640: f64,
    /// RANSAC's most hypotheses.
    pub max_iterations: usize,
}

impl Default for FeatureParams {
    /// Both detectors.
    fn default() -> FeatureParams {
        FeatureParams {
            orb: Some(OrbParams { features: 3000, ..OrbParams::default() }),
            dog: Some(DogParams::default()),
            ratio: 0.8,
            threshold_per_640: 3.0,
            max_iterations: 10_000,
        }
    }
}

impl FeatureParams {
    /// Real-pair ORB alone (what `eval-pairs` reports as `orb-real`).
    pub fn orb_only() -> FeatureParams {
        FeatureParams { dog: None, ..FeatureParams::default() }
    }
    /// Blobs alone (`dog-real`).
    pub fn dog_only() -> FeatureParams {
        FeatureParams { orb: None, ..FeatureParams::default() }
    }
}

/// What the classical route found from one detector's matches or both pooled.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicalFit {
    /// A's pixels to B's.
    pub a_to_b: Homography,
    /// Whose matches: `orb`, `dog` or `orb+dog`.
    pub detectors: &'static str,
    /// Matches that passed the ratio test.
    pub matches: usize,
    /// RANSAC's inliers among them.
    pub inliers: usize,
    /// RMS distance in B's pixels from the inliers' points in B to their points in A mapped by
    /// the fit.
    pub rms: f64,
}

/// Why the classical route gave nothing.
#[derive(Debug, Clone, PartialEq)]
pub enum ClassicalFailure {
    /// Fewer than 4 matches passed the ratio test.
    TooFewMatches {
        /// Keypoints in A (both detectors).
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
                "{matches} feature matches passed the ratio test ({keypoints_a} and {keypoints_b} keypoints; 4 needed)"
            ),
            ClassicalFailure::Ransac(e) => write!(f, "RANSAC found no homography among the feature matches: {e}"),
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

/// Point correspondences (A, B) from one detector's ratio-test matches, and the keypoint counts.
type Correspondences = (Vec<Point>, Vec<Point>, usize, usize);

/// A pixel position (x, y).
type Point = [f64; 2];

fn orb_correspondences(a: &Gray8, b: &Gray8, orb: &OrbParams, ratio: f32) -> Correspondences {
    let ((ka, da), (kb, db)) = rayon::join(|| detect_and_describe(a, orb), || detect_and_describe(b, orb));
    let m = match_ratio(&da, &db, ratio);
    let src = m.iter().map(|&(i, _)| [ka[i].x as f64, ka[i].y as f64]).collect();
    let dst = m.iter().map(|&(_, j)| [kb[j].x as f64, kb[j].y as f64]).collect();
    (src, dst, ka.len(), kb.len())
}

fn dog_correspondences(a: &Gray8, b: &Gray8, dog: &DogParams, ratio: f32) -> Correspondences {
    let ((ka, da), (kb, db)) =
        rayon::join(|| dog_features::detect_and_describe(a, dog), || dog_features::detect_and_describe(b, dog));
    let m = dog_features::match_ratio(&da, &db, ratio);
    let src = m.iter().map(|&(i, _)| [ka[i].x as f64, ka[i].y as f64]).collect();
    let dst = m.iter().map(|&(_, j)| [kb[j].x as f64, kb[j].y as f64]).collect();
    (src, dst, ka.len(), kb.len())
}

/// The classical route: a homography A -> B from each enabled detector's matches alone and, with
/// both enabled, from their matches pooled (ORB's corners are found on a coarse pyramid level
/// as often as not, the blobs to a fraction of a pixel: pooled, ORB adds matches where blobs are
/// few and its coarser positions where they are not; which fit is best is judged by the caller on
/// the images, as [`super::Aligner`] does). Fits that fail are left out; an error when all do,
/// naming why the last one failed.
pub fn classical_fits(a: &Gray8, b: &Gray8, p: &FeatureParams) -> Result<Vec<ClassicalFit>, ClassicalFailure> {
    let (sa, sb) = (stretch_levels(a), stretch_levels(b));
    let (orb, dog) = rayon::join(
        || p.orb.map(|o| orb_correspondences(&sa, &sb, &o, p.ratio)),
        || p.dog.map(|d| dog_correspondences(&sa, &sb, &d, p.ratio)),
    );
    let side = b.width.max(b.height) as f64;
    let ransac = RansacParams {
        threshold: (p.threshold_per_640 * side / 640.0).max(2.0),
        max_iterations: p.max_iterations,
        ..RansacParams::default()
    };
    let mut sets: Vec<(&'static str, Vec<Point>, Vec<Point>)> = Vec::new();
    let (mut keypoints_a, mut keypoints_b) = (0, 0);
    for (name, c) in [("orb", &orb), ("dog", &dog)] {
        if let Some((s, d, na, nb)) = c {
            keypoints_a += na;
            keypoints_b += nb;
            sets.push((name, s.clone(), d.clone()));
        }
    }
    if sets.len() == 2 {
        let src = sets.iter().flat_map(|s| s.1.iter().copied()).collect();
        let dst = sets.iter().flat_map(|s| s.2.iter().copied()).collect();
        sets.push(("orb+dog", src, dst));
    }
    let most = sets.iter().map(|s| s.1.len()).max().unwrap_or(0);
    if most < 4 {
        return Err(ClassicalFailure::TooFewMatches { keypoints_a, keypoints_b, matches: most });
    }
    let mut last_failure = None;
    let fits: Vec<ClassicalFit> = sets
        .into_iter()
        .filter(|(_, src, _)| src.len() >= 4)
        .filter_map(|(name, src, dst)| match fit(&src, &dst, &ransac) {
            Ok((h, inliers, rms)) => {
                Some(ClassicalFit { a_to_b: h, detectors: name, matches: src.len(), inliers, rms })
            }
            Err(e) => {
                last_failure = Some(e);
                None
            }
        })
        .collect();
    match (fits.is_empty(), last_failure) {
        (true, Some(e)) => Err(e),
        _ => Ok(fits),
    }
}

/// RANSAC, then a least-squares polish in B's pixels (Levenberg-Marquardt) on its inliers (when
/// there are 8 or more): the homography, the inlier count and the inliers' RMS distance to it.
fn fit(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    ransac: &RansacParams,
) -> Result<(Homography, usize, f64), ClassicalFailure> {
    let fit = find_homography_ransac(src, dst, ransac).map_err(|e| ClassicalFailure::Ransac(e.to_string()))?;
    let (s_in, d_in): (Vec<[f64; 2]>, Vec<[f64; 2]>) =
        src.iter().zip(dst).zip(&fit.inliers).filter(|(_, &k)| k).map(|((s, d), _)| (*s, *d)).unzip();
    let h = if s_in.len() >= 8 { find_homography_least_squares(&s_in, &d_in, 20).unwrap_or(fit.h) } else { fit.h };
    let mut sum = 0.0;
    for (s, d) in s_in.iter().zip(&d_in) {
        // A point the fit sends to infinity counts as far off (RANSAC kept it, so it is rare).
        sum += h.apply(*s).map_or(ransac.threshold.powi(2), |p| (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2));
    }
    Ok((h, s_in.len(), (sum / s_in.len().max(1) as f64).sqrt()))
}
