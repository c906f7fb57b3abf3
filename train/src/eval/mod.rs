//! The paper's evaluation protocol on a fixed test set (`homnet generate --preset paper-test`):
//! each 256x256 pair is resized to the network's 128x128 input (the same anti-aliasing filter
//! as training images), the network runs in eval mode, and its offsets are multiplied by the
//! resize factor (2). Regression outputs are clipped to the trained range [-rho, rho] (as the
//! paper's ORB baseline clips to [-64, 64]); the classification head cannot leave it. Scored by
//! Mean Average Corner Error against the labels; the identity (all offsets 0) is the trivial
//! baseline.

pub mod orb;
pub mod real_pairs;

use crate::cascade::{predict_stages, Cascade};
use crate::checkpoint;
use crate::data::dataset::Dataset;
use crate::data::GrayImage;
use crate::error::{Error, Result};
use crate::symmetry::{mean_offsets, Variant};
use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::geometry::mean_corner_error;
use homnet_core::model::heads::{decode_classification, regression_offset, u8_to_unit, Bins, Decoded};
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::{Rng, Tensor};
use std::path::Path;
use std::time::Instant;

/// What runs a model: the training graph on f32 weights, or the int8 engine on a quantised file.
pub enum Engine {
    /// The training graph in eval mode.
    Graph {
        /// The network.
        net: Box<HomographyNet>,
        /// Its weights and BatchNorm statistics.
        store: ParamStore,
    },
    /// The file's bytes (the engine borrows its weights from them; re-validated per call, which
    /// costs little next to a batch).
    Int8 {
        /// The int8 file's bytes.
        bytes: Vec<u8>,
    },
}

/// A trained network read from a weights file (f32 `homnet-weights/2` or int8 `homnet-int8/2`).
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

