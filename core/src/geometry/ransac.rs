//! RANSAC for a homography from putative correspondences, as OpenCV's
//! `findHomography(src, dst, RANSAC, threshold)` does it:
//!
//! - a minimal sample of 4 distinct correspondences, rejected when three of its points are
//!   (nearly) collinear in either image, or when the sample's orientation flips (the signs of the
//!   triangles' areas differ between the images: no homography of a real plane does that);
//! - the exact 4-point homography; inliers are the correspondences with squared reprojection
//!   error ||H(src) - dst||^2 <= threshold^2;
//! - the model with the most inliers wins; the number of iterations adapts to the inlier ratio w
//!   found so far, k = log(1 - confidence) / log(1 - w^4), at most `max_iterations`;
//! - the winner is refined on its inliers (normalised DLT + Levenberg-Marquardt on the
//!   reprojection error).
//!
//! Random samples come from a [`Rng`] seeded by `RansacParams::seed`, so a call is a pure
//! function of its input.

use super::four_point::{check_quad, homography_from_4};
use super::{find_homography_least_squares, Homography, Point};
use crate::error::{Error, Result};
use crate::Rng;
use std::prelude::v1::*;

/// RANSAC's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Reprojection threshold in pixels of `dst`.
    pub threshold: f64,
    /// Most hypotheses drawn (fewer when `confidence` is reached).
    pub max_iterations: usize,
    /// Stop once the chance of having drawn an all-inlier sample reaches this.
    pub confidence: f64,
    /// Seed of the sampling (results are reproducible).
    pub seed: u64,
}

impl Default for RansacParams {
    /// OpenCV's defaults with the paper's 3 px threshold.
    fn default() -> RansacParams {
        RansacParams { threshold: 3.0, max_iterations: 2000, confidence: 0.995, seed: 0x5AC }
    }
}

/// The homography and which correspondences are its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacFit {
    /// The homography refit on the inliers.
    pub h: Homography,
    /// Per correspondence, whether it is an inlier.
    pub inliers: Vec<bool>,
}

