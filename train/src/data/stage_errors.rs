//! The earlier stages' measured errors for a later cascade stage's training pairs: the earlier
//! stages run on plain pairs of the training distribution, their estimate minus the truth kept
//! per pair ([`super::residuals::Residuals`], which the generator then samples).

use super::pairs::{PairGenerator, Preset};
use super::residuals::Residuals;
use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use crate::predict::Cascade;
use std::path::PathBuf;
use std::sync::Arc;

/// The cascade's errors (estimate minus truth, network input pixels) on pairs `start ..
/// start + count` of `gen` (whose patches must be the network's input size), for a later
/// stage's training pairs.
pub fn measure_residuals(cascade: &Cascade, gen: &PairGenerator, start: u64, count: usize) -> Result<Residuals> {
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
    images: Arc<Vec<GrayImage>>,
    preset: Preset,
    seed: u64,
    count: usize,
) -> Result<Residuals> {
    let earlier = Cascade::load(stage_of)?;
    let plain = PairGenerator::new(images, preset, seed, Default::default())?;
    measure_residuals(&earlier, &plain, 0, count)
}
