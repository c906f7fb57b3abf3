//! Model and training-state files, in the safetensors layout (F32 tensors + string metadata),
//! written atomically: a temporary file in the same directory, fsynced, then renamed over the
//! target, so a crash or a full disk leaves the previous file intact.
//!
//! - **Weights** (`homnet-weights/2`): the parameters under their PyTorch-style names
//!   (`conv1.weight`, `bn1.weight`, `bn1.bias`, `fc1.weight`, ...) plus each BatchNorm's
//!   `bnK.running_mean` / `bnK.running_var`; metadata `config` (the network, JSON), `head`,
//!   `rho`, and the training provenance.
//! - **Checkpoint** (`homnet-checkpoint/2`): the weights' tensors plus the optimiser's state,
//!   `velocity/<name>` (SGD) or `adam_m/<name>` and `adam_v/<name>` (Adam, with metadata
//!   `optimizer_steps`), and metadata `iteration` and `train_config`. Everything else a resumed run needs
//!   (data position, dropout masks) is a pure function of the seed and the iteration.
//!
//! Every file carries metadata `checksum`, a CRC-32 of its bytes (`homnet_core::format::checksum`),
//! checked on reading; version-1 files (before the checksum) are still read, unchecked.

use crate::error::{Error, Result};
use crate::limits;
use homnet_core::autodiff::ParamStore;
use homnet_core::format::checksum;
use homnet_core::format::safetensors::{Dtype, SafeTensors};
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::nn::Optimizer;
use homnet_core::Tensor;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Format tag of weights files.
pub const WEIGHTS_FORMAT: &str = homnet_core::format::WEIGHTS;
/// Format tag of checkpoints.
pub const CHECKPOINT_FORMAT: &str = homnet_core::format::CHECKPOINT;

/// Writes named F32 tensors and metadata as a safetensors file, atomically, sealed with the
/// checksum (`homnet_core::format::checksum`).
pub fn write_tensors(
    path: &Path,
    tensors: &[(String, Vec<usize>, &[f32])],
    meta: &BTreeMap<String, String>,
) -> Result<()> {
    let mut header = serde_json::Map::new();
    let mut offset = 0usize;
    for (name, shape, data) in tensors {
        let bytes = data.len() * 4;
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [offset, offset + bytes]}),
        );
        offset += bytes;
    }
    let mut meta = meta.clone();
    meta.insert(checksum::KEY.into(), checksum::PLACEHOLDER.into());
    header.insert("__metadata__".into(), serde_json::to_value(&meta).expect("string map"));
    let mut h = serde_json::to_vec(&serde_json::Value::Object(header)).expect("JSON of plain values");
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    crate::atomic::write_sealed(path, &h, |out| {
        for (_, _, data) in tensors {
            let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
            out.put(&bytes)?;
        }
        Ok(())
    })
}

/// A safetensors file read back: F32 tensors by name and the metadata.
pub struct TensorFile {
    /// The tensors by name.
    pub tensors: BTreeMap<String, Tensor>,
    /// The metadata by key.
    pub metadata: BTreeMap<String, String>,
}

/// Reads a safetensors file of F32 tensors, validating sizes, dtypes and the `format` tag.
pub fn read_tensors(path: &Path, format: &str) -> Result<TensorFile> {
    let bad =
        |detail: String| Error::Dataset { path: path.into(), detail: format!("not a valid {format} file: {detail}") };
    let len = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    if !(8..=limits::MAX_DATASET_BYTES).contains(&len) {
        return Err(bad(format!("file is {len} bytes: not a weights file")));
    }
    let buf = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let file = SafeTensors::parse(&buf).map_err(|e| bad(e.to_string()))?;
    tensor_file(&file, format).map_err(bad)
}

/// The F32 tensors and metadata of a file parsed by homnet-core's reader (the one reader of
/// homnet files: checksum, offsets, overlaps and sizes checked there), for a `format` tag.
pub fn tensor_file(file: &SafeTensors, format: &str) -> std::result::Result<TensorFile, String> {
    homnet_core::format::check_format(file.meta("format"), format, file.checked).map_err(|e| e.to_string())?;
    let metadata: BTreeMap<String, String> = file.metadata.iter().cloned().collect();
    let mut tensors = BTreeMap::new();
    for t in &file.tensors {
        if t.dtype != Dtype::F32 {
            return Err(format!("tensor '{}' has dtype {:?}, expected F32", t.name, t.dtype));
        }
        let data: Vec<f32> = t.bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let v = Tensor::new(&t.shape, data).map_err(|e| format!("tensor '{}': {e}", t.name))?;
        tensors.insert(t.name.clone(), v);
    }
    Ok(TensorFile { tensors, metadata })
}