impl RansacFit {
    /// Number of inliers.
    pub fn inlier_count(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// True if the sample can define a homography: no three points collinear in either image and
/// every triangle keeps its orientation.
fn usable_sample(src: &[Point; 4], dst: &[Point; 4]) -> bool {
    if check_quad("ransac", "sample", src).is_err() || check_quad("ransac", "sample", dst).is_err() {
        return false;
    }
    [(0, 1, 2), (1, 2, 3), (0, 2, 3), (0, 1, 3)]
        .iter()
        .all(|&(i, j, k)| (cross(src[i], src[j], src[k]) > 0.0) == (cross(dst[i], dst[j], dst[k]) > 0.0))
}

fn squared_error(h: &Homography, p: Point, q: Point) -> f64 {
    let m = &h.0;
    let w = m[6] * p[0] + m[7] * p[1] + m[8];
    if w.abs() < 1e-12 {
        return f64::INFINITY;
    }
    let x = (m[0] * p[0] + m[1] * p[1] + m[2]) / w;
    let y = (m[3] * p[0] + m[4] * p[1] + m[5]) / w;
    let (dx, dy) = (x - q[0], y - q[1]);
    dx * dx + dy * dy
}

fn update_iterations(confidence: f64, outlier_ratio: f64, current: usize) -> usize {
    let w4 = libm::pow(1.0 - outlier_ratio, 4.0);
    let num = libm::log(1.0 - confidence);
    let den = libm::log(1.0 - w4);
    if w4 <= f64::EPSILON {
        return current;
    }
    if den >= 0.0 || !den.is_finite() {
        return 0;
    }
    let k = num / den;
    if k.is_finite() && k < current as f64 {
        libm::round(k) as usize
    } else {
        current
    }
}

/// Fits a homography mapping `src[i]` to `dst[i]`. Fails with fewer than 4 correspondences,
/// non-finite coordinates, invalid parameters, or when no sample gives a usable model.
pub fn find_homography_ransac(src: &[Point], dst: &[Point], params: &RansacParams) -> Result<RansacFit> {
    const OP: &str = "find_homography_ransac";
    let n = src.len();
    if n != dst.len() || n < 4 {
        return Err(Error::InvalidArgument {
            op: OP,
            detail: format!("need N >= 4 correspondences, as many sources as destinations; got {n} and {}", dst.len()),
        });
    }
    if src.iter().chain(dst).flatten().any(|v| !v.is_finite()) {
        return Err(Error::Degenerate { op: OP, detail: "non-finite coordinates".into() });
    }
    if !(params.threshold > 0.0 && params.threshold.is_finite() && params.confidence > 0.0 && params.confidence < 1.0) {
        return Err(Error::InvalidArgument {
            op: OP,
            detail: format!("threshold must be > 0 and confidence in (0, 1), got {params:?}"),
        });
    }
    let t2 = params.threshold * params.threshold;
    let mut rng = Rng::new(params.seed);
    let mut best: Option<(Homography, usize)> = None;
    let mut iterations = params.max_iterations;
    let mut it = 0;
    while it < iterations {
        it += 1;
        // Up to 1000 draws for a usable sample (as OpenCV's maxAttempts).
        let mut sample = None;
        for _ in 0..1000 {
            let mut idx = [0usize; 4];
            let mut k = 0;
            while k < 4 {
                let j = rng.below(n as u64) as usize;
                if !idx[..k].contains(&j) {
                    idx[k] = j;
                    k += 1;
                }
            }
            let s = idx.map(|i| src[i]);
            let d = idx.map(|i| dst[i]);
            if usable_sample(&s, &d) {
                sample = Some((s, d));
                break;
            }
        }
        let Some((s, d)) = sample else { break };
        let Ok(h) = homography_from_4(&s, &d) else { continue };
        let count = src.iter().zip(dst).filter(|(p, q)| squared_error(&h, **p, **q) <= t2).count();
        if best.as_ref().is_none_or(|(_, c)| count > *c) {
            best = Some((h, count));
            iterations = update_iterations(params.confidence, (n - count) as f64 / n as f64, iterations);
        }
    }
    let (h, _) = best.ok_or_else(|| Error::Degenerate {
        op: OP,
        detail: format!("no 4 of the {n} correspondences define a usable homography"),
    })?;
    let inliers: Vec<bool> = src.iter().zip(dst).map(|(p, q)| squared_error(&h, *p, *q) <= t2).collect();
    let (is, id): (Vec<Point>, Vec<Point>) =
        src.iter().zip(dst).zip(&inliers).filter(|(_, &k)| k).map(|((p, q), _)| (*p, *q)).unzip();
    let refined = if is.len() > 4 { find_homography_least_squares(&is, &id, 10).ok() } else { None };
    let h = refined.filter(|r| r.0.iter().all(|v| v.is_finite())).unwrap_or(h);
    let inliers = src.iter().zip(dst).map(|(p, q)| squared_error(&h, *p, *q) <= t2).collect();
    Ok(RansacFit { h, inliers })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn known() -> Homography {
        Homography([1.05, 0.08, 12.0, -0.04, 0.97, -7.0, 2e-4, -1e-4, 1.0])
    }

    #[test]
    fn recovers_a_known_homography_among_outliers() {
        let mut rng = Rng::new(3);
        let h = known();
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for i in 0..60 {
            let p = [rng.uniform_f64() * 256.0, rng.uniform_f64() * 256.0];
            let mut q = h.apply(p).unwrap();
            if i % 3 == 0 {
                q = [rng.uniform_f64() * 256.0, rng.uniform_f64() * 256.0]; // a third are outliers
            } else {
                q[0] += (rng.uniform_f64() - 0.5) * 0.5;
                q[1] += (rng.uniform_f64() - 0.5) * 0.5;
            }
            src.push(p);
            dst.push(q);
        }
        let fit = find_homography_ransac(&src, &dst, &RansacParams::default()).unwrap();
        assert!(fit.inlier_count() >= 40 && fit.inlier_count() <= 42, "{}", fit.inlier_count());
        for (i, &inl) in fit.inliers.iter().enumerate() {
            if i % 3 == 0 {
                assert!(!inl || (h.apply(src[i]).unwrap()[0] - dst[i][0]).abs() < 3.0);
            }
        }
        for c in [[0.0, 0.0], [256.0, 0.0], [256.0, 256.0], [0.0, 256.0]] {
            let (a, b) = (fit.h.apply(c).unwrap(), h.apply(c).unwrap());
            assert!((a[0] - b[0]).hypot(a[1] - b[1]) < 0.5, "{a:?} vs {b:?}");
        }
        // Deterministic.
        assert_eq!(find_homography_ransac(&src, &dst, &RansacParams::default()).unwrap(), fit);
    }

    #[test]
    fn degenerate_and_bad_input_are_errors() {
        let line: Vec<Point> = (0..10).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert!(find_homography_ransac(&line, &line, &RansacParams::default()).is_err());
        assert!(find_homography_ransac(&line[..3], &line[..3], &RansacParams::default()).is_err());
        let mut nan = line.clone();
        nan[0][0] = f64::NAN;
        assert!(find_homography_ransac(&nan, &line, &RansacParams::default()).is_err());
        let sq = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let bad = RansacParams { threshold: -1.0, ..RansacParams::default() };
        assert!(find_homography_ransac(&sq, &sq, &bad).is_err());
    }

    #[test]
    fn iteration_count_adapts_like_opencv() {
        // 50% outliers at 99.5% confidence: log(0.005) / log(1 - 1/16) = 82.1 -> 82.
        assert_eq!(update_iterations(0.995, 0.5, 2000), 82);
        assert_eq!(update_iterations(0.995, 0.0, 2000), 0);
    }
}
