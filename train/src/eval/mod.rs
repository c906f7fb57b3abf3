//! The paper's evaluation protocol on a fixed test set (`homnet generate --preset paper-test`):
//! each 256x256 pair is resized to the network's 128x128 input (the same anti-aliasing filter
//! as training images), the network runs in eval mode, and its offsets are multiplied by the
//! resize factor (2). Regression outputs are clipped to the trained range [-rho, rho] (as the
//! paper's ORB baseline clips to [-64, 64]); the classification head cannot leave it. Scored by
//! Mean Average Corner Error against the labels; the identity (all offsets 0) is the trivial
//! baseline.

pub mod real_pairs;

use crate::data::dataset::Dataset;
use crate::data::GrayImage;
use crate::error::{Error, Result};
use crate::orb;
use crate::predict::cascade::{predict_stages, Cascade};
use crate::predict::Model;
use crate::symmetry::{mean_offsets, Variant};
use homnet_core::geometry::mean_corner_error;
use homnet_core::model::heads::u8_to_unit;
use std::path::Path;
use std::time::Instant;

/// Corner-error statistics of one method.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    /// The method's name (model file or baseline).
    pub name: String,
    /// Mean average corner error, pixels.
    pub mace: f64,
    /// Median corner error.
    pub median: f64,
    /// 90th percentile.
    pub p90: f64,
    /// Milliseconds per pair.
    pub ms_per_pair: f64,
    /// Every pair's corner error, in test-set order.
    pub errors: Vec<f64>,
    /// The paper's row this one compares with ("regression", "classification", "orb",
    /// "identity"), for one-pass networks and the baselines.
    pub paper_row: Option<&'static str>,
}

