//! A model file read and parsed once: an f32 weights file (or a training checkpoint) becomes
//! the planned f32 engine (`homnet_core::infer::f32`, BatchNorm folded, exact mode: the
//! reference's bits on any CPU and thread count), an int8 file the int8 engine
//! (`homnet_core::infer::int8`), with the head, rho and target scale from the file's metadata.
//! Everything that estimates (eval, the residual pairs of a later stage, `homnet estimate`, the
//! [`crate::estimator::Estimator`], the C ABI) runs a model through [`Model::predict`].

use crate::checkpoint;
use crate::error::{Error, Result};
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::mobile::{MobileF32Model, MobilePlan};
use homnet_core::infer::mobile_int8::MobileInt8Model;
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_core::model::heads::{decode_classification, regression_offset, Bins, Decoded};
use homnet_core::model::NetConfig;
use homnet_core::Tensor;
use std::path::{Path, PathBuf};

/// An int8 model and the file bytes it borrows its weights from, parsed once at load.
pub struct Int8File {
    // Field order matters: `model` borrows from `bytes` and is dropped first.
    model: Int8Model<'static>,
    #[allow(dead_code)] // owned only to keep `model`'s borrow alive
    bytes: Box<[u8]>,
}

impl Int8File {
    /// Parses and validates an int8 file's bytes (checksum, config, every tensor) once.
    pub fn parse(bytes: Vec<u8>) -> homnet_core::Result<Int8File> {
        let bytes = bytes.into_boxed_slice();
        // SAFETY: the slice points into `bytes`' heap allocation, which never moves or changes
        // while this value lives (a boxed slice's buffer stays put when the box moves, and it is
        // never handed out mutably), and `model`, the only borrower, is dropped before `bytes`
        // (declaration order). The 'static lifetime never leaves this type: `model()` shortens
        // it to the borrow of `self`.
        let view: &'static [u8] = unsafe { std::slice::from_raw_parts(bytes.as_ptr(), bytes.len()) };
        let file = SafeTensors::parse(view)?;
        let model = Int8Model::from_file(&file)?;
        Ok(Int8File { model, bytes })
    }

    /// The parsed model, borrowed.
    pub fn model(&self) -> &Int8Model<'_> {
        &self.model
    }
}

/// A mobile int8 model and the file bytes it borrows from (as [`Int8File`]).
pub struct MobileInt8File {
    // Field order matters: `model` borrows from `bytes` and is dropped first.
    model: MobileInt8Model<'static>,
    #[allow(dead_code)] // owned only to keep `model`'s borrow alive
    bytes: Box<[u8]>,
}

impl MobileInt8File {
    /// Parses and validates a mobile int8 file's bytes once.
    pub fn parse(bytes: Vec<u8>) -> homnet_core::Result<MobileInt8File> {
        let bytes = bytes.into_boxed_slice();
        // SAFETY: as in `Int8File::parse`: the boxed slice's buffer never moves or changes while
        // this value lives, `model` is dropped first, and `model()` shortens the lifetime.
        let view: &'static [u8] = unsafe { std::slice::from_raw_parts(bytes.as_ptr(), bytes.len()) };
        let file = SafeTensors::parse(view)?;
        let model = MobileInt8Model::from_file(&file)?;
        Ok(MobileInt8File { model, bytes })
    }

    /// The parsed model, borrowed.
    pub fn model(&self) -> &MobileInt8Model<'_> {
        &self.model
    }
}

/// What runs a model: one engine per precision.
pub enum Engine {
    /// The f32 engine on the file's weights (BatchNorm folded at load).
    F32(Box<F32Model>),
    /// The int8 engine on an int8 file.
    Int8(Box<Int8File>),
    /// The mobile network's f32 engine (`homnet_core::infer::mobile`; BatchNorm folded at load).
    Mobile(Box<MobileF32Model>),
    /// The mobile network's int8 engine (`homnet_core::infer::mobile_int8`) on an int8 file.
    MobileInt8(Box<MobileInt8File>),
}

/// A trained network read from a weights file (f32 `homnet-weights/2`, a `homnet-checkpoint/2`,
/// or int8 `homnet-int8/2`).
pub struct Model {
    /// The architecture.
    pub config: NetConfig,
    /// What runs it.
    pub engine: Engine,
    /// None: regression head; Some: classification bins.
    pub bins: Option<Bins>,
    /// The rho the model was trained with (offsets are predicted in [-rho, rho]).
    pub rho: f32,
    /// Regression head: pixels per output unit (metadata `target_scale`; files without it were
    /// trained on offsets / rho).
    pub target_scale: f32,
    /// The file it was read from.
    pub path: PathBuf,
}