/// The network description as JSON (for metadata).
pub fn config_json(cfg: &NetConfig) -> String {
    let mut v = serde_json::json!({"input": cfg.input, "convs": &*cfg.convs, "pool_after": &*cfg.pool_after,
                                   "fc": cfg.fc, "outputs": cfg.outputs, "dropout": cfg.dropout});
    // Absent means plain: files of the paper's family read as they always have.
    if cfg.arch != homnet_core::model::config::Arch::Plain {
        v["arch"] = cfg.arch.name().into();
    }
    v.to_string()
}

/// Parses `config_json`'s output (homnet-core's parser, the one the engine uses).
pub fn parse_config(path: &Path, json: &str) -> Result<NetConfig> {
    homnet_core::model::config::parse_net_config(json)
        .map_err(|e| Error::Dataset { path: path.into(), detail: format!("metadata 'config': {e}") })
}

/// The model's tensors under their names: parameters, then running statistics.
pub fn model_tensors<'a>(net: &'a HomographyNet, store: &'a ParamStore) -> Vec<(String, Vec<usize>, &'a [f32])> {
    let mut out: Vec<(String, Vec<usize>, &[f32])> =
        store.iter().map(|(_, name, t)| (name.to_string(), t.shape().to_vec(), t.data())).collect();
    for (name, bn) in net.batch_norms() {
        let c = bn.running.mean.len();
        out.push((format!("{name}.running_mean"), vec![c], &bn.running.mean));
        out.push((format!("{name}.running_var"), vec![c], &bn.running.var));
    }
    out
}

/// Copies tensors read from `path` into the model (every parameter and running statistic must
/// be present with the right shape).
pub fn load_model_tensors(
    path: &Path,
    file: &TensorFile,
    net: &mut HomographyNet,
    store: &mut ParamStore,
) -> Result<()> {
    let bad = |detail: String| Error::Dataset { path: path.into(), detail };
    let get = |name: &str, shape: &[usize]| -> Result<&Tensor> {
        let t = file.tensors.get(name).ok_or_else(|| bad(format!("tensor '{name}' is missing")))?;
        if t.shape() != shape {
            return Err(bad(format!("tensor '{name}' has shape {:?}, the model needs {shape:?}", t.shape())));
        }
        Ok(t)
    };
    let ids: Vec<_> = store.iter().map(|(id, name, t)| (id, name.to_string(), t.shape().to_vec())).collect();
    for (id, name, shape) in ids {
        let t = get(&name, &shape)?.clone();
        *store.get_mut(id) = t;
    }
    for (name, bn) in net.batch_norms_mut() {
        let c = [bn.running.mean.len()];
        bn.running.mean = get(&format!("{name}.running_mean"), &c)?.data().to_vec();
        bn.running.var = get(&format!("{name}.running_var"), &c)?.data().to_vec();
    }
    Ok(())
}

/// The training graph of a weights file (`homnet-weights/2`), in eval mode's terms: the
/// network and its parameters and running statistics (what `homnet trace` compares the engines
/// with).
pub fn read_graph(path: &Path) -> Result<(HomographyNet, ParamStore)> {
    let file = read_tensors(path, WEIGHTS_FORMAT)?;
    let cfg = parse_config(path, file.metadata.get("config").map(String::as_str).unwrap_or(""))?;
    let mut store = ParamStore::new();
    let mut net = HomographyNet::new(cfg, &mut store, &mut homnet_core::Rng::new(0))?;
    load_model_tensors(path, &file, &mut net, &mut store)?;
    Ok((net, store))
}

/// Saves a checkpoint: the model, the optimiser's velocities, the iteration reached.
pub fn save_checkpoint(
    path: &Path,
    net: &HomographyNet,
    store: &ParamStore,
    opt: &Optimizer,
    iteration: u64,
    train_config: &str,
) -> Result<()> {
    let mut tensors = model_tensors(net, store);
    for (prefix, slot) in opt.slots() {
        for ((_, name, _), v) in store.iter().zip(slot) {
            tensors.push((format!("{prefix}/{name}"), v.shape().to_vec(), v.data()));
        }
    }
    let mut meta = BTreeMap::new();
    meta.insert("optimizer_steps".into(), opt.steps().to_string());
    meta.insert("format".into(), CHECKPOINT_FORMAT.to_string());
    meta.insert("iteration".into(), iteration.to_string());
    meta.insert("config".into(), config_json(&net.config));
    meta.insert("train_config".into(), train_config.to_string());
    meta.insert("program".into(), format!("homnet {}", env!("CARGO_PKG_VERSION")));
    write_tensors(path, &tensors, &meta)
}

