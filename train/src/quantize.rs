//! `homnet quantize`: a trained f32 model (the plain or the mobile network) to a `homnet-int8/2`
//! file, activation scales calibrated on pairs cut from real images with the training geometry
//! (`paper-train`, at the model's own patch size and rho). A mobile network's outlier channels
//! are first equalised (`homnet_core::quant::equalise`: the same f32 outputs, one activation
//! scale that fits every channel).

use crate::data::{load_dir, PairGenerator, Preset};
use crate::error::{Error, Result};
use crate::trainer::input_tensor;
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::mobile::MobileF32Model;
use homnet_core::quant::quantize::{calibrate, quantize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What a quantisation run did.
#[derive(Debug)]
pub struct QuantizeReport {
    /// Calibration pairs run.
    pub calibration_pairs: usize,
    /// Largest activation per layer (convs, or for the mobile network each layer's output; then
    /// FC1).
    pub maxima: Vec<f32>,
    /// Size of the int8 file written.
    pub bytes: usize,
    /// The channels equalisation scaled down (mobile networks; empty when none or when off).
    pub equalised: Vec<homnet_core::quant::equalise::Scaled>,
}

/// Quantises `model` (a `homnet-weights/2` file) into `out`. A later cascade stage is
/// calibrated on the pairs it sees (`stage_of`: the earlier stages' files, whose errors are
/// measured on 2,048 pairs as in training; empty for a first stage). `equalise`: a mobile
/// network's outlier channels are scaled down first (the plain network has none to rewrite).
pub fn quantize_file(
    model: &Path,
    calib_images: &[PathBuf],
    pairs: usize,
    seed: u64,
    stage_of: &[PathBuf],
    equalise: bool,
    out: &Path,
) -> Result<QuantizeReport> {
    let bytes = crate::limits::read_limited(model, crate::limits::MAX_WEIGHTS_BYTES)?;
    let bad = |detail: String| Error::Dataset { path: model.into(), detail };
    let file = SafeTensors::parse(&bytes).map_err(|e| bad(e.to_string()))?;
    let config = homnet_core::model::config::parse_net_config(file.meta("config").unwrap_or(""));
    let mobile = config.is_ok_and(|c| c.arch == homnet_core::model::config::Arch::Mobile);
    enum Net {
        Plain(Box<F32Model>),
        Mobile(Box<MobileF32Model>),
    }
    let net = if mobile {
        Net::Mobile(Box::new(MobileF32Model::from_weights_file(&file).map_err(|e| bad(e.to_string()))?))
    } else {
        Net::Plain(Box::new(F32Model::from_weights_file(&file).map_err(|e| bad(e.to_string()))?))
    };
    let input_side = match &net {
        Net::Plain(m) => m.config.input,
        Net::Mobile(m) => m.config.input,
    };
    if pairs == 0 {
        return Err(Error::Config("--calib-pairs must be at least 1".into()));
    }
    // Pairs as the model was trained on: its patch size and its rho (metadata `rho`; the
    // paper's 32 for files without it).
    let rho = file.meta("rho").and_then(|v| v.parse::<f32>().ok()).filter(|r| *r > 0.0 && r.is_finite());
    let preset = Preset { patch: input_side, rho: rho.unwrap_or(Preset::PAPER_TRAIN.rho), ..Preset::PAPER_TRAIN };
    let (images, report) = load_dir(calib_images, preset.width, preset.height)?;
    if images.is_empty() {
        return Err(Error::Config(format!("no calibration images could be read ({} skipped)", report.skipped.len())));
    }
    let images = Arc::new(images);
    let mut gen = PairGenerator::new(images.clone(), preset, seed, Default::default())?;
    if !stage_of.is_empty() {
        let r = crate::data::stage_errors::residuals_after(stage_of, images, preset, seed ^ 0x5E51, 2048)?;
        gen = gen.with_residuals(Arc::new(r));
    }
    let batch = gen.batch(0, pairs)?;
    let p = input_side;
    let x = input_tensor(&batch, p)?;
    let inputs: Vec<Vec<f32>> = x.data().chunks(2 * p * p).map(|c| c.to_vec()).collect();
    let mut meta: Vec<(String, String)> = Vec::new();
    for key in ["head", "rho", "target_scale", "iterations", "train_config"] {
        if let Some(v) = file.meta(key) {
            meta.push((key.to_string(), v.to_string()));
        }
    }
    meta.push(("source_model".into(), crate::provenance::describe(&[model.to_path_buf()])?));
    let kind = if stage_of.is_empty() {
        String::new()
    } else {
        format!(", residual pairs after {}", crate::provenance::describe(stage_of)?)
    };
    meta.push((
        "calibration_pairs".into(),
        format!("{pairs} pairs, seed {seed}, paper-train geometry, rho {}{kind}", preset.rho),
    ));
    meta.push(("program".into(), format!("homnet {}", env!("CARGO_PKG_VERSION"))));
    let (q, maxima, equalised) = match &net {
        Net::Plain(fm) => {
            let maxima = calibrate(fm, &inputs)?;
            (quantize(fm, &maxima, &meta)?, maxima, Vec::new())
        }
        Net::Mobile(mm) => {
            use homnet_core::quant::equalise;
            let (eq, scaled) = if equalise {
                let (m, scaled) = equalise::equalise(mm, &equalise::channel_maxima(mm, &inputs)?)?;
                (std::borrow::Cow::Owned(m), scaled)
            } else {
                (std::borrow::Cow::Borrowed(&**mm), Vec::new())
            };
            let rule = if !equalise {
                "off".to_string()
            } else if scaled.is_empty() {
                "on, no outlier channel".to_string()
            } else {
                let list: Vec<String> = scaled
                    .iter()
                    .map(|s| format!("layers {}-{} channel {} / {}", s.first, s.last, s.channel, s.factor))
                    .collect();
                format!("on: {}", list.join(", "))
            };
            meta.push(("channel_equalisation".into(), rule));
            // Reported as for the plain network: per layer its output, then FC1 (the depthwise
            // outputs' maxima are in the file, as each dw<n>.output_scale * 127).
            let mx = homnet_core::quant::mobile::calibrate(&eq, &inputs)?;
            let q = homnet_core::quant::mobile::quantize(&eq, &mx, &meta)?;
            (q, mx.output.iter().copied().chain([mx.fc1]).collect(), scaled)
        }
    };
    crate::atomic::write_atomically(out, |w, path| {
        use std::io::Write;
        w.write_all(&q).map_err(|e| Error::io(path, e))
    })?;
    Ok(QuantizeReport { calibration_pairs: pairs, maxima, bytes: q.len(), equalised })
}
