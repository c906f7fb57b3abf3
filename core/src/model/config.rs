//! The architecture's description, shared by the training graph (`homographynet`, with the
//! autodiff feature) and the forward-only engine (`infer`, without it).

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// The architecture's free parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct NetConfig {
    /// Input side (square), 128 in the paper.
    pub input: usize,
    /// Filters of each conv layer.
    pub convs: Vec<usize>,
    /// Conv layers (1-based) followed by a 2x2 max pool.
    pub pool_after: Vec<usize>,
    /// Width of the hidden fully connected layer.
    pub fc: usize,
    /// Outputs of the head: 8 (regression) or 8 * 21 (classification).
    pub outputs: usize,
    pub dropout: f32,
}

impl NetConfig {
    /// The paper's network with a regression head.
    pub fn paper() -> NetConfig {
        NetConfig {
            input: 128,
            convs: vec![64, 64, 64, 64, 128, 128, 128, 128],
            pool_after: vec![2, 4, 6],
            fc: 1024,
            outputs: 8,
            dropout: 0.5,
        }
    }

    /// Preset `compact`, for small boards and fast CPU training: the same input, block structure
    /// (3x3 conv, BatchNorm, ReLU), heads and dropout, at about a ninth of the paper's compute.
    ///
    /// Design: nearly all of the paper's 2.5 GFLOP go to the 64-channel convs at 128x128 and
    /// 64x64, and nearly all of its 34 M parameters to FC1 (32768 x 1024). Here the first pool
    /// comes right after conv1 (the later layers see the same 4x-downsampled fields as the
    /// paper's conv3 onwards), a fourth pool shrinks the last block to 8x8x128 = 8192 features,
    /// and FC1 is 8192 -> 128. Widths 32, 32, 64, 64, 64, 64, 128, 128.
    ///
    /// | | paper | compact |
    /// |---|---:|---:|
    /// | parameters (regression head) | 34.2 M | 1.41 M |
    /// | forward GFLOP per pair | 2.52 | 0.276 |
    pub fn compact() -> NetConfig {
        NetConfig {
            input: 128,
            convs: vec![32, 32, 64, 64, 64, 64, 128, 128],
            pool_after: vec![1, 2, 4, 6],
            fc: 128,
            outputs: 8,
            dropout: 0.5,
        }
    }

    /// A preset by name: "paper" or "compact".
    pub fn by_name(name: &str) -> Result<NetConfig> {
        match name {
            "paper" => Ok(NetConfig::paper()),
            "compact" => Ok(NetConfig::compact()),
            other => Err(Error::InvalidArgument {
                op: "NetConfig::by_name",
                detail: format!("unknown preset '{other}' (paper, compact)"),
            }),
        }
    }

    /// The same network with the classification head: 8 coordinates x `bins` logits.
    pub fn with_classification_head(mut self, bins: usize) -> NetConfig {
        self.outputs = 8 * bins;
        self
    }

    /// Number of trainable parameters (convs without bias, BatchNorm gamma and beta, FC weights
    /// and biases).
    pub fn parameter_count(&self) -> usize {
        let mut total = 0;
        let mut cin = 2;
        for &c in &self.convs {
            total += c * cin * 9 + 2 * c;
            cin = c;
        }
        total + self.flat_features() * self.fc + self.fc + self.fc * self.outputs + self.outputs
    }

    /// Forward FLOPs per pair (multiply-add = 2), convolutions and linear layers.
    pub fn forward_flops(&self) -> f64 {
        let mut side = self.input;
        let mut cin = 2;
        let mut total = 0.0;
        for (i, &c) in self.convs.iter().enumerate() {
            total += 2.0 * (side * side * c * cin * 9) as f64;
            cin = c;
            if self.pool_after.contains(&(i + 1)) {
                side /= 2;
            }
        }
        total + 2.0 * (self.flat_features() * self.fc + self.fc * self.outputs) as f64
    }

    /// Spatial side of the last conv block's output.
    pub fn final_side(&self) -> usize {
        self.input >> self.pool_after.len()
    }

    /// Inputs of FC1.
    pub fn flat_features(&self) -> usize {
        let side = self.final_side();
        self.convs.last().copied().unwrap_or(2) * side * side
    }

    /// Fails naming the first inconsistent field.
    pub fn validate(&self) -> Result<()> {
        let bad = |detail: String| Err(Error::InvalidArgument { op: "NetConfig", detail });
        if self.convs.is_empty() || self.convs.contains(&0) || self.fc == 0 || self.outputs == 0 {
            return bad("conv widths, fc width and outputs must be non-empty and positive".into());
        }
        if self.pool_after.iter().any(|&p| p == 0 || p > self.convs.len()) {
            return bad(format!("pool positions {:?} must name conv layers 1..={}", self.pool_after, self.convs.len()));
        }
        if self.input == 0 || self.input % (1 << self.pool_after.len()) != 0 {
            return bad(format!("input side {} must be divisible by 2^{}", self.input, self.pool_after.len()));
        }
        crate::ops::dropout::check_p(self.dropout)
    }
}
/// Parses the `config` metadata written by homnet (`{"input", "convs", "pool_after", "fc",
/// "outputs", "dropout"}`) and validates it.
pub fn parse_net_config(text: &str) -> Result<NetConfig> {
    let v = crate::format::json::parse(text.as_bytes())?;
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
