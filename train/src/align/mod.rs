//! The default estimator for real pairs (two photographs of a scene, any size and aspect, at
//! their full resolution), a job beside `eval` built on `predict` and core's geometry:
//!
//! 1. **Classical start** ([`features`]): real-pair ORB and difference-of-Gaussian blobs with
//!    gradient-histogram descriptors (levels stretched, Lowe's ratio test, one RANSAC over both
//!    detectors' matches) on the full images: handles any rotation, zoom and large motion.
//! 2. **Network start**: the bundled cascade on the whole images resized to its input, for
//!    pairs where the features find nothing.
//! 3. **Network refinement** ([`mod@refine`]): the network start refined at half and then full
//!    resolution, the classical start at full resolution, by a network trained on real-looking pairs (independent light, blur, noise and JPEG on A
//!    and B), tiled over the overlap, combined by RANSAC and least squares.
//! 4. **Choice and confidence** ([`score`]): every candidate is scored by how well A warped by it
//!    matches B (normalised cross-correlation of gradient magnitudes over the overlap, which a
//!    change of light or exposure leaves high); the best is returned with the evidence behind it
//!    and a verdict: trusted, or not and why (no overlap, a flat image, too few inliers, a poor
//!    match).

pub mod dog_features;
pub mod features;
pub mod pictures;
pub mod refine;
pub mod score;

use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use crate::orb::Gray8;
use crate::predict::{estimate::estimate_stages, Cascade, Fit, Model};
use features::{classical_fits, ClassicalFit, FeatureParams};
use homnet_core::geometry::Homography;
use refine::{refine, RefineParams, Refined};
use std::path::{Path, PathBuf};

/// Which way an estimate was made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// Feature matches (real-pair ORB and blobs) + RANSAC alone.
    Classical,
    /// Feature matches + RANSAC, refined by the network.
    ClassicalRefined,
    /// The network cascade on the whole images.
    Network,
    /// The network cascade, refined by the network at full resolution.
    NetworkRefined,
}

impl Route {
    /// The route's name in reports and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Route::Classical => "features",
            Route::ClassicalRefined => "features+refine",
            Route::Network => "cascade",
            Route::NetworkRefined => "cascade+refine",
        }
    }
}

/// One candidate estimate and its evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// How it was made.
    pub route: Route,
    /// A's pixels to B's.
    pub a_to_b: Homography,
    /// How well A warped by it matches B ([`score::Match`]).
    pub score: score::Match,
}

/// What the default estimator says about a pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Alignment {
    /// The chosen estimate, A's pixels to B's (h33 = 1).
    pub a_to_b: Homography,
    /// The route it came from.
    pub route: Route,
    /// Whether the estimate can be trusted; when false, `reason` says why.
    pub trusted: bool,
    /// Why it is (or is not) trusted, in words.
    pub reason: String,
    /// The classical start: the fit (of one detector's matches or both pooled) whose warp
    /// matched B best (None: it found nothing, `classical_failure`, or only degenerate fits,
    /// `notes`).
    pub classical: Option<ClassicalFit>,
    /// Why the classical route found nothing, if it did.
    pub classical_failure: Option<String>,
    /// The refinement passes that ran on the chosen route (tiles, inliers, RMS).
    pub refinements: Vec<Refined>,
    /// Every candidate, scored (the chosen one among them).
    pub candidates: Vec<Candidate>,
    /// Notes on the inputs (an upscaled image, a skipped pass).
    pub notes: Vec<String>,
}

/// The default real-pair estimator: its models and settings.
pub struct Aligner {
    /// The refinement network (a regression model trained on real-looking pairs).
    pub refiner: Model,
    /// The whole-image network start (the bundled cascade), if loaded.
    pub coarse: Option<Cascade>,
    /// The classical route's settings.
    pub features: FeatureParams,
    /// Resolutions the refinement runs at from the network start, in order (fractions of full
    /// resolution); the classical start, already close, is refined at full resolution only.
    pub scales: Vec<f64>,
}

