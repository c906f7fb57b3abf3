//! Real image pairs with ground truth in the Oxford / HPatches layout: a scene folder holds
//! img1.*, ..., imgN.* and H1to2p, ..., H1toNp (3x3 text, x_N ~ H x_1). Every (1, n) pair is
//! scored by the corner error of image 1's own four corners, and the HPatches-style
//! correctness: the share of pairs whose corner error is at most 1, 3 and 5 px.

use crate::data::{load_image, GrayImage};
use crate::error::{Error, Result};
use crate::estimate::{corner_error, estimate_pair, read_homography, Fit};
use crate::eval::orb;
use crate::eval::Model;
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
    /// Mean corner error of image 1's corners, pixels.
    pub error: f64,
}

/// A method over all pairs: per pair errors, the mean, and correctness at 1, 3, 5 px.
#[derive(Debug, Clone, PartialEq)]
pub struct RealScore {
    /// The method.
    pub name: String,
    /// Per pair.
    pub pairs: Vec<PairResult>,
    /// Mean corner error over the pairs.
    pub mean: f64,
    /// Share of pairs within each of `THRESHOLDS`.
    pub correct: [f64; 3],
}

/// Corner-error thresholds (pixels) of the 'correct' shares.
pub const THRESHOLDS: [f64; 3] = [1.0, 3.0, 5.0];

fn summarise(name: &str, pairs: Vec<PairResult>) -> RealScore {
    let n = pairs.len().max(1) as f64;
    let mean = pairs.iter().map(|p| p.error).sum::<f64>() / n;
    let correct = THRESHOLDS.map(|t| pairs.iter().filter(|p| p.error <= t).count() as f64 / n);
    RealScore { name: name.into(), pairs, mean, correct }
}

fn to_gray8(img: &GrayImage) -> orb::Gray8 {
    orb::Gray8::new(img.width, img.height, img.to_u8()).expect("sizes agree")
}

/// Scores the model (if any), the identity and, if asked, ORB + RANSAC on every pair.
pub fn evaluate(pairs: &[RealPair], mut model: Option<&mut Model>, orb_baseline: bool) -> Result<Vec<RealScore>> {
    let (mut net, mut id, mut orb_r) = (Vec::new(), Vec::new(), Vec::new());
    let identity = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    for p in pairs {
        let a = load_image(&p.a)?;
        let b = load_image(&p.b)?;
        let result = |h: &Homography| -> Result<PairResult> {
            let error = corner_error(h, &p.truth, a.width, a.height).unwrap_or(f64::INFINITY);
            Ok(PairResult { scene: p.scene.clone(), n: p.n, error })
        };
        if let Some(m) = model.as_deref_mut() {
            let e = estimate_pair(m, &a, &b, Fit::Resize, 0)?;
            net.push(result(&e.a_to_b)?);
        }
        id.push(result(&identity)?);
        if orb_baseline {
            let fit = orb::estimate_a_to_b(
                &to_gray8(&a),
                &to_gray8(&b),
                &orb::OrbParams::default(),
                25,
                &RansacParams::default(),
            );
            orb_r.push(result(&fit.map(|f| f.h).unwrap_or(identity))?);
        }
    }
    let mut out = Vec::new();
    if let Some(m) = model {
        out.push(summarise(if m.bins.is_some() { "classification" } else { "regression" }, net));
    }
    out.push(summarise("identity", id));
    if orb_baseline {
        out.push(summarise("orb", orb_r));
    }
    Ok(out)
}