fn score(name: &str, mut errors: Vec<f64>, ms_per_pair: f64) -> Score {
    let mace = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    let mut sorted = errors.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| sorted.get(((sorted.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(f64::NAN);
    let (median, p90) = (q(0.5), q(0.9));
    errors.shrink_to_fit();
    Score { name: name.to_string(), mace, median, p90, ms_per_pair, errors, paper_row: None }
}

/// The identity baseline: offsets 0.
pub fn identity(ds: &Dataset) -> Result<Score> {
    let errors = (0..ds.pairs)
        .map(|i| mean_corner_error(&ds.offsets_of(i).map(|v| v as f64), &[0.0; 8]))
        .collect::<homnet_core::Result<Vec<_>>>()?;
    Ok(Score { paper_row: Some("identity"), ..score("identity", errors, 0.0) })
}

/// The network on the paper's protocol (resize to the input, scale the offsets back).
///
/// `refine` > 0 (beyond the paper): A is warped by the current estimate and the network's
/// residual estimate composed on, that many times (`estimate` module docs).
pub fn network(model: &mut Model, ds: &Dataset, refine: usize, progress: &dyn Fn(usize)) -> Result<Score> {
    let name = if refine > 0 { format!("{}+refine{refine}", model.name()) } else { model.name() };
    let passes: Vec<usize> = vec![0; 1 + refine];
    let row = (refine == 0).then_some(model.head_name());
    let s = stages_score(std::slice::from_mut(model), &passes, &name, ds, &[Variant::IDENTITY], progress)?;
    Ok(Score { paper_row: row, ..s })
}

/// [`network`] or, with `cascade`, [`cascade`], averaged over the first `k` symmetry variants
/// of each pair (`symmetry` module; beyond the paper): named `NAME+symK`, costs k passes.
pub fn averaged(
    stages: &mut [Model],
    passes: &[usize],
    name: &str,
    ds: &Dataset,
    k: usize,
    progress: &dyn Fn(usize),
) -> Result<Score> {
    let variants = Variant::first(k)?;
    stages_score(stages, passes, &format!("{name}+sym{k}"), ds, &variants, progress)
}

/// A cascade on every test pair of `ds` (stages in order, then `refine` more passes of the last).
pub fn cascade(c: &mut Cascade, ds: &Dataset, refine: usize, progress: &dyn Fn(usize)) -> Result<Score> {
    let passes = c.passes(refine);
    let name = if refine > 0 { format!("{}+refine{refine}", c.name()) } else { c.name() };
    stages_score(&mut c.stages, &passes, &name, ds, &[Variant::IDENTITY], progress)
}

fn stages_score(
    stages: &mut [Model],
    passes: &[usize],
    name: &str,
    ds: &Dataset,
    variants: &[Variant],
    progress: &dyn Fn(usize),
) -> Result<Score> {
    let side = stages[0].config.input;
    let scale = ds.patch as f32 / side as f32;
    let mut errors = Vec::with_capacity(ds.pairs);
    let start = Instant::now();
    for first in (0..ds.pairs).step_by(64) {
        let idx: Vec<usize> = (first..(first + 64).min(ds.pairs)).collect();
        let (mut a, mut b) = (Vec::with_capacity(idx.len() * side * side), Vec::with_capacity(idx.len() * side * side));
        for &i in &idx {
            let (pa, pb) = ds.patches_of(i);
            for (patch, out) in [(pa, &mut a), (pb, &mut b)] {
                let g = GrayImage::new(ds.patch, ds.patch, patch.iter().map(|&v| u8_to_unit(v)).collect())?;
                out.extend_from_slice(&g.resized(side, side)?.data);
            }
        }
        let pred = if variants == [Variant::IDENTITY] {
            predict_stages(stages, &a, &b, idx.len(), passes)?
        } else {
            let pp = side * side;
            let mut each = Vec::with_capacity(variants.len());
            for v in variants {
                let (mut va, mut vb) = (Vec::with_capacity(a.len()), Vec::with_capacity(b.len()));
                for j in 0..idx.len() {
                    let (sa, sb) = v.transform_pair(&a[j * pp..(j + 1) * pp], &b[j * pp..(j + 1) * pp]);
                    v.transform_patch(sa, side, &mut va);
                    v.transform_patch(sb, side, &mut vb);
                }
                each.push(predict_stages(stages, &va, &vb, idx.len(), passes)?);
            }
            (0..idx.len())
                .map(|j| mean_offsets(variants, &each.iter().map(|e| e[j]).collect::<Vec<_>>(), side))
                .collect::<Result<Vec<_>>>()?
        };
        for (&i, p) in idx.iter().zip(&pred) {
            let est = p.map(|v| (v * scale) as f64);
            errors.push(mean_corner_error(&ds.offsets_of(i).map(|v| v as f64), &est)?);
        }
        progress(first + idx.len());
    }
    let ms = start.elapsed().as_secs_f64() * 1e3 / ds.pairs.max(1) as f64;
    Ok(score(name, errors, ms))
}

/// The paper's ORB + RANSAC baseline on every test pair (patch A -> patch B at full test
/// resolution): the identity where ORB finds no homography, offsets clipped to [-rho, rho] with
/// rho = P / 4 (64 for the 256 px test patches). Returns the score and how many pairs fell back
/// to the identity.
pub fn orb_baseline(ds: &Dataset, progress: &(dyn Fn(usize) + Sync)) -> Result<(Score, usize)> {
    use homnet_core::geometry::{offsets_from_b_to_a, patch_corners, RansacParams};
    use rayon::prelude::*;
    let p = ds.patch;
    let rho = p as f64 / 4.0;
    let corners = patch_corners(0.0, 0.0, p as f64);
    let done = std::sync::atomic::AtomicUsize::new(0);
    let start = Instant::now();
    let results: Vec<Result<(f64, bool)>> = (0..ds.pairs)
        .into_par_iter()
        .map(|i| {
            let (a, b) = ds.patches_of(i);
            let ga = orb::Gray8::new(p, p, a.to_vec()).expect("patch size checked by the reader");
            let gb = orb::Gray8::new(p, p, b.to_vec()).expect("patch size checked by the reader");
            let fit = orb::estimate_a_to_b(&ga, &gb, &orb::OrbParams::default(), 25, &RansacParams::default());
            // ORB finds A -> B; the label is B -> A (geometry module docs).
            let est = fit.ok().and_then(|f| f.h.inverse().ok()).and_then(|h| offsets_from_b_to_a(&h, &corners).ok());
            let fell_back = est.is_none();
            let est = est.unwrap_or([0.0; 8]).map(|v| if v.is_finite() { v.clamp(-rho, rho) } else { 0.0 });
            let e = mean_corner_error(&ds.offsets_of(i).map(|v| v as f64), &est)?;
            progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
            Ok((e, fell_back))
        })
        .collect();
    let ms = start.elapsed().as_secs_f64() * 1e3 / ds.pairs.max(1) as f64;
    let mut errors = Vec::with_capacity(ds.pairs);
    let mut fallbacks = 0;
    for r in results {
        let (e, f) = r?;
        errors.push(e);
        fallbacks += f as usize;
    }
    Ok((Score { paper_row: Some("orb"), ..score("orb", errors, ms) }, fallbacks))
}

/// The paper's figure for a method of `homnet eval`'s JSON (by its `paper_row`, or for files
/// written before it existed by its name), if it reports one.
fn paper_figure(name: &str, paper_row: Option<&str>) -> Option<f64> {
    let base = paper_row.unwrap_or_else(|| name.trim_end_matches("-int8"));
    match base {
        "regression" => Some(9.2),
        "classification" => Some(24.1),
        "orb" => Some(11.7),
        "identity" => Some(49.1),
        _ => None,
    }
}

/// A markdown table of the methods in a JSON file written by `homnet eval --json`: MACE,
/// median, p90 and time per pair, with the paper's figure where it has one, followed by the
/// command, the test set and the model files (name and CRC-32) the numbers came from.
pub fn results_table(path: &Path) -> Result<String> {
    let bytes = crate::limits::read_limited(path, 1 << 24)?;
    let bad = |detail: String| Error::Dataset { path: path.into(), detail };
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
    let methods = v.get("methods").and_then(|m| m.as_array()).ok_or_else(|| bad("no 'methods' list".into()))?;
    let mut out = String::from(
        "| method | MACE (px) | median | p90 | ms / pair | the paper (MS-COCO) |\n|---|---:|---:|---:|---:|---:|\n",
    );
    for m in methods {
        let name = m.get("name").and_then(|x| x.as_str()).ok_or_else(|| bad("a method without a name".into()))?;
        let num = |k: &str| m.get(k).and_then(|x| x.as_f64()).ok_or_else(|| bad(format!("{name}: no '{k}'")));
        let paper =
            paper_figure(name, m.get("paper_row").and_then(|r| r.as_str())).map_or(String::new(), |p| format!("{p}"));
        out.push_str(&format!(
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {paper} |\n",
            num("mace")?,
            num("median")?,
            num("p90")?,
            num("ms_per_pair")?
        ));
    }
    let field = |k: &str| v.get(k).map(|x| x.to_string()).unwrap_or_else(|| "(not recorded)".into());
    out.push_str(&format!(
        "\n{} pairs of {}; `homnet {}`",
        field("pairs"),
        field("test"),
        v.get("command").and_then(|c| c.as_str()).unwrap_or("(command not recorded)")
    ));
    if let Some(files) = v.get("models").and_then(|m| m.as_array()) {
        let names: Vec<&str> = files.iter().filter_map(|f| f.as_str()).collect();
        out.push_str(&format!("; models: {}", names.join("; ")));
    }
    out.push('\n');
    Ok(out)
}
