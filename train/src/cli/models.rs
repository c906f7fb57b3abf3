//! `homnet quantize`, `homnet random-model` and `homnet demo`.

use super::{thread_pool, write_file};
use crate::error::Result;
use std::path::{Path, PathBuf};

/// `homnet demo`: the bundled images, model and cascade unless given otherwise.
pub fn demo(
    images: Option<PathBuf>,
    model: Option<PathBuf>,
    stage: Vec<PathBuf>,
    out: PathBuf,
    pairs: usize,
    seed: u64,
    threads: Option<usize>,
) -> Result<()> {
    use crate::bundled;
    let find = |given: Option<PathBuf>, rel: &str| match given {
        Some(p) => Ok(p),
        None => bundled::find(rel),
    };
    // The bundled cascade's later stages, and the board cascade beside it, go with the bundled
    // model only.
    let (stages, board) = match (&model, stage.is_empty()) {
        (None, true) => (bundled::later_stages(), bundled::board_stages().unwrap_or_default()),
        _ => (stage, Vec::new()),
    };
    let opts = crate::demo::DemoOptions {
        images: find(images, bundled::IMAGES)?,
        model: find(model, bundled::MODEL)?,
        stages,
        board,
        out,
        pairs,
        seed,
        pictures: 4,
    };
    let start = std::time::Instant::now();
    let scores = thread_pool(threads)?.install(|| crate::demo::run(&opts, &|m| eprintln!("homnet demo: {m}")))?;
    super::eval::print_scores(&scores);
    eprintln!(
        "homnet demo: wrote {}/report.md, mace.png and pictures in {:.1} s",
        opts.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// `homnet quantize`: an int8 file from an f32 one and calibration pairs.
pub fn quantize(
    model: &Path,
    calib_images: &[PathBuf],
    calib_pairs: usize,
    seed: u64,
    stage_of: &[PathBuf],
    equalise: bool,
    out: &Path,
) -> Result<()> {
    let r = crate::quantize::quantize_file(model, calib_images, calib_pairs, seed, stage_of, equalise, out)?;
    for s in &r.equalised {
        let layers =
            if s.first == s.last { format!("layer {}", s.first) } else { format!("layers {}-{}", s.first, s.last) };
        eprintln!(
            "homnet: equalised {layers} channel {}: its maximum {:.1}x its tensor's 0.9-quantile channel's, divided by {}",
            s.channel,
            s.ratio * homnet_core::quant::equalise::OUTLIER_FACTOR,
            s.factor
        );
    }
    eprintln!(
        "homnet: calibrated on {} pairs; activation maxima per layer {:?}",
        r.calibration_pairs,
        r.maxima.iter().map(|m| (m * 1000.0).round() / 1000.0).collect::<Vec<_>>()
    );
    eprintln!("homnet: wrote {} ({} bytes)", out.display(), r.bytes);
    Ok(())
}

/// `homnet random-model`: an untrained weights file (its metadata says `trained: no`, so it is
/// never mistaken for a trained model).
pub fn random_model(preset: &str, seed: u64, out: &Path) -> Result<()> {
    let cfg = homnet_core::model::NetConfig::by_name(preset)?;
    let bytes = crate::bench::random_weights(&cfg, seed)?;
    write_file(out, &bytes)?;
    eprintln!("homnet: wrote an untrained {preset} model to {} (head: regression, rho 32)", out.display());
    Ok(())
}
