//! File formats read without std: the safetensors layout ([`safetensors`]) with its own small
//! JSON parser ([`json`]), and the model configuration stored in a file's metadata.

pub mod json;
pub mod safetensors;

use crate::error::{Error, Result};
use crate::model::NetConfig;
use std::prelude::v1::*;

/// Parses the `config` metadata written by homnet (`{"input", "convs", "pool_after", "fc",
/// "outputs", "dropout"}`) and validates it.
pub fn parse_net_config(text: &str) -> Result<NetConfig> {
    let v = json::parse(text.as_bytes())?;
    let bad =
        |f: &str| Error::InvalidArgument { op: "parse_net_config", detail: format!("field '{f}' missing or invalid") };
    let uint = |f: &str| v.get(f).and_then(|x| x.as_usize()).ok_or_else(|| bad(f));
    let list = |f: &str| -> Result<Vec<usize>> {
        v.get(f)
            .and_then(|x| x.as_array())
            .ok_or_else(|| bad(f))?
            .iter()
            .map(|x| x.as_usize().ok_or_else(|| bad(f)))
            .collect()
    };
    let cfg = NetConfig {
        input: uint("input")?,
        convs: list("convs")?,
        pool_after: list("pool_after")?,
        fc: uint("fc")?,
        outputs: uint("outputs")?,
        dropout: v.get("dropout").and_then(|x| x.as_f64()).ok_or_else(|| bad("dropout"))? as f32,
    };
    if cfg.convs.len() > 64 || cfg.input > 4096 || cfg.convs.iter().chain([&cfg.fc, &cfg.outputs]).any(|&c| c > 1 << 16)
    {
        return Err(Error::InvalidArgument { op: "parse_net_config", detail: format!("implausible sizes in {cfg:?}") });
    }
    cfg.validate()?;
    Ok(cfg)
}