/// Smallest side of an image the estimator takes (below it there is nothing to align).
pub const MIN_SIDE: usize = 32;
/// Inliers the classical route needs to be trusted on its own.
pub const MIN_INLIERS: usize = 15;
/// Gradient correlation below which no estimate is trusted.
pub const MIN_SCORE: f64 = 0.25;
/// The refined classical estimate is preferred when the feature inliers' RMS residual exceeds
/// this multiple of the refinement tiles' (`prefer_refined`; measured in docs/real-pairs.md).
pub const RMS_RATIO: f64 = 1.25;
/// ... and the refined warp's gradient correlation is at most this much below the unrefined one's.
pub const SCORE_SLACK: f64 = 0.02;
/// Share of B that A must cover under the estimate to be trusted.
pub const MIN_OVERLAP: f64 = 0.1;

/// The bundled refinement network, relative to the repository root.
pub const BUNDLED_REFINER: &str = "models/real-refiner.safetensors";

impl Aligner {
    /// The bundled estimator: the refiner [`BUNDLED_REFINER`] and the bundled cascade as the
    /// network start (found as `crate::bundled` finds every bundled file).
    pub fn bundled() -> Result<Aligner> {
        Aligner::bundled_with(None)
    }

    /// [`Aligner::bundled`] with `refiner` (a weights file) in place of the bundled refiner when
    /// given; the bundled cascade stays the network start.
    pub fn bundled_with(refiner: Option<&Path>) -> Result<Aligner> {
        Aligner::bundled_from(refiner, &crate::bundled::find)
    }

    /// The bundled estimator read from the homnet checkout (or copy of its `models/`) at `home`,
    /// whatever `HOMNET_HOME` and the current directory say: for programs that ship the model
    /// files beside themselves (the C ABI's `homnet_aligner_new`). The error names the missing
    /// file.
    pub fn bundled_at(home: &Path) -> Result<Aligner> {
        Aligner::bundled_from(None, &|rel| {
            let p = home.join(rel);
            if p.is_file() {
                Ok(p)
            } else {
                Err(Error::Config(format!("{} is not there: {rel} of a homnet checkout is needed", p.display())))
            }
        })
    }

    /// The refiner (`refiner`, else the bundled one) and the bundled cascade (stage 1, then
    /// stages 2 and 3 as far as they are found), each located by `locate` from its path in a
    /// checkout.
    fn bundled_from(refiner: Option<&Path>, locate: &dyn Fn(&str) -> Result<PathBuf>) -> Result<Aligner> {
        let refiner = match refiner {
            Some(r) => crate::predict::load_model(r)?,
            None => crate::predict::load_model(&locate(BUNDLED_REFINER)?)?,
        };
        let mut stages = vec![locate(crate::bundled::MODEL)?];
        for rel in [crate::bundled::STAGE2, crate::bundled::STAGE3] {
            match locate(rel) {
                Ok(p) => stages.push(p),
                Err(_) => break,
            }
        }
        Ok(Aligner::new(refiner, Some(Cascade::load(&stages)?)))
    }

    /// An estimator with the given refiner and network start, default settings.
    pub fn new(refiner: Model, coarse: Option<Cascade>) -> Aligner {
        Aligner { refiner, coarse, features: FeatureParams::default(), scales: vec![0.5, 1.0] }
    }

    /// The refinement passes from `start` at every scale (a pass that finds too few tiles or
    /// no fit leaves the estimate as it was).
    pub fn refine_all(
        &self,
        a: &GrayImage,
        b: &GrayImage,
        start: &Homography,
        scales: &[f64],
    ) -> Result<(Homography, Vec<Refined>)> {
        let mut h = *start;
        let mut passes = Vec::new();
        for &s in scales {
            if let Some(r) = refine(&self.refiner, a, b, &h, &RefineParams { scale: s, ..RefineParams::default() })? {
                h = r.a_to_b;
                passes.push(r);
            }
        }
        Ok((h, passes))
    }

