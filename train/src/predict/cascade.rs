//! Cascades of HomographyNets (hierarchical estimation, as in Nowruzi et al. 2017): stage 1
//! estimates the homography from A to B; each later stage sees A warped by the estimate so far
//! (black where A has no content) beside B, estimates the residual, and its A'-to-B homography
//! is composed after the estimate. A stage k > 1 is trained on such pairs
//! (`data::residuals`, `homnet train --stage-of`).
//!
//! Every stage file is an ordinary weights file (f32 or int8): a stage alone is a one-stage
//! model. The stages of one cascade must agree on the network input and precision; a file that
//! does not is refused, naming the stage.

use super::model::{load_model, Model};
use crate::error::{Error, Result};
use homnet_core::geometry::{refine, Homography};
use homnet_core::model::heads::push_pair_input;
use homnet_core::Tensor;
use std::path::PathBuf;

/// The stages of a cascade, in order, each loaded from its file.
pub struct Cascade {
    /// The stages' models, stage 1 first.
    pub stages: Vec<Model>,
    /// The files they were loaded from.
    pub paths: Vec<PathBuf>,
}

impl Cascade {
    /// Loads `paths` as stages 1, 2, ...; they must share the network input size, the network
    /// and the precision (f32 or int8) of stage 1.
    pub fn load(paths: &[PathBuf]) -> Result<Cascade> {
        if paths.is_empty() {
            return Err(Error::Config("a cascade needs at least one stage file".into()));
        }
        let mut stages: Vec<Model> = Vec::with_capacity(paths.len());
        for (k, p) in paths.iter().enumerate() {
            let m = load_model(p)?;
            if let Some(first) = stages.first() {
                let stage = |what: String| {
                    Error::Config(format!(
                        "cascade stage {} ({}): {what} (stage 1: {})",
                        k + 1,
                        p.display(),
                        paths[0].display()
                    ))
                };
                if m.config.input != first.config.input {
                    return Err(stage(format!(
                        "its network input is {} px, stage 1's is {} px",
                        m.config.input, first.config.input
                    )));
                }
                if m.config != first.config {
                    return Err(stage(format!("its network {:?} differs from stage 1's {:?}", m.config, first.config)));
                }
                if m.is_int8() != first.is_int8() {
                    let name = |m: &Model| if m.is_int8() { "int8" } else { "f32" };
                    return Err(stage(format!("it is {}, stage 1 is {}", name(&m), name(first))));
                }
            }
            stages.push(m);
        }
        Ok(Cascade { stages, paths: paths.to_vec() })
    }

    /// The network input side.
    pub fn input(&self) -> usize {
        self.stages[0].config.input
    }

    /// The cascade's name in reports: stage 1's name ([`Model::name`], its file's stem), then
    /// each later stage's stem with stage 1's stem taken off its front where it starts with it:
    /// `compact-regression.int8+stage2+stage3` for the bundled int8 cascade. Short enough for a
    /// table column, and two cascades of other files are still told apart.
    pub fn name(&self) -> String {
        let first = self.stages[0].name();
        let base = first.strip_suffix(".int8").unwrap_or(&first).to_string();
        let mut name = first.clone();
        for m in &self.stages[1..] {
            let stem = m.name();
            let stem = stem.strip_suffix(".int8").unwrap_or(&stem);
            let short = stem
                .strip_prefix(base.as_str())
                .map(|s| s.trim_start_matches(['-', '_', '.']))
                .filter(|s| !s.is_empty());
            name.push('+');
            name.push_str(short.unwrap_or(stem));
        }
        name
    }

    /// Stages to run, in order, for `extra` repeats of the last stage (`--refine`).
    pub fn passes(&self, extra: usize) -> Vec<usize> {
        let last = self.stages.len() - 1;
        (0..self.stages.len()).chain(std::iter::repeat_n(last, extra)).collect()
    }

    /// Offsets (pixels of the network input, label convention) for `n` pairs whose
    /// un-normalised inputs `a` and `b` ([n][side * side] each, values in [0, 1]) are given,
    /// running the stages in `passes` order. With one pass this is the stage's own prediction.
    pub fn predict(&self, a: &[f32], b: &[f32], n: usize, passes: &[usize]) -> Result<Vec<[f32; 8]>> {
        predict_stages(&self.stages, a, b, n, passes)
    }
}

/// [`Cascade::predict`] over stages held elsewhere (`passes` index into `stages`).
pub fn predict_stages(stages: &[Model], a: &[f32], b: &[f32], n: usize, passes: &[usize]) -> Result<Vec<[f32; 8]>> {
    let (estimates, last) = run_stages(stages, a, b, n, passes)?;
    if passes.len() <= 1 {
        return Ok(last);
    }
    let (side, rho) = (stages[0].config.input, stages[0].rho as f64);
    estimates
        .iter()
        .map(|h| Ok(refine::estimate_offsets(h.as_ref().expect("at least one pass ran"), side, rho)?))
        .collect()
}

/// The cascade's A-to-B estimates of `n` pairs of network inputs (as [`predict_stages`] runs
/// them, one batch per pass), in input pixels and not clamped: what `estimate_stages`
/// (`crate::predict::estimate`) computes one pair at a time.
pub fn predict_homographies(
    stages: &[Model],
    a: &[f32],
    b: &[f32],
    n: usize,
    passes: &[usize],
) -> Result<Vec<Homography>> {
    let (estimates, _) = run_stages(stages, a, b, n, passes)?;
    estimates.into_iter().map(|h| h.ok_or_else(|| Error::Config("no stage to run".into()))).collect()
}

/// Every pass of the cascade on the batch: the estimates so far and the last pass's outputs.
type StagesRun = (Vec<Option<Homography>>, Vec<[f32; 8]>);

fn run_stages(stages: &[Model], a: &[f32], b: &[f32], n: usize, passes: &[usize]) -> Result<StagesRun> {
    let side = stages[0].config.input;
    let pp = side * side;
    if a.len() != n * pp || b.len() != n * pp {
        return Err(Error::Config(format!(
            "cascade: {} and {} input values for {n} pairs of {side}x{side}",
            a.len(),
            b.len()
        )));
    }
    let mut estimates: Vec<Option<Homography>> = vec![None; n];
    let mut stage_a = vec![0.0f32; pp];
    let mut last = vec![[0.0f32; 8]; n];
    for &stage in passes {
        let mut data = Vec::with_capacity(n * 2 * pp);
        for (j, h) in estimates.iter().enumerate() {
            refine::stage_a(&a[j * pp..(j + 1) * pp], side, h.as_ref(), &mut stage_a)?;
            push_pair_input(&stage_a, &b[j * pp..(j + 1) * pp], &mut data);
        }
        let pred = stages[stage].predict(Tensor::new(&[n, 2, side, side], data)?)?;
        for (h, p) in estimates.iter_mut().zip(&pred) {
            *h = Some(refine::refined(h.as_ref(), p, side)?);
        }
        last = pred;
    }
    Ok((estimates, last))
}
