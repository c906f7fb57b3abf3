//! `homnet generate` and `homnet export-pairs`: fixed sets of pairs.

use super::{load_images, progress_bar, write_file};
use crate::data::{augment::Augment, dataset, PairGenerator, Preset};
use crate::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// `homnet generate`: a fixed data set of pairs.
pub fn generate(
    images: &[PathBuf],
    preset: &str,
    pairs: Option<usize>,
    seed: u64,
    out: &std::path::Path,
    augment: Augment,
) -> Result<()> {
    let preset = Preset::by_name(preset)?;
    let n = match pairs {
        Some(n) if n == 0 || n > crate::limits::MAX_PAIRS => {
            return Err(Error::Usage(format!(
                "the number of pairs must be in 1..={}, got {n}",
                crate::limits::MAX_PAIRS
            )))
        }
        Some(n) => n,
        None if preset.pairs == 0 => {
            return Err(Error::Usage(format!("preset '{}' has no default size: give --pairs", preset.name)))
        }
        None => preset.pairs,
    };
    let (imgs, report) = load_images(images, &preset)?;
    let gen = PairGenerator::new(imgs, preset, seed, augment.clone())?;
    let mut extra = BTreeMap::new();
    extra.insert("sources".to_string(), report.loaded.len().to_string());
    extra.insert("source_hash".to_string(), dataset::source_hash(&report.loaded));
    extra.insert("augment".to_string(), format!("{augment:?}"));
    let bar = progress_bar(n as u64, "{spinner} generating [{bar:40}] {pos}/{len} pairs, {per_sec}, ETA {eta}");
    let t = std::time::Instant::now();
    dataset::write_dataset(out, &gen, n, &extra, &|done| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    eprintln!("homnet: wrote {n} pairs to {} in {:.1} s", out.display(), t.elapsed().as_secs_f64());
    Ok(())
}

/// `homnet export-pairs`: pairs for the firmware (u32 LE count, then per pair A and B as P x P u8
/// pixels), cut with the training geometry.
pub fn export_pairs(images: &[PathBuf], pairs: usize, seed: u64, out: &std::path::Path) -> Result<()> {
    if pairs == 0 || pairs > 1000 {
        return Err(Error::Usage(format!("--pairs must be in 1..=1000, got {pairs}")));
    }
    let (imgs, _) = load_images(images, &Preset::PAPER_TRAIN)?;
    let gen = PairGenerator::new(imgs, Preset::PAPER_TRAIN, seed, Augment::default())?;
    let mut bytes = (pairs as u32).to_le_bytes().to_vec();
    for p in gen.batch(0, pairs)? {
        bytes.extend(p.a.iter().chain(&p.b).map(|&v| crate::image_io::to_u8(v)));
    }
    write_file(out, &bytes)?;
    eprintln!("homnet: wrote {pairs} pairs to {}", out.display());
    Ok(())
}