/// The head, rho and target scale from a file's metadata.
fn head_meta(path: &Path, meta: &dyn Fn(&str) -> Option<String>) -> Result<(Option<Bins>, f32, f32)> {
    let bad = |detail: String| Error::Dataset { path: path.into(), detail };
    let rho: f32 = meta("rho")
        .and_then(|v| v.parse().ok())
        .filter(|r: &f32| *r > 0.0 && r.is_finite())
        .ok_or_else(|| bad("metadata 'rho' missing or invalid".into()))?;
    let target_scale: f32 = match meta("target_scale") {
        None => rho,
        Some(v) => v
            .parse()
            .ok()
            .filter(|s: &f32| *s > 0.0 && s.is_finite())
            .ok_or_else(|| bad(format!("metadata 'target_scale' is '{v}'")))?,
    };
    let head = meta("head").unwrap_or_default();
    let bins = match head.as_str() {
        "regression" => None,
        h if h.starts_with("classification/") => {
            let n: usize =
                h["classification/".len()..].parse().map_err(|_| bad(format!("metadata 'head' is '{h}'")))?;
            Some(Bins { count: n, rho })
        }
        other => return Err(bad(format!("metadata 'head' is '{other}', expected regression or classification/N"))),
    };
    Ok((bins, rho, target_scale))
}

/// A checkpoint's head, rho and target scale, as a weights file names them, from its
/// `train_config` (the run's settings).
fn checkpoint_head_meta(
    meta: &std::collections::BTreeMap<String, String>,
) -> std::result::Result<std::collections::BTreeMap<String, String>, String> {
    let text = meta.get("train_config").ok_or("the checkpoint has no metadata 'train_config'")?;
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("metadata 'train_config' is not JSON: {e}"))?;
    let num = |x: &serde_json::Value, what: &str| {
        x.as_f64().map(|f| f.to_string()).ok_or(format!("metadata 'train_config' has no number {what}"))
    };
    let head = match (v["head"]["kind"].as_str(), v["head"]["bins"].as_u64()) {
        (Some("regression"), _) => "regression".to_string(),
        (Some("classification"), Some(b)) => format!("classification/{b}"),
        other => return Err(format!("metadata 'train_config' names the head {other:?}")),
    };
    let mut out = std::collections::BTreeMap::new();
    out.insert("head".to_string(), head);
    out.insert("rho".to_string(), num(&v["data"]["rho"], "data.rho")?);
    out.insert("target_scale".to_string(), num(&v["target_scale"], "target_scale")?);
    Ok(out)
}

