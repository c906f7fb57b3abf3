//! Cascades of HomographyNets (hierarchical estimation, as in Nowruzi et al. 2017): stage 1
//! estimates the homography from A to B; each later stage sees A warped by the estimate so far
//! (black where A has no content) beside B, estimates the residual, and its A'-to-B homography
//! is composed after the estimate. A stage k > 1 is trained on such pairs
//! (`data::residuals`, `homnet train --stage-of`).
//!
//! Every stage file is an ordinary weights file (f32 or int8): a stage alone is a one-stage
//! model. The stages of one cascade must agree on the network input and precision; a file that
//! does not is refused, naming the stage.

use crate::data::residuals::Residuals;
use crate::data::PairGenerator;
use crate::error::{Error, Result};
use crate::eval::{load_model, Engine, Model};
use homnet_core::geometry::{a_to_b_from_offsets, offsets_from_b_to_a, patch_corners, Homography};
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
                let int8 = |m: &Model| matches!(m.engine, Engine::Int8 { .. });
                if int8(&m) != int8(first) {
                    let name = |m: &Model| if int8(m) { "int8" } else { "f32" };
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

    /// "regression" for one stage; for N > 1 "cascadeN-regression" ("-int8" for int8 stages)
    /// followed by the stage files' names without extension, so two cascades in one report
    /// are told apart: `cascade2-regression(a+b)`.
    pub fn name(&self) -> String {
        match self.stages.len() {
            1 => self.stages[0].name(),
            n => {
                let stems: Vec<String> = self
                    .paths
                    .iter()
                    .map(|p| {
                        let name = crate::provenance::file_name(p);
                        name.strip_suffix(".safetensors").unwrap_or(&name).to_string()
                    })
                    .collect();
                format!("cascade{n}-{}({})", self.stages[0].name(), stems.join("+"))
            }
        }
    }

    /// Stages to run, in order, for `extra` repeats of the last stage (`--refine`).
    pub fn passes(&self, extra: usize) -> Vec<usize> {
        let last = self.stages.len() - 1;
        (0..self.stages.len()).chain(std::iter::repeat_n(last, extra)).collect()
    }

    /// Offsets (pixels of the network input, label convention) for `n` pairs whose
    /// un-normalised inputs `a` and `b` ([n][side * side] each, values in [0, 1]) are given,
    /// running the stages in `passes` order. With one pass this is the stage's own prediction.
    pub fn predict(&mut self, a: &[f32], b: &[f32], n: usize, passes: &[usize]) -> Result<Vec<[f32; 8]>> {
        predict_stages(&mut self.stages, a, b, n, passes)
    }
}

/// [`Cascade::predict`] over stages held elsewhere (`passes` index into `stages`).
pub fn predict_stages(stages: &mut [Model], a: &[f32], b: &[f32], n: usize, passes: &[usize]) -> Result<Vec<[f32; 8]>> {
    let side = stages[0].config.input;
    let pp = side * side;
    if a.len() != n * pp || b.len() != n * pp {
        return Err(Error::Config(format!(
            "cascade: {} and {} input values for {n} pairs of {side}x{side}",
            a.len(),
            b.len()
        )));
    }
    let corners = patch_corners(0.0, 0.0, side as f64);
    let mut estimates: Vec<Option<Homography>> = vec![None; n];
    let mut warped = vec![0.0f32; pp];
    let mut last = vec![[0.0f32; 8]; n];
    for &stage in passes {
        let mut data = Vec::with_capacity(n * 2 * pp);
        for (j, h) in estimates.iter().enumerate() {
            let aj = &a[j * pp..(j + 1) * pp];
            let src: &[f32] = match h {
                None => aj,
                Some(h) => {
                    crate::estimate::warp_a_by_estimate(aj, side, h, &mut warped)?;
                    &warped
                }
            };
            push_pair_input(src, &b[j * pp..(j + 1) * pp], &mut data);
        }
        let pred = stages[stage].predict(Tensor::new(&[n, 2, side, side], data)?)?;
        for (h, p) in estimates.iter_mut().zip(&pred) {
            let step = a_to_b_from_offsets(&corners, &p.map(|v| v as f64))?;
            *h = Some(match h {
                None => step,
                Some(prev) => crate::estimate::compose_refinement(&step, prev)?,
            });
        }
        last = pred;
    }
    if passes.len() <= 1 {
        return Ok(last);
    }
    let rho = stages[0].rho as f64;
    estimates
        .iter()
        .map(|h| {
            let h = h.as_ref().expect("at least one pass ran");
            let d = offsets_from_b_to_a(&h.inverse()?, &corners)?;
            Ok(d.map(|v| if v.is_finite() { v.clamp(-rho, rho) as f32 } else { 0.0 }))
        })
        .collect()
}

/// The cascade's errors (estimate minus truth, network input pixels) on pairs `start ..
/// start + count` of `gen` (whose patches must be the network's input size), for a later
/// stage's training pairs.
pub fn measure_residuals(cascade: &mut Cascade, gen: &PairGenerator, start: u64, count: usize) -> Result<Residuals> {
    let side = cascade.input();
    if gen.preset().patch != side {
        return Err(Error::Config(format!(
            "the earlier stages take {side} px inputs, the training pairs are {} px",
            gen.preset().patch
        )));
    }
    let passes = cascade.passes(0);
    let mut rows = Vec::with_capacity(count);
    for first in (0..count).step_by(64) {
        let n = (count - first).min(64);
        let pairs = gen.batch(start + first as u64, n)?;
        let a: Vec<f32> = pairs.iter().flat_map(|p| p.a.iter().copied()).collect();
        let b: Vec<f32> = pairs.iter().flat_map(|p| p.b.iter().copied()).collect();
        let pred = cascade.predict(&a, &b, n, &passes)?;
        rows.extend(pred.iter().zip(&pairs).map(|(p, q)| std::array::from_fn(|k| p[k] - q.offsets[k])));
    }
    Residuals::new(rows, crate::provenance::describe(&cascade.paths)?)
}

/// The earlier stages' errors for a later stage's pairs: `stage_of` loaded as a cascade and run
/// on `count` plain pairs of `images` with the `preset`'s geometry and `seed` (shared by the
/// trainer and by calibration, so both make the same pairs).
pub fn residuals_after(
    stage_of: &[PathBuf],
    images: std::sync::Arc<Vec<crate::data::GrayImage>>,
    preset: crate::data::Preset,
    seed: u64,
    count: usize,
) -> Result<Residuals> {
    let mut earlier = Cascade::load(stage_of)?;
    let plain = PairGenerator::new(images, preset, seed, Default::default())?;
    measure_residuals(&mut earlier, &plain, 0, count)
}