    /// The classical route's fits ([`features::classical_fits`]); [`Aligner::estimate`] starts
    /// from the one that scores best (what `eval-pairs` reports as `features`).
    pub fn classical(&self, a: &GrayImage, b: &GrayImage) -> std::result::Result<Vec<ClassicalFit>, String> {
        self.classical_with(a, b, &self.features)
    }

    /// The classical route's fits with other settings (one detector alone: `eval-pairs`'
    /// `orb-real` and `dog-real` rows).
    pub fn classical_with(
        &self,
        a: &GrayImage,
        b: &GrayImage,
        p: &FeatureParams,
    ) -> std::result::Result<Vec<ClassicalFit>, String> {
        classical_fits(&to_gray8(a), &to_gray8(b), p).map_err(|e| e.to_string())
    }

    /// Estimates the homography from A to B with the confidence (module docs).
    pub fn estimate(&self, a: &GrayImage, b: &GrayImage) -> Result<Alignment> {
        check_sides(a, b)?;
        let mut notes = Vec::new();
        let side = self.refiner.config.input;
        if b.width.min(b.height) < side {
            notes.push(format!(
                "image B is {}x{}, smaller than the refinement's {side} px tiles: no refinement",
                b.width, b.height
            ));
        }
        let flat = [("A", a), ("B", b)].into_iter().find(|(_, img)| score::is_flat(img)).map(|(n, _)| n);
        let scorer = score::Scorer::new(a, b)?;
        let mut candidates = Vec::new();
        let mut refined_by: Vec<(Route, Vec<Refined>)> = Vec::new();
        let mut classical_failure = None;
        let mut classical_fit: Option<ClassicalFit> = None;
        match self.classical(a, b) {
            Ok(fits) => {
                // One fit per detector set; the one whose warp matches B best is the start.
                let best = fits
                    .into_iter()
                    .filter_map(|f| self.candidate(Route::Classical, f.a_to_b, a, &scorer, &mut notes).map(|c| (f, c)))
                    .max_by(|x, y| x.1.score.correlation.total_cmp(&y.1.score.correlation));
                if let Some((fit, c)) = best {
                    candidates.push(c);
                    let (h, passes) = self.refine_all(a, b, &fit.a_to_b, &[1.0]).unwrap_or_else(|e| {
                        notes.push(format!("refinement of the classical start failed: {e}"));
                        (fit.a_to_b, Vec::new())
                    });
                    if !passes.is_empty() {
                        candidates.extend(self.candidate(Route::ClassicalRefined, h, a, &scorer, &mut notes));
                        refined_by.push((Route::ClassicalRefined, passes));
                    }
                    classical_fit = Some(fit);
                }
            }
            Err(e) => classical_failure = Some(e),
        }
        let weak_classical = classical_fit.as_ref().is_none_or(|f| f.inliers < MIN_INLIERS);
        if let (Some(c), true) = (&self.coarse, weak_classical) {
            let passes = c.passes(0);
            let e = estimate_stages(&c.stages, &passes, a, b, Fit::Resize)?;
            if let Some(c) = self.candidate(Route::Network, e.a_to_b, a, &scorer, &mut notes) {
                candidates.push(c);
                let (h, passes) = self.refine_all(a, b, &e.a_to_b, &self.scales).unwrap_or_else(|err| {
                    notes.push(format!("refinement of the network start failed: {err}"));
                    (e.a_to_b, Vec::new())
                });
                if !passes.is_empty() {
                    candidates.extend(self.candidate(Route::NetworkRefined, h, a, &scorer, &mut notes));
                    refined_by.push((Route::NetworkRefined, passes));
                }
            }
        }
        let best =
            candidates.iter().max_by(|x, y| x.score.correlation.total_cmp(&y.score.correlation)).cloned().ok_or_else(
                || {
                    Error::Config(format!(
                        "no estimate: {}",
                        classical_failure.clone().unwrap_or_else(|| "the classical route found nothing".into())
                    ))
                },
            )?;
        let best = prefer_refined(best, &candidates, classical_fit.as_ref(), &refined_by, &mut notes);
        let refinements = refined_by.into_iter().find(|(r, _)| *r == best.route).map(|(_, p)| p).unwrap_or_default();
        let (trusted, reason) = verdict(&best, flat, classical_fit.as_ref(), &refinements);
        Ok(Alignment {
            a_to_b: best.a_to_b,
            route: best.route,
            trusted,
            reason,
            classical: classical_fit,
            classical_failure,
            refinements,
            candidates,
            notes,
        })
    }