/// Reads a model file once: `homnet-weights/2` and `homnet-checkpoint/2` (its weights; the
/// optimiser's state ignored) become the f32 engine, `homnet-int8/2` the int8 engine; the head is
/// checked against the outputs.
pub fn load_model(path: &Path) -> Result<Model> {
    let bytes = crate::limits::read_limited(path, crate::limits::MAX_WEIGHTS_BYTES)?;
    let bad =
        |detail: String| Error::Dataset { path: path.into(), detail: format!("not a valid homnet model: {detail}") };
    // Parsed once here (checksum, offsets, sizes); an int8 file once more by `Int8File`, which
    // keeps the bytes its model borrows.
    let parsed = SafeTensors::parse(&bytes).map_err(|e| bad(e.to_string()))?;
    let format = parsed.meta("format").map(str::to_string);
    let model = if format.as_deref().is_some_and(|t| t.starts_with("homnet-int8/")) {
        let (bins, rho, target_scale) = head_meta(path, &|k| parsed.meta(k).map(str::to_string))?;
        let arch = homnet_core::model::config::parse_net_config(parsed.meta("config").unwrap_or("")).map(|c| c.arch);
        if arch.is_ok_and(|a| a == homnet_core::model::config::Arch::Mobile) {
            drop(parsed);
            let m = MobileInt8File::parse(bytes).map_err(|e| bad(e.to_string()))?;
            let config = m.model().config;
            Model { config, engine: Engine::MobileInt8(Box::new(m)), bins, rho, target_scale, path: path.into() }
        } else {
            drop(parsed);
            let file = Int8File::parse(bytes).map_err(|e| bad(e.to_string()))?;
            let config = file.model().config;
            Model { config, engine: Engine::Int8(Box::new(file)), bins, rho, target_scale, path: path.into() }
        }
    } else {
        let is_checkpoint = format.as_deref() == Some(checkpoint::CHECKPOINT_FORMAT);
        let tag = if is_checkpoint { checkpoint::CHECKPOINT_FORMAT } else { checkpoint::WEIGHTS_FORMAT };
        let file = checkpoint::tensor_file(&parsed, tag).map_err(bad)?;
        drop(parsed);
        let cfg = checkpoint::parse_config(path, file.metadata.get("config").map(String::as_str).unwrap_or(""))?;
        let (bins, rho, target_scale) = if is_checkpoint {
            let train = checkpoint_head_meta(&file.metadata).map_err(bad)?;
            head_meta(path, &|k| train.get(k).cloned())?
        } else {
            head_meta(path, &|k| file.metadata.get(k).cloned())?
        };
        let mut tensor = |name: &str, shape: &[usize]| {
            let t = file.tensors.get(name).ok_or_else(|| homnet_core::Error::InvalidArgument {
                op: "F32Model",
                detail: format!("tensor '{name}' is missing"),
            })?;
            if t.shape() != shape {
                return Err(homnet_core::Error::InvalidArgument {
                    op: "F32Model",
                    detail: format!("tensor '{name}' has shape {:?}, the network needs {shape:?}", t.shape()),
                });
            }
            if let Some(i) = t.data().iter().position(|v| !v.is_finite()) {
                return Err(homnet_core::Error::InvalidArgument {
                    op: "F32Model",
                    detail: format!("tensor '{name}' has {} at {i}", t.data()[i]),
                });
            }
            Ok(t.data().to_vec())
        };
        let engine = if cfg.arch == homnet_core::model::config::Arch::Mobile {
            Engine::Mobile(Box::new(MobileF32Model::from_tensors(cfg, &mut tensor).map_err(|e| bad(e.to_string()))?))
        } else {
            Engine::F32(Box::new(F32Model::from_tensors(cfg, &mut tensor).map_err(|e| bad(e.to_string()))?))
        };
        Model { config: cfg, engine, bins, rho, target_scale, path: path.into() }
    };
    let want = model.bins.map_or(8, |b| 8 * b.count);
    if model.config.outputs != want {
        return Err(bad(format!(
            "the network has {} outputs but the head ({:?}) needs {want}",
            model.config.outputs, model.bins
        )));
    }
    Ok(model)
}

