//! `homnet estimate`: one pair of images, printed as a matrix and offsets or as JSON, optionally
//! drawn.

use crate::data;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The `--fit` names.
pub fn parse_fit(fit: &str) -> Result<crate::predict::estimate::Fit> {
    match fit {
        "resize" => Ok(crate::predict::estimate::Fit::Resize),
        "center-crop" => Ok(crate::predict::estimate::Fit::CenterCrop),
        other => Err(Error::Usage(format!("unknown --fit '{other}' (resize, center-crop)"))),
    }
}

/// A and B side by side, A's outline mapped into B by each homography (A -> B).
pub fn draw_pair(
    a: &data::GrayImage,
    b: &data::GrayImage,
    quads: &[(&homnet_core::geometry::Homography, [u8; 3])],
    probabilities: Option<(&[f32], usize)>,
    path: &Path,
) -> Result<()> {
    use crate::viz::{corner_distribution, Canvas};
    let gap = 12;
    let mut c = Canvas::side_by_side(&[a, b], gap);
    let (w, h) = (a.width as f64, a.height as f64);
    let outline = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    for (hm, color) in quads {
        let mapped: Vec<[f64; 2]> = outline.iter().filter_map(|p| hm.apply(*p).ok()).collect();
        if let Ok(q) = <[[f64; 2]; 4]>::try_from(mapped) {
            c.quad(&q, (a.width + gap) as f64, *color);
        }
    }
    if let Some((probs, bins)) = probabilities {
        let cell = 4;
        let side = bins * cell;
        let top = c.height + 10;
        c.extend_down(side + 20);
        for k in 0..4 {
            c.heat_map(&corner_distribution(probs, bins, k), bins, 10 + k * (side + 16), top, cell);
        }
    }
    c.save_png(path)
}

/// `--viz`: the estimate's outline (green) and the truth's (blue) if given, said on stderr.
fn draw_estimate(
    a: &data::GrayImage,
    b: &data::GrayImage,
    est: &homnet_core::geometry::Homography,
    truth: Option<&homnet_core::geometry::Homography>,
    probabilities: Option<(&[f32], usize)>,
    path: &Path,
) -> Result<()> {
    let mut quads = vec![(est, crate::viz::GREEN)];
    quads.extend(truth.map(|t| (t, crate::viz::BLUE)));
    draw_pair(a, b, &quads, probabilities, path)?;
    eprintln!("homnet: wrote {}", path.display());
    Ok(())
}

/// The A -> B matrix as `estimate` prints it.
fn print_matrix(h: &homnet_core::geometry::Homography) {
    println!("H (A -> B, row-major, h33 = 1):");
    for r in 0..3 {
        println!("  {:>14.6e} {:>14.6e} {:>14.6e}", h.0[3 * r], h.0[3 * r + 1], h.0[3 * r + 2]);
    }
}

/// `homnet estimate`'s options beyond the model and the two images.
#[derive(Debug, Clone)]
pub struct Options {
    /// Print JSON instead of the table.
    pub json: bool,
    /// Draw the pair with the estimated (and true) outline here.
    pub viz: Option<PathBuf>,
    /// Ground-truth homography file (9 numbers, row-major).
    pub gt: Option<PathBuf>,
    /// "resize" or "center-crop".
    pub fit: String,
    /// Extra passes of the last stage.
    pub refine: usize,
    /// Symmetry variants averaged (1: the pair as given).
    pub symmetries: usize,
    /// Accept A and B of different sizes.
    pub allow_different_sizes: bool,
}

/// `homnet estimate`: the homography from A to B by a model or a cascade.
pub fn estimate(model: &Path, stages: &[PathBuf], a: &Path, b: &Path, opts: &Options) -> Result<()> {
    use crate::predict::estimate as est;
    let fit = parse_fit(&opts.fit)?;
    let variants =
        crate::symmetry::Variant::first(opts.symmetries).map_err(|e| Error::Usage(format!("--symmetries: {e}")))?;
    let ia = data::load_image(a)?;
    let ib = data::load_image(b)?;
    if (ia.width, ia.height) != (ib.width, ib.height) && !opts.allow_different_sizes {
        return Err(Error::Usage(format!(
            "{} is {}x{} but {} is {}x{}: give two images of the same size, or --allow-different-sizes",
            a.display(),
            ia.width,
            ia.height,
            b.display(),
            ib.width,
            ib.height
        )));
    }
    let truth = opts.gt.as_deref().map(crate::truth::read_homography).transpose()?;
    let paths: Vec<PathBuf> = std::iter::once(model.to_path_buf()).chain(stages.iter().cloned()).collect();
    let c = crate::predict::cascade::Cascade::load(&paths)?;
    let passes = c.passes(opts.refine);
    let e = est::estimate_stages_averaged(&c.stages, &passes, &ia, &ib, fit, &variants)?;
    let gt_error = truth.as_ref().map(|t| crate::truth::corner_error(&e.a_to_b, t, ia.width, ia.height)).transpose()?;
    if opts.json {
        let mut v = estimate_json(&e);
        if let Some(g) = gt_error {
            v["gt_corner_error"] = serde_json::json!(g);
        }
        println!("{v}");
    } else {
        print_matrix(&e.a_to_b);
        let names = ["top-left", "top-right", "bottom-right", "bottom-left"];
        println!("offsets at A's corners (label convention, px):");
        for (k, n) in names.iter().enumerate() {
            let conf = e.confidence.map(|c| format!("  confidence {:.3}", c[k])).unwrap_or_default();
            println!("  {n:<13} du {:>8.2}  dv {:>8.2}{conf}", e.offsets[2 * k], e.offsets[2 * k + 1]);
        }
        if let Some(g) = gt_error {
            println!("corner error against the ground truth: {g:.2} px");
        }
    }
    if let Some(path) = opts.viz.as_deref() {
        let probs = e.probabilities.as_deref().zip(c.stages[0].bins.map(|b| b.count));
        draw_estimate(&ia, &ib, &e.a_to_b, truth.as_ref(), probs, path)?;
    }
    Ok(())
}