    /// The candidate, scored; None (with a note saying why) when the estimate is degenerate: it
    /// cannot be inverted or normalised, or it folds A's outline or shrinks or grows it more than
    /// a hundredfold (no photograph pair does that).
    fn candidate(
        &self,
        route: Route,
        a_to_b: Homography,
        a: &GrayImage,
        scorer: &score::Scorer,
        notes: &mut Vec<String>,
    ) -> Option<Candidate> {
        let scored = (|| -> Result<Candidate> {
            let h = a_to_b.normalized_h33()?;
            if let Some(why) = score::degenerate(&h, a.width, a.height) {
                return Err(Error::Config(why));
            }
            Ok(Candidate { route, a_to_b: h, score: scorer.score(&h)? })
        })();
        match scored {
            Ok(c) => Some(c),
            Err(e) => {
                notes.push(format!("{} estimate dropped: {e}", route.name()));
                None
            }
        }
    }
}

/// The refined classical estimate in place of the unrefined one when the feature matches'
/// localisation is the poorer: their inliers' RMS residual above [`RMS_RATIO`] times the
/// refinement tiles' (blur and noise move blob and corner centres; the network, trained on
/// such pairs, is less hurt), and the refined warp's score within [`SCORE_SLACK`] of the
/// unrefined one's (the gradient score cannot tell sub-pixel differences apart when one image
/// is blurred). Any other best candidate is kept.
fn prefer_refined(
    best: Candidate,
    candidates: &[Candidate],
    classical: Option<&ClassicalFit>,
    refined_by: &[(Route, Vec<Refined>)],
    notes: &mut Vec<String>,
) -> Candidate {
    if best.route != Route::Classical {
        return best;
    }
    let refined = candidates.iter().find(|c| c.route == Route::ClassicalRefined);
    let pass = refined_by.iter().find(|(r, _)| *r == Route::ClassicalRefined).and_then(|(_, p)| p.last());
    match (refined, pass, classical) {
        (Some(r), Some(pass), Some(fit))
            if fit.rms > RMS_RATIO * pass.rms && r.score.correlation >= best.score.correlation - SCORE_SLACK =>
        {
            notes.push(format!(
                "features+refine chosen over features (gradient correlation {:.4} vs {:.4}): the feature inliers' RMS residual {:.2} px is above {RMS_RATIO} x the refinement tiles' {:.2} px",
                r.score.correlation, best.score.correlation, fit.rms, pass.rms
            ));
            r.clone()
        }
        _ => best,
    }
}

/// An error naming the image when A or B has a side below [`MIN_SIDE`] (what
/// [`Aligner::estimate`] refuses first).
pub fn check_sides(a: &GrayImage, b: &GrayImage) -> Result<()> {
    for (name, img) in [("A", a), ("B", b)] {
        if img.width < MIN_SIDE || img.height < MIN_SIDE {
            return Err(Error::Config(format!(
                "image {name} is {}x{}; both sides must be at least {MIN_SIDE} px",
                img.width, img.height
            )));
        }
    }
    Ok(())
}