impl Model {
    /// The head's name: "regression" or "classification".
    pub fn head_name(&self) -> &'static str {
        if self.bins.is_some() {
            "classification"
        } else {
            "regression"
        }
    }

    /// True for an int8 model.
    pub fn is_int8(&self) -> bool {
        matches!(self.engine, Engine::Int8(_) | Engine::MobileInt8(_))
    }

    /// The model's name in reports: its file's name without `.safetensors`
    /// (`compact-regression`, `compact-regression.int8`), so two models are always told apart.
    pub fn name(&self) -> String {
        let name = crate::provenance::file_name(&self.path);
        name.strip_suffix(".safetensors").unwrap_or(&name).to_string()
    }

    /// Raw head outputs for a batch [N, 2, S, S] of normalised inputs. Pairs run in parallel on
    /// the rayon pool; with fewer pairs than threads (`homnet estimate` on one pair), each pass
    /// spreads its conv layers over the threads left. The same bits either way: both engines'
    /// exact mode is thread-count independent.
    pub fn raw_outputs(&self, x: &Tensor) -> Result<Vec<f32>> {
        use rayon::prelude::*;
        if x.shape().first() == Some(&0) {
            return Ok(Vec::new());
        }
        let samples = x.shape()[0].max(1);
        let workers = (rayon::current_num_threads() / samples).max(1);
        // One pass of this model's engine over its plan (planned once per call).
        type Pass<'m> = Box<dyn Fn(&[f32], &mut [u8], &mut [f32]) -> homnet_core::Result<()> + Sync + 'm>;
        let (arena_bytes, pass): (usize, Pass<'_>) = match &self.engine {
            Engine::F32(m) => {
                let plan = Plan::for_workers(&self.config, Precision::F32, workers)?;
                let bytes = plan.arena_bytes;
                (
                    bytes,
                    Box::new(move |x, a, o| homnet_core::infer::f32::forward(m, &plan, x, a, o, None, Kernels::Fast)),
                )
            }
            Engine::Int8(q) => {
                let plan = Plan::for_workers(&self.config, Precision::Int8, workers)?;
                let bytes = plan.arena_bytes;
                (
                    bytes,
                    Box::new(move |x, a, o| {
                        homnet_core::infer::int8::forward(q.model(), &plan, x, a, o, Kernels::Fast)
                    }),
                )
            }
            Engine::Mobile(m) => {
                let plan = MobilePlan::new(&self.config)?;
                let bytes = plan.arena_bytes;
                (bytes, Box::new(move |x, a, o| homnet_core::infer::mobile::forward(m, &plan, x, a, o, Kernels::Fast)))
            }
            Engine::MobileInt8(m) => {
                let plan = MobilePlan::for_precision(&self.config, Precision::Int8)?;
                let bytes = plan.arena_bytes;
                (
                    bytes,
                    Box::new(move |x, a, o| {
                        homnet_core::infer::mobile_int8::forward(m.model(), &plan, x, a, o, Kernels::Fast)
                    }),
                )
            }
        };
        let (per, outs) = (x.data().len() / samples, self.config.outputs);
        let rows: Vec<Result<Vec<f32>>> = x
            .data()
            .par_chunks(per)
            .map_init(
                || vec![0u8; arena_bytes],
                |arena, sample| {
                    let mut out = vec![0.0f32; outs];
                    pass(sample, arena, &mut out)?;
                    Ok(out)
                },
            )
            .collect();
        let mut all = Vec::with_capacity(rows.len() * outs);
        for r in rows {
            all.extend(r?);
        }
        Ok(all)
    }

    /// Offsets (pixels of the network's input) for a batch of input tensors [N, 2, S, S].
    pub fn predict(&self, x: Tensor) -> Result<Vec<[f32; 8]>> {
        Ok(self.predict_detailed(x)?.0)
    }

    /// Offsets, and for the classification head each sample's decoded distributions.
    pub fn predict_detailed(&self, x: Tensor) -> Result<(Vec<[f32; 8]>, Vec<Decoded>)> {
        let outputs = self.config.outputs;
        let y = self.raw_outputs(&x)?;
        let (mut offsets, mut decoded) = (Vec::new(), Vec::new());
        for row in y.chunks_exact(outputs) {
            match self.bins {
                None => offsets.push(std::array::from_fn(|k| {
                    regression_offset(row[k], self.target_scale).clamp(-self.rho, self.rho)
                })),
                Some(b) => {
                    let d = decode_classification(row, b)?;
                    offsets.push(d.argmax);
                    decoded.push(d);
                }
            }
        }
        Ok((offsets, decoded))
    }
}

#[cfg(test)]
mod tests {
    use super::checkpoint_head_meta;
    use std::collections::BTreeMap;

    fn meta(train_config: &str) -> BTreeMap<String, String> {
        BTreeMap::from([("train_config".to_string(), train_config.to_string())])
    }

    #[test]
    fn a_checkpoints_head_comes_from_its_train_config() {
        let m = checkpoint_head_meta(&meta(
            r#"{"head":{"kind":"classification","bins":21},"data":{"rho":32.0},"target_scale":1.0}"#,
        ))
        .unwrap();
        assert_eq!(m["head"], "classification/21");
        assert_eq!(m["rho"].parse::<f32>().unwrap(), 32.0);
        assert_eq!(m["target_scale"].parse::<f32>().unwrap(), 1.0);
        let m = checkpoint_head_meta(&meta(r#"{"head":{"kind":"regression"},"data":{"rho":16},"target_scale":16}"#));
        assert_eq!(m.unwrap()["head"], "regression");
        for (text, want) in [
            ("{", "not JSON"),
            (r#"{"head":{"kind":"ranking"},"data":{"rho":32},"target_scale":1}"#, "names the head"),
            (r#"{"head":{"kind":"regression"},"data":{},"target_scale":1}"#, "data.rho"),
        ] {
            let e = checkpoint_head_meta(&meta(text)).unwrap_err();
            assert!(e.contains(want), "{text}: {e}");
        }
        assert!(checkpoint_head_meta(&BTreeMap::new()).unwrap_err().contains("train_config"));
    }
}
