//! Real image pairs with ground truth in the Oxford / HPatches layout: a scene folder holds
//! img1.*, ..., imgN.* and H1to2p, ..., H1toNp (3x3 text, x_N ~ H x_1). Every (1, n) pair is
//! scored by the corner error of image 1's own four corners, and the HPatches-style
//! correctness: the share of pairs whose corner error is at most 1, 3 and 5 px.

use crate::data::{load_image, GrayImage};
use crate::error::{Error, Result};
use crate::orb;
use crate::predict::estimate::Fit;
use crate::predict::Model;
use crate::truth::{corner_error, read_homography};
use homnet_core::geometry::{Homography, RansacParams};
use std::path::{Path, PathBuf};

/// One scene's pair (1, n).
#[derive(Debug, Clone)]
pub struct RealPair {
    /// Scene folder name.
    pub scene: String,
    /// The image number N of the pair (img1, imgN).
    pub n: usize,
    /// Image 1.
    pub a: PathBuf,
    /// Image N.
    pub b: PathBuf,
    /// Ground truth: image 1's pixels to image N's.
    pub truth: Homography,
}

fn find_image(dir: &Path, n: usize) -> Option<PathBuf> {
    ["png", "ppm", "pgm", "jpg", "jpeg"].iter().map(|e| dir.join(format!("img{n}.{e}"))).find(|p| p.exists())
}

fn scene_pairs(dir: &Path) -> Result<Vec<RealPair>> {
    let Some(a) = find_image(dir, 1) else { return Ok(Vec::new()) };
    let scene = dir.file_name().and_then(|f| f.to_str()).unwrap_or("scene").to_string();
    let mut out = Vec::new();
    for n in 2..1000 {
        let h = dir.join(format!("H1to{n}p"));
        match (find_image(dir, n), h.exists()) {
            (Some(b), true) => {
                out.push(RealPair { scene: scene.clone(), n, a: a.clone(), b, truth: read_homography(&h)? })
            }
            (None, false) => break,
            (Some(_), false) => {
                return Err(Error::Dataset { path: h, detail: "image exists but its ground truth is missing".into() })
            }
            (None, true) => {
                return Err(Error::Dataset { path: dir.join(format!("img{n}.*")), detail: "missing image".into() })
            }
        }
    }
    Ok(out)
}

/// The pairs under `dir`: the folder itself if it is a scene, else its sub-folders (sorted).
pub fn find_pairs(dir: &Path) -> Result<Vec<RealPair>> {
    let mut pairs = scene_pairs(dir)?;
    if pairs.is_empty() {
        let mut subs: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        for s in subs {
            pairs.extend(scene_pairs(&s)?);
        }
    }
    if pairs.is_empty() {
        return Err(Error::Dataset {
            path: dir.into(),
            detail: "no scene found (expected img1.*, img2.*, H1to2p, ... here or in sub-folders)".into(),
        });
    }
    Ok(pairs)
}

/// A method's result on one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairResult {
    /// Scene.
    pub scene: String,
    /// Image number.
    pub n: usize,
    /// Mean corner error of image 1's corners, pixels (infinite when the method gave none).
    pub error: f64,
    /// The method's own verdict, where it gives one: Some(false) = it said "do not trust this".
    pub trusted: Option<bool>,
}

/// A method over all pairs: per pair errors, the mean, and correctness at 1, 3, 5 px.
#[derive(Debug, Clone, PartialEq)]
pub struct RealScore {
    /// The method.
    pub name: String,
    /// Per pair.
    pub pairs: Vec<PairResult>,
    /// Mean corner error over the pairs (a pair without an estimate counts as the identity's
    /// error, so the mean stays finite and comparable).
    pub mean: f64,
    /// Share of pairs within each of `THRESHOLDS`.
    pub correct: [f64; 3],
    /// Milliseconds per pair (the method's whole run on a pair, both images loaded).
    pub ms_per_pair: f64,
}

/// Corner-error thresholds (pixels) of the 'correct' shares.
pub const THRESHOLDS: [f64; 3] = [1.0, 3.0, 5.0];

/// One method's answer on a pair: an A -> B homography (None: it gave none) and its verdict.
pub type Answer = (Option<Homography>, Option<bool>);

