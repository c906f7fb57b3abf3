//! Weights trained outside homnet (a PyTorch module's `state_dict`, through the Python package's
//! `homnet.torch.export`) written as a `homnet-weights/2` file that every homnet engine, the
//! quantiser and the firmware read as they read a homnet-trained one.
//!
//! Nothing is taken on trust: the network is built from the configuration given, and every one
//! of its parameters and running statistics must be present under its name with its shape and
//! finite values (running variances non-negative); a tensor the network does not have is refused
//! by name, so a misnamed layer cannot be dropped silently. The file is written by the trainer's
//! own writer (atomically, sealed with the checksum).

use crate::checkpoint::{self, TensorFile};
use crate::error::{Error, Result};
use homnet_core::autodiff::ParamStore;
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::Tensor;
use std::collections::BTreeMap;
use std::path::Path;

/// What the imported weights are: the network, its head and the label scale it was trained with.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// The network (from a preset or a `config` JSON as weights files carry it).
    pub config: NetConfig,
    /// `"regression"` or `"classification/N"` (N bins per coordinate).
    pub head: String,
    /// The rho of the training pairs (offsets in [-rho, rho]).
    pub rho: f32,
    /// Regression head: pixels per output unit (1: the network regresses pixels).
    pub target_scale: f32,
}

/// Checks `tensors` against the network `what` describes and writes them to `path` as a
/// `homnet-weights/2` file; `provenance` adds metadata (where the weights came from). Returns
/// the number of tensors written.
pub fn write_imported(
    path: &Path,
    what: &Imported,
    tensors: BTreeMap<String, Tensor>,
    provenance: &BTreeMap<String, String>,
) -> Result<usize> {
    let bad = |detail: String| Error::Config(format!("weights to import: {detail}"));
    let cfg = what.config;
    match what.head.as_str() {
        "regression" if cfg.outputs == 8 => {}
        "regression" => return Err(bad(format!("a regression head has 8 outputs, the network has {}", cfg.outputs))),
        h if h.starts_with("classification/") => {
            let bins: usize = h["classification/".len()..]
                .parse()
                .ok()
                .filter(|&b| b >= 2)
                .ok_or_else(|| bad(format!("head '{h}': expected classification/N with N >= 2 bins")))?;
            if cfg.outputs != 8 * bins {
                return Err(bad(format!("head '{h}' needs {} outputs, the network has {}", 8 * bins, cfg.outputs)));
            }
        }
        other => return Err(bad(format!("head '{other}': expected regression or classification/N"))),
    }
    if !(what.rho > 0.0 && what.rho.is_finite()) {
        return Err(bad(format!("rho must be positive and finite, got {}", what.rho)));
    }
    if !(what.target_scale > 0.0 && what.target_scale.is_finite()) {
        return Err(bad(format!("target_scale must be positive and finite, got {}", what.target_scale)));
    }
    let mut store = ParamStore::new();
    let mut net = HomographyNet::new(cfg, &mut store, &mut homnet_core::Rng::new(0))?;
    let expected: Vec<String> = checkpoint::model_tensors(&net, &store).into_iter().map(|(n, _, _)| n).collect();
    let unknown: Vec<&str> = tensors.keys().filter(|k| !expected.contains(k)).map(String::as_str).collect();
    if !unknown.is_empty() {
        return Err(bad(format!(
            "the network has no tensor named {} (it has {} tensors, e.g. {})",
            unknown.join(", "),
            expected.len(),
            expected.iter().take(3).cloned().collect::<Vec<_>>().join(", ")
        )));
    }
    for (name, t) in &tensors {
        if let Some(i) = t.data().iter().position(|v| !v.is_finite()) {
            return Err(bad(format!("tensor '{name}' holds {} at flat index {i}", t.data()[i])));
        }
        if name.ends_with(".running_var") && t.data().iter().any(|&v| v < 0.0) {
            return Err(bad(format!("tensor '{name}' holds a negative variance")));
        }
    }
    let file = TensorFile { tensors, metadata: BTreeMap::new() };
    checkpoint::load_model_tensors(Path::new("(weights to import)"), &file, &mut net, &mut store)?;
    let mut meta = provenance.clone();
    meta.insert("format".into(), checkpoint::WEIGHTS_FORMAT.into());
    meta.insert("config".into(), checkpoint::config_json(&cfg));
    meta.insert("head".into(), what.head.clone());
    meta.insert("rho".into(), what.rho.to_string());
    meta.insert("target_scale".into(), what.target_scale.to_string());
    meta.insert("program".into(), format!("homnet {}", env!("CARGO_PKG_VERSION")));
    let out = checkpoint::model_tensors(&net, &store);
    checkpoint::write_tensors(path, &out, &meta)?;
    Ok(out.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn compact_tensors() -> BTreeMap<String, Tensor> {
        let (net, store) = {
            let mut store = ParamStore::new();
            let net = HomographyNet::new(NetConfig::compact(), &mut store, &mut homnet_core::Rng::new(3)).unwrap();
            (net, store)
        };
        checkpoint::model_tensors(&net, &store)
            .into_iter()
            .map(|(n, s, d)| (n, Tensor::new(&s, d.to_vec()).unwrap()))
            .collect()
    }

    fn what() -> Imported {
        Imported { config: NetConfig::compact(), head: "regression".into(), rho: 32.0, target_scale: 1.0 }
    }

    #[test]
    fn a_complete_state_is_written_and_read_back_unchanged() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let tensors = compact_tensors();
        let n = write_imported(&path, &what(), tensors.clone(), &BTreeMap::new()).unwrap();
        assert_eq!(n, tensors.len());
        let back = checkpoint::read_tensors(&path, checkpoint::WEIGHTS_FORMAT).unwrap();
        assert_eq!(back.tensors, tensors);
        assert_eq!(back.metadata["head"], "regression");
        crate::predict::load_model(&path).unwrap();
    }

    #[test]
    fn missing_unknown_misshapen_and_non_finite_tensors_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let err = |t: BTreeMap<String, Tensor>, w: &Imported| {
            write_imported(&path, w, t, &BTreeMap::new()).unwrap_err().to_string()
        };
        let mut t = compact_tensors();
        t.remove("bn3.running_var");
        assert!(err(t, &what()).contains("bn3.running_var"));
        let mut t = compact_tensors();
        t.insert("conv9.weight".into(), Tensor::new(&[1], vec![0.0]).unwrap());
        assert!(err(t, &what()).contains("conv9.weight"));
        let mut t = compact_tensors();
        t.insert("fc2.bias".into(), Tensor::new(&[9], vec![0.0; 9]).unwrap());
        assert!(err(t, &what()).contains("fc2.bias"));
        let mut t = compact_tensors();
        t.get_mut("fc1.weight").unwrap().data_mut()[5] = f32::NAN;
        assert!(err(t, &what()).contains("fc1.weight"));
        let e = err(compact_tensors(), &Imported { head: "classification/21".into(), ..what() });
        assert!(e.contains("168 outputs"), "{e}");
        assert!(err(compact_tensors(), &Imported { rho: 0.0, ..what() }).contains("rho"));
        assert!(!path.exists(), "nothing written for refused weights");
    }
}