/// A model's or cascade's estimate as `homnet estimate --model ... --json` prints it: the A -> B
/// matrix (row-major), the offsets at A's corners, and the corners' confidences where the head
/// gives them (the Python package returns the same).
pub fn estimate_json(e: &crate::predict::estimate::Estimate) -> serde_json::Value {
    let mut v = serde_json::json!({"h": e.a_to_b.0, "offsets": e.offsets});
    if let Some(c) = e.confidence {
        v["confidence"] = serde_json::json!(c);
    }
    v
}

/// The default estimator's estimate as JSON: the matrix, the offsets at A's corners, the route,
/// the verdict and its evidence.
pub fn alignment_json(al: &crate::align::Alignment, a: &data::GrayImage) -> Result<serde_json::Value> {
    let b_to_a = al.a_to_b.inverse()?;
    let (w, h) = (a.width as f64, a.height as f64);
    let mut offsets = Vec::with_capacity(8);
    for c in [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]] {
        let p = b_to_a.apply(c)?;
        offsets.extend([p[0] - c[0], p[1] - c[1]]);
    }
    Ok(serde_json::json!({
        "h": al.a_to_b.0,
        "offsets": offsets,
        "method": "homnet",
        "route": al.route.name(),
        "trusted": al.trusted,
        "reason": al.reason,
        "classical": al.classical.as_ref().map(|c| serde_json::json!({"detectors": c.detectors, "matches": c.matches, "inliers": c.inliers, "rms": c.rms})),
        "classical_failure": al.classical_failure,
        "refinements": al.refinements.iter().map(|r| serde_json::json!({"tiles": r.tiles, "inliers": r.inliers, "rms": r.rms})).collect::<Vec<_>>(),
        "candidates": al.candidates.iter().map(|c| serde_json::json!({"route": c.route.name(), "correlation": c.score.correlation, "overlap": c.score.overlap})).collect::<Vec<_>>(),
        "notes": al.notes,
    }))
}

/// `homnet estimate A B` without `--model`: the default real-pair estimator.
pub fn estimate_default(refiner: Option<&Path>, a: &Path, b: &Path, opts: &Options) -> Result<()> {
    let aligner = crate::align::Aligner::bundled_with(refiner)?;
    let (ia, ib) = (data::load_image(a)?, data::load_image(b)?);
    let al = aligner.estimate(&ia, &ib)?;
    let truth = opts.gt.as_deref().map(crate::truth::read_homography).transpose()?;
    let gt_error =
        truth.as_ref().map(|t| crate::truth::corner_error(&al.a_to_b, t, ia.width, ia.height)).transpose()?;
    let mut v = alignment_json(&al, &ia)?;
    if let Some(g) = gt_error {
        v["gt_corner_error"] = serde_json::json!(g);
    }
    if opts.json {
        println!("{v}");
    } else {
        print_matrix(&al.a_to_b);
        println!("route: {}", al.route.name());
        match al.trusted {
            true => println!("trusted: {}", al.reason),
            false => println!("NOT TRUSTED: {}", al.reason),
        }
        for n in &al.notes {
            println!("note: {n}");
        }
        if let Some(g) = gt_error {
            println!("corner error against the ground truth: {g:.2} px");
        }
    }
    if let Some(path) = opts.viz.as_deref() {
        draw_estimate(&ia, &ib, &al.a_to_b, truth.as_ref(), None, path)?;
    }
    Ok(())
}

/// `homnet align A B --out DIR`: the default estimate, and the pictures to judge it by.
pub fn align(refiner: Option<&Path>, a: &Path, b: &Path, out: &Path, json: bool) -> Result<()> {
    let aligner = crate::align::Aligner::bundled_with(refiner)?;
    let (ia, ib) = (data::load_image(a)?, data::load_image(b)?);
    let al = aligner.estimate(&ia, &ib)?;
    let v = alignment_json(&al, &ia)?;
    let written = crate::align::pictures::write_alignment(&ia, &ib, &al.a_to_b, out)?;
    let est = out.join("estimate.json");
    super::write_file(&est, serde_json::to_string_pretty(&v).expect("JSON").as_bytes())?;
    if json {
        println!("{v}");
    }
    if !al.trusted {
        eprintln!("homnet: warning: the estimate is NOT TRUSTED: {}", al.reason);
    }
    for p in written.iter().chain([&est]) {
        eprintln!("homnet: wrote {}", p.display());
    }
    Ok(())
}