/// Restores a checkpoint into a model and optimiser built from the same configuration; returns
/// the iteration to continue from.
pub fn load_checkpoint(
    path: &Path,
    net: &mut HomographyNet,
    store: &mut ParamStore,
    opt: &mut Optimizer,
) -> Result<u64> {
    let file = read_tensors(path, CHECKPOINT_FORMAT)?;
    let bad = |detail: String| Error::Dataset { path: path.into(), detail };
    let cfg = parse_config(path, file.metadata.get("config").map(String::as_str).unwrap_or(""))?;
    if cfg != net.config {
        return Err(bad(format!("checkpoint is for the network {cfg:?}, this run builds {:?}", net.config)));
    }
    load_model_tensors(path, &file, net, store)?;
    let prefixes: Vec<&'static str> = opt.slots().iter().map(|(p, _)| *p).collect();
    for prefix in prefixes {
        for (i, (_, name, t)) in store.iter().enumerate() {
            let key = format!("{prefix}/{name}");
            let v = file.tensors.get(&key).ok_or_else(|| {
                bad(format!("tensor '{key}' is missing (was the checkpoint written with another optimiser?)"))
            })?;
            if v.shape() != t.shape() {
                return Err(bad(format!("tensor '{key}' has shape {:?}, expected {:?}", v.shape(), t.shape())));
            }
            opt.set_slot(prefix, i, v.clone()).map_err(|e| bad(format!("tensor '{key}': {e}")))?;
        }
    }
    let steps = file.metadata.get("optimizer_steps").map(|s| s.parse::<u64>());
    match steps {
        Some(Ok(n)) => opt.set_steps(n),
        None if opt.steps() == 0 && matches!(opt, Optimizer::Sgd(_)) => {}
        other => return Err(bad(format!("metadata 'optimizer_steps' is {other:?}"))),
    }
    file.metadata
        .get("iteration")
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(format!("metadata 'iteration' is {:?}", file.metadata.get("iteration"))))
}

/// Checkpoint file name for an iteration (sorts by iteration).
pub fn checkpoint_path(dir: &Path, iteration: u64) -> PathBuf {
    dir.join(format!("checkpoint-{iteration:09}.safetensors"))
}

/// Existing checkpoints in `dir`, oldest first.
pub fn list_checkpoints(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    match std::fs::read_dir(dir) {
        Ok(entries) => {
            for e in entries {
                let p = e.map_err(|e| Error::io(dir, e))?.path();
                let name = p.file_name().and_then(|f| f.to_str()).unwrap_or("");
                if name.starts_with("checkpoint-") && name.ends_with(".safetensors") {
                    out.push(p);
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(Error::io(dir, e)),
    }
    out.sort();
    Ok(out)
}

/// Initialises a model from another run's weights or checkpoint file: every parameter and
/// BatchNorm statistic is copied. A network wider than the file (`--convs`, `--fc`) takes it
/// function-preservingly ([`crate::widen`]: same outputs, new units fresh). Only the output layer
/// (`fc2.*`) may otherwise differ (a new head), and is then left fresh. Returns the names left
/// fresh; fails naming the first other tensor that is missing or has a shape that cannot hold it.
pub fn init_from(path: &Path, net: &mut HomographyNet, store: &mut ParamStore) -> Result<Vec<String>> {
    let file = read_tensors(path, WEIGHTS_FORMAT).or_else(|e| read_tensors(path, CHECKPOINT_FORMAT).map_err(|_| e))?;
    let mut skipped = Vec::new();
    let mut copied = 0;
    let ids: Vec<_> = store.iter().map(|(id, name, t)| (id, name.to_string(), t.shape().to_vec())).collect();
    for (id, name, shape) in ids {
        match file.tensors.get(&name) {
            // The head's outputs mean something per index: another head count is a new head.
            Some(t)
                if !(name.starts_with("fc2.") && t.shape().first() != shape.first())
                    && crate::widen::embed(store.get_mut(id), t).is_ok() =>
            {
                copied += 1
            }
            _ if name.starts_with("fc2.") => skipped.push(name),
            other => {
                return Err(Error::Dataset {
                    path: path.into(),
                    detail: format!(
                        "cannot initialise '{name}' {shape:?} from {}: only the output layer may differ, \
                         or a wider network take a narrower one's tensors",
                        other.map_or("a missing tensor".to_string(), |t| format!("a tensor of shape {:?}", t.shape()))
                    ),
                })
            }
        }
    }
    for (bn_name, bn) in net.batch_norms_mut() {
        let c = bn.running.mean.len();
        for (key, dst) in [("running_mean", &mut bn.running.mean), ("running_var", &mut bn.running.var)] {
            let name = format!("{bn_name}.{key}");
            match file.tensors.get(&name) {
                Some(t) if t.shape().len() == 1 && t.shape()[0] <= c => {
                    dst[..t.shape()[0]].copy_from_slice(t.data());
                    copied += 1;
                }
                _ => {
                    return Err(Error::Dataset {
                        path: path.into(),
                        detail: format!("cannot initialise '{name}': missing or longer than this network's {c}"),
                    })
                }
            }
        }
    }
    if copied == 0 {
        return Err(Error::Dataset { path: path.into(), detail: "no tensor matches this network".into() });
    }
    Ok(skipped)
}