/// Something that estimates real pairs: one or more rows of the report (the default estimator
/// gives its classical route alone and refined as rows of their own beside its choice).
pub trait PairMethod {
    /// The rows' names, in the order `estimate` answers.
    fn names(&self) -> Vec<String>;
    /// One answer per row for the pair (A, B).
    fn estimate(&self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Answer>>;
}

/// The identity: "nothing moved".
pub struct Identity;

impl PairMethod for Identity {
    fn names(&self) -> Vec<String> {
        vec!["identity".into()]
    }
    fn estimate(&self, _: &GrayImage, _: &GrayImage) -> Result<Vec<Answer>> {
        Ok(vec![(Some(IDENTITY), None)])
    }
}

/// The paper's ORB + RANSAC baseline (500 features, cross-checked matches, the best 25, 3 px).
pub struct PaperOrb;

impl PairMethod for PaperOrb {
    fn names(&self) -> Vec<String> {
        vec!["orb".into()]
    }
    fn estimate(&self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Answer>> {
        let fit =
            orb::estimate_a_to_b(&to_gray8(a), &to_gray8(b), &orb::OrbParams::default(), 25, &RansacParams::default());
        Ok(vec![(fit.ok().map(|f| f.h), None)])
    }
}

/// A network or cascade on the whole images resized to its input (the paper's way).
pub struct Network<'a> {
    /// The stages (one for a single network).
    pub stages: &'a [Model],
    /// The row's name.
    pub name: String,
}

impl PairMethod for Network<'_> {
    fn names(&self) -> Vec<String> {
        vec![self.name.clone()]
    }
    fn estimate(&self, a: &GrayImage, b: &GrayImage) -> Result<Vec<Answer>> {
        let passes: Vec<usize> = (0..self.stages.len()).collect();
        let e = crate::predict::estimate::estimate_stages(self.stages, &passes, a, b, Fit::Resize)?;
        Ok(vec![(Some(e.a_to_b), None)])
    }
}

const IDENTITY: Homography = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);

fn summarise(name: &str, pairs: Vec<PairResult>, ms_per_pair: f64) -> RealScore {
    let n = pairs.len().max(1) as f64;
    let mean = pairs.iter().map(|p| p.error).sum::<f64>() / n;
    let correct = THRESHOLDS.map(|t| pairs.iter().filter(|p| p.error <= t).count() as f64 / n);
    RealScore { name: name.into(), pairs, mean, correct, ms_per_pair }
}

fn to_gray8(img: &GrayImage) -> orb::Gray8 {
    orb::Gray8::new(img.width, img.height, img.to_u8()).expect("sizes agree")
}

/// Scores every method on every pair; `progress(k)` after pair k. A method's failure on a pair
/// (an error, no estimate, a corner sent to infinity) scores that pair as the identity would,
/// so one bad pair cannot hide the others; its error is printed to stderr with the pair.
pub fn evaluate(pairs: &[RealPair], methods: &[&dyn PairMethod], progress: &dyn Fn(usize)) -> Result<Vec<RealScore>> {
    let names: Vec<Vec<String>> = methods.iter().map(|m| m.names()).collect();
    let rows = names.iter().map(Vec::len).sum::<usize>();
    let mut results: Vec<Vec<PairResult>> = vec![Vec::with_capacity(pairs.len()); rows];
    let mut seconds = vec![0.0f64; methods.len()];
    for (k, p) in pairs.iter().enumerate() {
        let a = load_image(&p.a)?;
        let b = load_image(&p.b)?;
        let fallback = corner_error(&IDENTITY, &p.truth, a.width, a.height).unwrap_or(f64::INFINITY);
        let mut row = 0;
        for (j, m) in methods.iter().enumerate() {
            let start = std::time::Instant::now();
            let answers = m.estimate(&a, &b).unwrap_or_else(|e| {
                eprintln!("homnet: {} on {} 1-{}: {e}", names[j].join("/"), p.scene, p.n);
                vec![(None, Some(false)); names[j].len()]
            });
            seconds[j] += start.elapsed().as_secs_f64();
            for (h, trusted) in answers {
                let error = h
                    .and_then(|h| corner_error(&h, &p.truth, a.width, a.height).ok())
                    .filter(|e| e.is_finite())
                    .unwrap_or(fallback);
                results[row].push(PairResult { scene: p.scene.clone(), n: p.n, error, trusted });
                row += 1;
            }
        }
        progress(k + 1);
    }
    let mut out = Vec::with_capacity(rows);
    let mut results = results.into_iter();
    for (j, ns) in names.iter().enumerate() {
        let ms = 1e3 * seconds[j] / pairs.len().max(1) as f64;
        for n in ns {
            out.push(summarise(n, results.next().expect("one result list per row"), ms));
        }
    }
    Ok(out)
}

/// One scene's line of [`per_scene`]: (scene, pairs, [per method: mean corner error, share
/// within 3 px]).
pub type SceneRow = (String, usize, Vec<(f64, f64)>);

/// Per scene and method: its [`SceneRow`].
pub fn per_scene(scores: &[RealScore]) -> Vec<SceneRow> {
    let mut scenes: Vec<String> = Vec::new();
    if let Some(first) = scores.first() {
        for p in &first.pairs {
            if !scenes.contains(&p.scene) {
                scenes.push(p.scene.clone());
            }
        }
    }
    scenes
        .into_iter()
        .map(|sc| {
            let per: Vec<(f64, f64)> = scores
                .iter()
                .map(|s| {
                    let e: Vec<f64> = s.pairs.iter().filter(|p| p.scene == sc).map(|p| p.error).collect();
                    let n = e.len().max(1) as f64;
                    (e.iter().sum::<f64>() / n, e.iter().filter(|&&x| x <= 3.0).count() as f64 / n)
                })
                .collect();
            let count = scores.first().map_or(0, |s| s.pairs.iter().filter(|p| p.scene == sc).count());
            (sc, count, per)
        })
        .collect()
}