/// Whether an estimate can be trusted, and why.
fn verdict(
    best: &Candidate,
    flat: Option<&str>,
    classical: Option<&ClassicalFit>,
    refinements: &[Refined],
) -> (bool, String) {
    let s = &best.score;
    if let Some(name) = flat {
        return (false, format!("image {name} is flat (no texture to align)"));
    }
    if s.overlap < MIN_OVERLAP {
        return (
            false,
            format!("A covers {:.0}% of B under the estimate: the images do not overlap", 100.0 * s.overlap),
        );
    }
    if s.correlation < MIN_SCORE {
        return (
            false,
            format!("A warped by the estimate matches B poorly (gradient correlation {:.2})", s.correlation),
        );
    }
    let inliers = classical.map_or(0, |c| c.inliers);
    let refined_ok = refinements.last().is_some_and(|r| r.inliers >= 16);
    match best.route {
        Route::Classical | Route::ClassicalRefined if inliers >= MIN_INLIERS => (
            true,
            format!(
                "{inliers} feature inliers ({}); gradient correlation {:.2} over {:.0}% of B",
                classical.map_or("", |c| c.detectors),
                s.correlation,
                100.0 * s.overlap
            ),
        ),
        _ if refined_ok => (
            true,
            format!(
                "refinement: {} of {} tile corners agree; gradient correlation {:.2} over {:.0}% of B",
                refinements.last().unwrap().inliers,
                4 * refinements.last().unwrap().tiles,
                s.correlation,
                100.0 * s.overlap
            ),
        ),
        _ => (
            false,
            format!("too little evidence: {inliers} feature inliers (need {MIN_INLIERS}) and no refinement fit"),
        ),
    }
}

/// A grey image as 8-bit levels (what the feature detector reads).
pub fn to_gray8(img: &GrayImage) -> Gray8 {
    let data = img.data.iter().map(|&v| crate::image_io::to_u8(v)).collect();
    Gray8::new(img.width, img.height, data).expect("a GrayImage holds width x height pixels")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn candidate(route: Route, shift: f64, correlation: f64) -> Candidate {
        Candidate {
            route,
            a_to_b: Homography([1.0, 0.0, shift, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
            score: score::Match { correlation, overlap: 0.9 },
        }
    }

    fn choose(fit_rms: f64, tile_rms: f64, classical: f64, refined: f64) -> (Route, Vec<String>) {
        let c = candidate(Route::Classical, 0.0, classical);
        let r = candidate(Route::ClassicalRefined, 0.5, refined);
        let fit = ClassicalFit { a_to_b: c.a_to_b, detectors: "dog", matches: 300, inliers: 200, rms: fit_rms };
        let pass = Refined { a_to_b: r.a_to_b, tiles: 40, inliers: 150, rms: tile_rms };
        let best = if classical >= refined { c.clone() } else { r.clone() };
        let mut notes = Vec::new();
        let chosen = prefer_refined(best, &[c, r], Some(&fit), &[(Route::ClassicalRefined, vec![pass])], &mut notes);
        (chosen.route, notes)
    }

    #[test]
    fn the_refined_estimate_wins_when_the_features_localise_worse() {
        // Blurred pair: features' residual 1.5 px against the tiles' 0.9, scores 0.01 apart.
        let (route, notes) = choose(1.5, 0.9, 0.57, 0.56);
        assert_eq!(route, Route::ClassicalRefined);
        assert!(notes[0].contains("1.50 px") && notes[0].contains("0.90 px"), "{notes:?}");
        // Sharp pair: features' residual below the tiles'.
        assert_eq!(choose(0.4, 0.7, 0.95, 0.94).0, Route::Classical);
        // Just under the ratio.
        assert_eq!(choose(1.24 * 0.8, 0.8, 0.6, 0.59).0, Route::Classical);
        // The refined warp matches B clearly worse: the score decides.
        assert_eq!(choose(1.5, 0.9, 0.60, 0.55).0, Route::Classical);
        // The refined one scored best anyway.
        assert_eq!(choose(0.4, 0.7, 0.5, 0.6).0, Route::ClassicalRefined);
    }

    #[test]
    fn a_network_route_is_never_swapped() {
        let n = candidate(Route::Network, 3.0, 0.7);
        let fit = ClassicalFit { a_to_b: n.a_to_b, detectors: "orb", matches: 9, inliers: 5, rms: 2.0 };
        let mut notes = Vec::new();
        let chosen = prefer_refined(n.clone(), &[n], Some(&fit), &[], &mut notes);
        assert_eq!(chosen.route, Route::Network);
        assert!(notes.is_empty());
    }
}