/// Reads a weights file: `homnet-weights/2` (f32, the training graph), a training checkpoint
/// (`homnet-checkpoint/2`: its weights, the optimiser's state ignored) or `homnet-int8/2` (the
/// int8 engine), checking its head against its outputs.
pub fn load_model(path: &Path) -> Result<Model> {
    let bytes = crate::limits::read_limited(path, crate::limits::MAX_WEIGHTS_BYTES)?;
    let bad =
        |detail: String| Error::Dataset { path: path.into(), detail: format!("not a valid homnet model: {detail}") };
    // Parsed once, by homnet-core's reader (checksum, offsets, sizes); the format tag decides
    // which engine runs it.
    let parsed = homnet_core::format::safetensors::SafeTensors::parse(&bytes).map_err(|e| bad(e.to_string()))?;
    let int8 = parsed.meta("format").is_some_and(|t| t.starts_with("homnet-int8/"));
    let model = if int8 {
        let q = homnet_core::infer::int8::Int8Model::from_file(&parsed).map_err(|e| bad(e.to_string()))?;
        let (bins, rho, target_scale) = head_meta(path, &|k| parsed.meta(k).map(str::to_string))?;
        let config = q.config;
        drop(q);
        drop(parsed);
        Model { config, engine: Engine::Int8 { bytes }, bins, rho, target_scale }
    } else {
        let is_checkpoint = parsed.meta("format") == Some(checkpoint::CHECKPOINT_FORMAT);
        let format = if is_checkpoint { checkpoint::CHECKPOINT_FORMAT } else { checkpoint::WEIGHTS_FORMAT };
        let file = checkpoint::tensor_file(&parsed, format).map_err(bad)?;
        drop(parsed);
        let cfg = checkpoint::parse_config(path, file.metadata.get("config").map(String::as_str).unwrap_or(""))?;
        let (bins, rho, target_scale) = if is_checkpoint {
            let train = checkpoint_head_meta(&file.metadata).map_err(bad)?;
            head_meta(path, &|k| train.get(k).cloned())?
        } else {
            head_meta(path, &|k| file.metadata.get(k).cloned())?
        };
        let mut store = ParamStore::new();
        let mut net = HomographyNet::new(cfg, &mut store, &mut Rng::new(0))?;
        checkpoint::load_model_tensors(path, &file, &mut net, &mut store)?;
        Model { config: cfg, engine: Engine::Graph { net: Box::new(net), store }, bins, rho, target_scale }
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
    /// "regression" / "classification", with "-int8" for quantised models.
    pub fn name(&self) -> String {
        let head = if self.bins.is_some() { "classification" } else { "regression" };
        match self.engine {
            Engine::Graph { .. } => head.to_string(),
            Engine::Int8 { .. } => format!("{head}-int8"),
        }
    }

    /// Raw head outputs for a batch [N, 2, S, S] of normalised inputs.
    fn raw_outputs(&mut self, x: Tensor) -> Result<Vec<f32>> {
        match &mut self.engine {
            Engine::Graph { net, store } => {
                let mut tape = Tape::new(store);
                let xv = tape.input(x)?;
                let y = net.forward(&mut tape, xv, false, &Rng::new(0))?;
                Ok(tape.value(y)?.data().to_vec())
            }
            Engine::Int8 { bytes } => {
                use homnet_core::infer::int8::{forward, Int8Model, Kernels};
                use homnet_core::infer::{Plan, Precision};
                use rayon::prelude::*;
                let file = homnet_core::format::safetensors::SafeTensors::parse(bytes)?;
                let q = Int8Model::from_file(&file)?;
                // Pairs run in parallel; with fewer pairs than threads (`homnet estimate` on one
                // pair), each pass spreads its conv layers over the threads left (the same bits).
                let samples = x.shape()[0].max(1);
                let workers = (rayon::current_num_threads() / samples).max(1);
                let plan = Plan::for_workers(&q.config, Precision::Int8, workers)?;
                let (per, outs) = (x.data().len() / samples, q.config.outputs);
                let rows: Vec<Result<Vec<f32>>> = x
                    .data()
                    .par_chunks(per)
                    .map_init(
                        || vec![0u8; plan.arena_bytes],
                        |arena, sample| {
                            let mut out = vec![0.0f32; outs];
                            forward(&q, &plan, sample, arena, &mut out, Kernels::Fast)?;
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
        }
    }

    /// Offsets (pixels of the network's input) for a batch of input tensors [N, 2, S, S].
    pub fn predict(&mut self, x: Tensor) -> Result<Vec<[f32; 8]>> {
        Ok(self.predict_detailed(x)?.0)
    }

    /// Offsets, and for the classification head each sample's decoded distributions.
    pub fn predict_detailed(&mut self, x: Tensor) -> Result<(Vec<[f32; 8]>, Vec<Decoded>)> {
        let outputs = self.config.outputs;
        let y = self.raw_outputs(x)?;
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
}

fn score(name: &str, mut errors: Vec<f64>, ms_per_pair: f64) -> Score {
    let mace = errors.iter().sum::<f64>() / errors.len().max(1) as f64;
    let mut sorted = errors.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| sorted.get(((sorted.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(f64::NAN);
    let (median, p90) = (q(0.5), q(0.9));
    errors.shrink_to_fit();
    Score { name: name.to_string(), mace, median, p90, ms_per_pair, errors }
}

/// The identity baseline: offsets 0.
pub fn identity(ds: &Dataset) -> Result<Score> {
    let errors = (0..ds.pairs)
        .map(|i| mean_corner_error(&ds.offsets_of(i).map(|v| v as f64), &[0.0; 8]))
        .collect::<homnet_core::Result<Vec<_>>>()?;
    Ok(score("identity", errors, 0.0))
}

/// The network on the paper's protocol (resize to the input, scale the offsets back).
///
/// `refine` > 0 (beyond the paper): A is warped by the current estimate and the network's
/// residual estimate composed on, that many times (`estimate` module docs).
pub fn network(model: &mut Model, ds: &Dataset, refine: usize, progress: &dyn Fn(usize)) -> Result<Score> {
    let name = if refine > 0 { format!("{}+refine{refine}", model.name()) } else { model.name() };
    let passes: Vec<usize> = vec![0; 1 + refine];
    stages_score(std::slice::from_mut(model), &passes, &name, ds, &[Variant::IDENTITY], progress)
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
    Ok((score("orb", errors, ms), fallbacks))
}

/// The paper's figure for a method of `homnet eval`'s JSON (by its name), if it reports one.
fn paper_figure(name: &str) -> Option<f64> {
    let base = name.trim_end_matches("-int8");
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
        let paper = paper_figure(name).map_or(String::new(), |p| format!("{p}"));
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
